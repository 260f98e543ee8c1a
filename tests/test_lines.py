"""Adaptive segment search and the least-absolute-value steps, on functions with known answers."""

import numpy as np
import pytest
from scipy.optimize import linprog

from uncertainty.search import lines
from uncertainty.search.envelope import Envelope
from uncertainty.search.lines import box_edges, refine_segments, segment_lattice
from uncertainty.search.refine_steps import least_absolute_steps

#: Where the synthetic response jumps along x0, in the unit box.
SWITCH = 0.3141592653589793


def response(points):
    """Two "outputs" at three "instants" of a point in [0, 1]^2.

    Output 0 has a branch switch at x0 = SWITCH: below it, it grows like
    -log(SWITCH - x0) towards the switch (capped at 1e-12 from it), above it
    it drops; its supremum over the box is approached as x0 -> SWITCH from
    below.  Output 1 is a smooth parabola in x1 with its maximum inside an
    edge, at x1 = 0.7.
    """
    x0, x1 = points[:, 0], points[:, 1]
    below = x0 < SWITCH
    distance = np.maximum(SWITCH - x0, 1e-12)
    cliff = np.where(below, 1.0 + 0.01 * np.log10(1.0 / distance), 0.2) + 0.1 * x1
    parabola = 1.0 - (x1 - 0.7) ** 2 + 0.05 * x0
    values = np.stack([cliff, parabola], axis=1)[:, :, None] * np.array([1.0, 0.5, 0.25])
    return values


class FunctionStudy:
    """The part of ``uncertainty.search.state.AnalysisState`` the segment search uses, on ``function``."""

    def __init__(self, box, function=response):
        self.envelope = Envelope(box[None], 2, 3)
        self.n_simulations = 0
        self.function = function

    def simulate(self, points):
        values = self.function(np.atleast_2d(points))
        self.n_simulations += len(values)
        self.envelope.update(points, values)
        return values, None

    def simulate_batches(self, batches):
        for points in batches:
            yield (points, *self.simulate(points))


def test_box_edges_are_the_edges():
    box = np.array([[0.0, 1.0], [2.0, 3.0], [5.0, 5.0]])
    starts, ends = box_edges(box)
    assert starts.shape == ends.shape == (4, 3)  # the third side has zero width: no edge along it
    assert np.all(np.sum(starts != ends, axis=1) == 1)
    assert np.all(np.linalg.norm(ends - starts, axis=1) == 1.0)
    full = np.array([[0.0, 1.0]] * 4)
    assert len(box_edges(full)[0]) == 4 * 2 ** 3


def test_segments_find_the_switching_surface_and_an_edge_maximum():
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    study = FunctionStudy(box)
    starts, ends = box_edges(box)
    lattice = segment_lattice(starts, ends, 5)
    values, _ = study.simulate(lattice.reshape(-1, 2))
    values = values.reshape(lattice.shape[:2] + values.shape[1:])
    coarse = study.envelope.bounds.copy()
    base = values[0, 0].copy()
    info = refine_segments(study, lattice, values - base, base)
    upper = study.envelope.bounds[:, 0, :, 1]
    # The supremum near the switch, approached from below, is 1 + 0.01 * 12 + 0.1
    # (the growth is capped at 1e-12 from the switch); the search ends within
    # min_length (2^-46 of the edge) of it.  The 5-point lattice saw at most 1.112.
    assert coarse[0, 0, 0, 1] < 1.113
    assert upper[0, 0] == pytest.approx(1.22, abs=1e-12)
    assert info["at_floor"] >= 1
    point = study.envelope.arguments[0, 0, 0, 1]
    assert SWITCH - 1e-12 <= point[0] < SWITCH and point[1] == 1.0  # where the capped growth begins
    # The parabola's maximum on the edges x0 = 1: 1 + 0.05, at x1 = 0.7, to the linearity tolerance.
    np.testing.assert_allclose(upper[1], 1.05 * np.array([1.0, 0.5, 0.25]), rtol=1e-4)
    assert abs(study.envelope.arguments[1, 0, 0, 1][1] - 0.7) < 1e-2


#: Instants of the far-from-zero response: many, as in a run, so that rounding at any one keeps an interval open.
PATTERN = np.sin(np.linspace(0.0, 6.0, 400))


def linear_far_from_zero(points):
    """Like x_P: about 0.05 m with a variation of a micrometre, exactly linear along every edge."""
    values = 0.05 + 1e-6 * (0.3 * points[:, 0] + 0.7 * points[:, 1])[:, None] * PATTERN[None, :]
    return np.stack([values, -values], axis=1)


def test_an_output_far_from_zero_closes_its_linear_intervals():
    # Single precision of 0.05 is 4e-9, far above 2e-5 of this envelope's width: on the
    # outputs themselves every interval looks non-linear at some instant and the search
    # doubles them round after round (23,922 simulations in 20 rounds, measured); on
    # deviations from a point of the box the linear response closes at once.
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    study = FunctionStudy(box, linear_far_from_zero)
    study.envelope = Envelope(box[None], 2, len(PATTERN))
    lattice = segment_lattice(*box_edges(box), 5)
    values, _ = study.simulate(lattice.reshape(-1, 2))
    values = values.reshape(lattice.shape[:2] + values.shape[1:])
    base = values[0, 0].copy()
    info = refine_segments(study, lattice, values - base, base, max_rounds=20)
    assert info["rounds"] <= 2 and info["simulations"] <= 16


@pytest.mark.parametrize("n", [1, 2, 4])
def test_least_absolute_steps_match_a_linear_program(n):
    rng = np.random.default_rng(40 + n)
    m = 60
    errors = rng.normal(size=(m, 2))
    jacobians = rng.normal(size=(m, 2, n)) * rng.uniform(0.05, 2.0, size=(m, 1, 1))
    lower = -rng.uniform(0.0, 1.0, size=(m, n))
    upper = rng.uniform(0.0, 1.0, size=(m, n))
    steps = least_absolute_steps(errors, jacobians, lower, upper)
    assert np.all(steps >= lower - 1e-15) and np.all(steps <= upper + 1e-15)
    ours = np.abs(errors + np.einsum("mij,mj->mi", jacobians, steps)).sum(axis=1)
    for i in range(m):
        cost = np.concatenate([np.zeros(n), np.ones(2)])
        a_ub = np.block([[jacobians[i], -np.eye(2)], [-jacobians[i], -np.eye(2)]])
        b_ub = np.concatenate([-errors[i], errors[i]])
        bounds = list(zip(lower[i], upper[i])) + [(0, None)] * 2
        reference = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        assert reference.status == 0
        assert ours[i] == pytest.approx(reference.fun, abs=1e-9)


def curved(points):
    """``response``'s cliff, and a narrow hump along x1 (curvature 400 against the parabola's 2)."""
    values = response(points)
    hump = 1.0 - 200.0 * (points[:, 1] - 0.7) ** 2 + 0.05 * points[:, 0]
    values[:, 1] = np.maximum(hump, 0.0)[:, None] * np.array([1.0, 0.5, 0.25])
    return values


def test_smooth_stretches_stop_short_of_the_tolerance_where_a_halving_could_gain_little():
    """In the smooth regime (offsets falling by more than SMOOTH_RATIO per halving) bisection stops below SMOOTH_BELOW.

    What the stopped intervals could still have gained is at most a third of
    their last offset (offsets 1/4, 1/16, ... of it): the hump's maximum is
    found to SMOOTH_BELOW / 3 of the peak width, with fewer simulations than
    bisecting it to the linearity tolerance; the cliff, whose offsets do not
    fall, is bisected to the switch as before.
    """
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    results = []
    for smooth_below in (lines.SMOOTH_BELOW, 0.0):
        study = FunctionStudy(box, curved)
        lattice = segment_lattice(*box_edges(box), 5)
        values, _ = study.simulate(lattice.reshape(-1, 2))
        values = values.reshape(lattice.shape[:2] + values.shape[1:])
        base = values[0, 0].copy()
        info = refine_segments(study, lattice, values - base, base, smooth_below=smooth_below)
        results.append((study.envelope.bounds[:, 0].copy(), info))
    (smooth, smooth_info), (full, full_info) = results
    peak = full[1, :, 1] - full[1, :, 0]
    assert smooth_info["simulations"] < full_info["simulations"]
    np.testing.assert_array_equal(smooth[0], full[0])  # the cliff: to the switch in both
    assert smooth[0, 0, 1] == pytest.approx(1.22, abs=1e-12)
    short = (full[1, :, 1] - smooth[1, :, 1]) / peak.max()
    assert np.all(short >= 0) and np.all(short <= lines.SMOOTH_BELOW / 3)
    np.testing.assert_allclose(full[1, :, 1], 1.05 * np.array([1.0, 0.5, 0.25]), rtol=1e-4)
