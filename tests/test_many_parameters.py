"""Many uncertain parameters: the pieces that make their number a setting, checked against known answers.

* ``least_absolute_steps`` (one block-diagonal HiGHS program per chunk) against
  an independent vertex enumeration of each small linear program and against
  one ``scipy.optimize.linprog`` per problem, up to 22 variables;
* sensitivities in passes of at most 4 directions against single-direction
  runs and finite differences, with no kernel of more directions built;
* the corner ranking against a brute-force sort; its stored sensitivities,
  which the certification takes at incumbents that are corners, equal to its
  own runs' on a synthetic response; the corner ascent and
  ranked edges on a synthetic response of 8 and 14 parameters whose supremum
  is known: it sits at a switching surface that edges cut, reached as one
  coordinate tends to the surface from below;
* soundness of whole analyses of 8, 12 and all parameters (``bench.reference_many``'s
  scenarios): 512 random vectors of the alpha = 0 box (a seed the analysis
  does not use), none outside the bounds by more than 1e-9 (slow).
"""

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

import uncertainty
from uncertainty.model.parameters import INDEX, PARAMETERS
from uncertainty.model.scenario_file import from_dict
from uncertainty.search import edge_ranking
from uncertainty.search.certify import BoundCertifier
from uncertainty.search.edge_ranking import VertexRanking, search_corners_and_edges
from uncertainty.search.envelope import Envelope, output_values
from uncertainty.search.refine_steps import least_absolute_steps
from uncertainty.simulation import lanes
from uncertainty.simulation.sensitivity import DIRECTIONS_PER_PASS, output_sensitivities, pass_width, pass_widths
from uncertainty.simulation.simulate import Simulator


def vertex_enumeration(errors, jacobians, lower, upper):
    """min |e1 + J1 d| + |e2 + J2 d| over the box by enumerating every vertex of the linear program (small n)."""
    m, n = lower.shape
    best = np.abs(errors).sum(axis=1)
    for i in range(m):
        for active in ((), (0,), (1,), (0, 1)):
            for free in itertools.combinations(range(n), len(active)):
                held = [j for j in range(n) if j not in free]
                for code in itertools.product((0, 1), repeat=len(held)):
                    d = np.zeros(n)
                    d[held] = np.where(np.array(code, dtype=bool), upper[i, held], lower[i, held])
                    if active:
                        system = jacobians[i][list(active)][:, list(free)]
                        if abs(np.linalg.det(system)) < 1e-300:
                            continue
                        rest = errors[i, list(active)] + jacobians[i][list(active)] @ d
                        d[list(free)] = np.linalg.solve(system, -rest)
                        if np.any(d < lower[i] - 1e-12) or np.any(d > upper[i] + 1e-12):
                            continue
                    best[i] = min(best[i], np.abs(errors[i] + jacobians[i] @ d).sum())
    return best


def random_problems(n, m, seed):
    rng = np.random.default_rng(seed)
    errors = rng.normal(size=(m, 2))
    jacobians = rng.normal(size=(m, 2, n)) * rng.uniform(0.05, 2.0, size=(m, 1, 1))
    lower = -rng.uniform(0.0, 1.0, size=(m, n))
    upper = rng.uniform(0.0, 1.0, size=(m, n))
    errors[:3] = 0.0  # already at zero: the zero step is optimal
    return errors, jacobians, lower, upper


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_least_absolute_steps_match_a_vertex_enumeration(n):
    errors, jacobians, lower, upper = random_problems(n, 40, 70 + n)
    steps = least_absolute_steps(errors, jacobians, lower, upper)
    assert np.all(steps >= lower) and np.all(steps <= upper)
    ours = np.abs(errors + np.einsum("mij,mj->mi", jacobians, steps)).sum(axis=1)
    np.testing.assert_allclose(ours, vertex_enumeration(errors, jacobians, lower, upper), rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", [8, 22])
def test_least_absolute_steps_match_one_linear_program_each(n):
    errors, jacobians, lower, upper = random_problems(n, 300, 90 + n)  # more than one chunk
    steps = least_absolute_steps(errors, jacobians, lower, upper)
    assert np.all(steps >= lower) and np.all(steps <= upper)
    ours = np.abs(errors + np.einsum("mij,mj->mi", jacobians, steps)).sum(axis=1)
    for i in range(0, len(errors), 7):
        cost = np.concatenate([np.zeros(n), np.ones(2)])
        a_ub = np.block([[jacobians[i], -np.eye(2)], [-jacobians[i], -np.eye(2)]])
        reference = linprog(cost, A_ub=a_ub, b_ub=np.concatenate([-errors[i], errors[i]]),
                            bounds=list(zip(lower[i], upper[i])) + [(0, None)] * 2, method="highs")
        assert ours[i] == pytest.approx(reference.fun, abs=1e-9)


def test_passes_never_need_a_kernel_of_more_directions():
    assert all(1 <= pass_width(n) <= DIRECTIONS_PER_PASS for n in range(1, len(PARAMETERS) + 1))
    assert pass_width(3) == 3 and pass_width(len(PARAMETERS)) == DIRECTIONS_PER_PASS
    for n in range(1, len(PARAMETERS) + 1):
        assert sum(pass_widths(n)) == n and max(pass_widths(n)) == pass_width(n)
        assert pass_widths(n)[:-1] == [DIRECTIONS_PER_PASS] * (len(pass_widths(n)) - 1)


def test_sensitivities_in_passes_equal_single_directions_and_finite_differences():
    scenario = from_dict({"preset": "paper", "trajectory": {"duration": 0.3}})
    simulator = Simulator.from_scenario(scenario)
    names = ["v1", "d2", "m1_1", "m2_2", "r1_2", "l2_1", "I1_1", "xa_2", "v2", "r2_1"]  # 10: passes of 4, 4, 2
    indices = [INDEX[name] for name in names]
    rng = np.random.default_rng(11)
    plants = np.tile(scenario.robot, (9, 1))
    plants[:, indices] *= 1.0 + 0.03 * (2.0 * rng.random((9, len(indices))) - 1.0)
    built = set()
    original = lanes.sensitivity_kernel

    def recording(n_directions, variant):
        built.add(n_directions)
        return original(n_directions, variant)

    lanes.sensitivity_kernel = recording
    try:
        y, dy = output_sensitivities(simulator, plants, indices)
    finally:
        lanes.sensitivity_kernel = original
    assert built == {DIRECTIONS_PER_PASS, 2}  # two full passes, one of the remaining 2 directions
    _, raw = simulator.outputs(plants)
    np.testing.assert_array_equal(y, raw)
    scale = np.abs(dy).max(axis=(0, 1, 3))[None, None, :]
    for j in (0, 4, 9):
        _, single = output_sensitivities(simulator, plants, [indices[j]])
        np.testing.assert_allclose(single[..., 0] / scale, dy[..., j] / scale, rtol=0, atol=1e-12)
        step = 1e-6 * plants[:, indices[j]]
        shifted = plants.copy()
        shifted[:, indices[j]] += step
        difference = (simulator.outputs(shifted)[1] - raw) / step[:, None, None]
        np.testing.assert_allclose(difference[..., :4] / scale[..., :4], dy[..., :4, j] / scale[..., :4], atol=1e-3)


def test_the_ranking_keeps_the_best_corners_of_every_bound():
    rng = np.random.default_rng(2)
    ranking = VertexRanking(2, 1, 5, top=3)
    points = rng.integers(0, 2, size=(30, 6)).astype(float)
    points = np.unique(points, axis=0)
    values = rng.normal(size=(len(points), 2, 5))
    for part in np.array_split(np.arange(len(points)), 4):
        ranking.add(0, points[part], values[part])
    ranking.add(0, points[:5], values[:5])  # corners seen again take no second place
    for side, sign in ((0, -1.0), (1, 1.0)):
        expected = np.sort(sign * values, axis=0)[::-1][:3]  # (3, 2, 5)
        np.testing.assert_array_equal(ranking.objective[:, 0, :, side], np.moveaxis(expected, 0, -1))
        chosen = np.array(ranking.points)[ranking.ids[:, 0, :, side]]  # (2, 5, 3, n)
        for o in range(2):
            for k in range(5):
                assert len({tuple(c) for c in chosen[o, k]}) == 3


def test_stored_gradients_move_with_their_corners():
    rng = np.random.default_rng(3)
    ranking = VertexRanking(2, 1, 5, top=3)
    points = np.unique(rng.integers(0, 2, size=(30, 6)).astype(float), axis=0)
    ranking.add(0, points, rng.normal(size=(len(points), 2, 5)))
    first = np.argwhere(ranking.ids >= 0)
    ranking.store_gradients(first, ranking.ids[tuple(first.T)][:, None] * np.ones((1, 6)),  # gradient = its id
                            np.zeros((len(first), 2)), np.zeros((len(first), 2, 6)))
    ranking.add(0, np.array([[0.5] * 6]), np.full((1, 2, 5), 10.0))  # the best of every maximum, worst minimum
    held = ranking.has_gradient
    np.testing.assert_array_equal(ranking.gradients[held][:, 0], ranking.ids[held])
    assert not held[:, 0, :, 1, 0].any() and held[:, 0, :, 1, 1:].all() and held[:, 0, :, 0].all()


def test_corners_run_in_chunks_by_horizon_each_as_far_as_its_last_entry():
    ids = np.array([7, 3, 7, 9, 3, 1, 9, 4])
    instants = np.array([5, 2, 40, 0, 1, 30, 3, 2])
    chunks, horizons = edge_ranking._chunks_by_horizon(ids, instants, size=2)
    # Horizons: 9 -> 3, 3 -> 2, 4 -> 2, 1 -> 30, 7 -> 40; in that order (ties by id), two a chunk, each sorted.
    assert [chunk.tolist() for chunk in chunks] == [[3, 4], [1, 9], [7]]
    assert [horizon.tolist() for horizon in horizons] == [[2, 2], [30, 3], [40]]
    assert sorted(np.concatenate(chunks).tolist()) == sorted(set(ids.tolist()))


def test_stored_sensitivities_are_found_at_incumbents_that_are_corners_holding_their_entry():
    rng = np.random.default_rng(4)
    ranking = VertexRanking(2, 1, 5, top=2)
    points = np.unique(rng.integers(0, 2, size=(30, 6)).astype(float), axis=0)
    ranking.add(0, points, rng.normal(size=(len(points), 2, 5)))
    entries = np.argwhere(ranking.ids >= 0)
    ids = ranking.ids[tuple(entries.T)]
    # Sensitivities that name their corner and entry: gradient = id, e = (id, instant), de = slot.
    ranking.store_gradients(entries[:-1], ids[:-1, None] * np.ones((1, 6)),
                            np.column_stack([ids[:-1], entries[:-1, 2]]).astype(float),
                            entries[:-1, 4, None, None] * np.ones((1, 2, 6)))
    # The last entry's corner has no sensitivities stored for it: not covered.
    o, a, k, side, slot = entries.T
    incumbents = np.array(ranking.points)[ids]
    covered, e, de, gradient = ranking.sensitivities_at(o, a, side, k, incumbents)
    assert covered[:-1].all() and not covered[-1]
    np.testing.assert_array_equal(gradient[:, 0], ids[:-1])
    np.testing.assert_array_equal(e, np.column_stack([ids[:-1], k[:-1]]))
    np.testing.assert_array_equal(de[:, 0, 0], slot[:-1])
    # An incumbent that is no corner of the level, or a corner that does not hold the bound's entry: not covered.
    other = ranking.ids[0, 0, 0, 1, 0]
    stranger = np.flatnonzero(~np.isin(np.arange(len(ranking.points)), ranking.ids[0, 0, 0, 1]))[0]
    covered, *_ = ranking.sensitivities_at(np.array([0, 0, 0]), np.array([0, 0, 0]), np.array([1, 1, 1]),
                                           np.array([0, 0, 0]), np.array([np.full(6, 0.5), ranking.points[stranger],
                                                                          ranking.points[other]]))
    assert covered.tolist() == [False, False, True]
    # A better corner added later moves the stored ones to the next slot, with their sensitivities.
    ranking.add(0, np.array([[0.5] * 6]), np.full((1, 2, 5), 10.0))
    covered, e, _, gradient = ranking.sensitivities_at(np.array([0]), np.array([0]), np.array([1]), np.array([0]),
                                                       ranking.points[other][None])
    assert covered.tolist() == [True] and gradient[0, 0] == other and e[0, 0] == other


def test_the_certification_takes_the_corners_sensitivities_as_its_own_runs_give_them():
    n_vars = 8
    rng = np.random.default_rng(5)
    study = SyntheticStudy(n_vars, rng.normal(size=(4, n_vars)) * 0.01)
    nominal = output_values(synthetic_raw(study.scenario.robot[None], study.coefficients)[0], study.outputs)[0]
    *_, ranking = search_corners_and_edges(study, study.boxes, [0], nominal, np.array([True, True]))
    certifiers = [BoundCertifier(study, study.boxes, [0]) for _ in range(2)]
    runs = []
    for certifier, known in zip(certifiers, (None, ranking.sensitivities_at)):
        before = study.n_simulations
        certifier.refresh(known=known)
        runs.append(study.n_simulations - before)
    for name in ("gains", "gradients", "errors", "error_jacobians"):
        np.testing.assert_array_equal(getattr(certifiers[1], name), getattr(certifiers[0], name))
    assert runs[1] < runs[0] / 2


#: The synthetic switching surface: x0 = SURFACE + TILT x1.
SURFACE, TILT, CAP = 0.3, 0.1, 1e-12


def synthetic_raw(points, coefficients):
    """Raw outputs (n, 3, 6) and their gradients (n, 3, 6, n_vars) of a synthetic closed loop.

    Column 0 ("e1") is linear at instants 0 and 2; at instant 1 it adds a
    cliff: below the surface x0 < SURFACE + TILT x1 it grows like
    0.01 log10(1 / distance) towards it (capped at CAP from it), above it it is 0.
    Column 1 ("e2") is linear.
    """
    n, n_vars = points.shape
    raw = np.zeros((n, 3, 6))
    gradient = np.zeros((n, 3, 6, n_vars))
    for k in range(3):
        raw[:, k, 0] = points @ coefficients[k]
        gradient[:, k, 0] = coefficients[k]
        raw[:, k, 1] = points @ coefficients[3]
        gradient[:, k, 1] = coefficients[3]
    distance = SURFACE + TILT * points[:, 1] - points[:, 0]
    below = distance > 0
    capped = np.maximum(distance, CAP)
    raw[:, 1, 0] += np.where(below, 0.1 + 0.01 * np.log10(1.0 / capped), 0.0)
    slope = np.where(below & (distance > CAP), 0.01 / (np.log(10.0) * capped), 0.0)
    gradient[:, 1, 0, 0] += slope
    gradient[:, 1, 0, 1] -= TILT * slope
    return raw, gradient


class SyntheticStudy:
    """What ``search_corners_and_edges`` uses of ``uncertainty.search.state.AnalysisState``, on ``synthetic_raw``."""

    outputs = ("e1", "e2")
    adjoint = False  # every gradient from forward-sensitivity runs (``sensitivity_batches``)

    def __init__(self, n_vars, coefficients):
        self.indices = list(range(n_vars))
        self.coefficients = coefficients
        self.boxes = np.array([[[0.0, 1.0]] * n_vars])
        self.envelope = Envelope(self.boxes, 2, 3)
        self.n_simulations = 0

        class Scenario:
            robot = np.full(n_vars, 0.5)

        self.scenario = Scenario

    def _values(self, points):
        raw, gradient = synthetic_raw(np.atleast_2d(points), self.coefficients)
        self.n_simulations += len(raw)
        values = output_values(raw, self.outputs)
        self.envelope.update(np.atleast_2d(points), values)
        return values, raw, gradient

    def simulate_batches(self, batches):
        for points in batches:
            values, raw, _ = self._values(points)
            yield points, values, raw

    def sensitivity_batches(self, batches, horizons=None):
        """Like the study's: with ``horizons``, outputs and gradients after each point's horizon are NaN."""
        horizons = iter(horizons) if horizons is not None else None
        for points in batches:
            _, raw, gradient = self._values(points)
            if horizons is not None:
                after = np.arange(raw.shape[1])[None, :] > np.asarray(next(horizons))[:, None]
                raw[after], gradient[after] = np.nan, np.nan
            yield points, raw, gradient


@pytest.mark.parametrize("n_vars", [8, 14])
def test_ranked_edges_find_the_supremum_at_a_switching_surface(n_vars):
    rng = np.random.default_rng(n_vars)
    coefficients = rng.normal(size=(4, n_vars)) * 0.01
    coefficients[1, 0] = -0.004  # at x0 = 0 the growth towards the surface (0.0145) beats the slope
    coefficients[1, 1] = 0.02  # the surface is furthest at x1 = 1
    study = SyntheticStudy(n_vars, coefficients)
    lower_outputs = np.array([True, True])
    nominal = output_values(synthetic_raw(study.scenario.robot[None], coefficients)[0], study.outputs)[0]
    counts, _, _, _ = search_corners_and_edges(study, study.boxes, [0], nominal, lower_outputs)
    bounds = study.envelope.bounds[:, 0]
    # Linear bounds: the corners the coefficients' signs point to.
    for k in (0, 2):
        np.testing.assert_allclose(bounds[0, k], [np.minimum(coefficients[k], 0).sum(),
                                                  np.maximum(coefficients[k], 0).sum()], rtol=1e-12)
    # The supremum at instant 1: x1 = 1, the others by their signs, x0 -> SURFACE + TILT from below
    # (the growth stops CAP from the surface).
    best = np.where(coefficients[1] > 0, 1.0, 0.0)
    best[1] = 1.0
    best[0] = SURFACE + TILT - CAP
    supremum = best @ coefficients[1] + 0.1 + 0.01 * np.log10(1.0 / CAP)
    assert bounds[0, 1, 1] <= supremum + 1e-15
    assert bounds[0, 1, 1] >= supremum - 1e-9
    assert counts["ranked_edges"] < n_vars * 2 ** (n_vars - 1) / 10
    if n_vars > edge_ranking.MAX_ENUMERATED_VARIABLES:
        assert counts["corners"] < 2 ** n_vars / 10  # found by the ascent, not enumerated


class _HopCertifier:
    """What ``edge_hops`` uses of ``uncertainty.search.certify.BoundCertifier``: gains, gradients, scale, refresh."""

    def __init__(self, study, gains, gradients):
        self.gains, self.gradients = gains, gradients
        self.scale = study.envelope.peak_widths()
        self.refreshed = []

    def refresh(self, mask=None, known=None):
        self.refreshed.append(mask.copy())


def test_an_edge_hop_reaches_the_switching_surface_on_the_parallel_edge():
    """The incumbent lies on an edge with x1 at the wrong end; the hop flips x1 and finds the surface there."""
    n_vars = 5
    coefficients = np.zeros((4, n_vars))
    # At instant 1, x1 rises more than its moving the surface away costs, 0.2 from the surface.
    coefficients[1] = [0.0, 0.003, 0.001, -0.001, 0.0005]
    coefficients[0, 0] = coefficients[2, 0] = coefficients[3, 0] = 1e-3
    study = SyntheticStudy(n_vars, coefficients)
    on_edge = np.array([SURFACE - 0.2, 0.0, 1.0, 0.0, 1.0])  # x0 free
    study._values(np.vstack([on_edge, np.full(n_vars, 0.5), np.zeros(n_vars), np.ones(n_vars)]))
    o, a, k, side = 0, 0, 1, 1
    assert np.array_equal(study.envelope.arguments[o, a, k, side], on_edge)
    gains = np.zeros((2, 1, 2, 3))
    gains[o, a, side, k] = 1.0  # uncertified
    gradients = np.zeros((2, 1, 2, 3, n_vars))
    gradients[o, a, side, k] = synthetic_raw(on_edge[None], coefficients)[1][0, k, 0]
    certifier = _HopCertifier(study, gains, gradients)
    nominal = output_values(synthetic_raw(study.scenario.robot[None], coefficients)[0], study.outputs)[0]
    before = study.envelope.bounds[o, a, k, side]
    searched = {}
    counts = edge_ranking.edge_hops(study, certifier, study.boxes, [0], nominal, np.array([True, True]), 1e-4,
                                    searched=searched)
    assert counts["edge_hops"] == 1 and counts["edge_hop_simulations"] > 0
    hopped = np.array([0.0, 1.0, 1.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0, 0.0, 1.0])
    np.testing.assert_array_equal(np.hstack(searched[0]), np.hstack(hopped)[None])
    # The supremum: x1 = 1 (and x2 = 1, x4 = 1, x3 = 0 where they already are), x0 -> SURFACE + TILT from below.
    best = np.array([SURFACE + TILT - CAP, 1.0, 1.0, 0.0, 1.0])
    supremum = best @ coefficients[1] + 0.1 + 0.01 * np.log10(1.0 / CAP)
    after = study.envelope.bounds[o, a, k, side]
    assert after > before + 0.1
    assert supremum - 1e-9 <= after <= supremum + 1e-15
    assert len(certifier.refreshed) == 1 and certifier.refreshed[0][o, a, side, k]
    # An edge searched before (here: by this hop) is not searched again.
    simulations = study.n_simulations
    again = edge_ranking.edge_hops(study, certifier, study.boxes, [0], nominal, np.array([True, True]), 1e-4,
                                   searched=searched)
    assert again == {"edge_hops": 0, "edge_hop_simulations": 0} and study.n_simulations == simulations


def test_no_edge_hop_without_a_first_order_promise():
    """Certified bounds, corner incumbents, and a promise beyond ``HOP_MAX_PROMISE`` make no hop."""
    n_vars = 4
    coefficients = np.zeros((4, n_vars))
    coefficients[1, 1] = 0.003
    study = SyntheticStudy(n_vars, coefficients)
    on_edge = np.array([SURFACE - 0.2, 0.0, 1.0, 0.0])
    study._values(np.vstack([on_edge, np.ones(n_vars)]))
    nominal = output_values(synthetic_raw(study.scenario.robot[None], coefficients)[0], study.outputs)[0]
    gradients = np.zeros((2, 1, 2, 3, n_vars))
    gradients[0, 0, 1, 1] = synthetic_raw(on_edge[None], coefficients)[1][0, 1, 0]
    certified = _HopCertifier(study, np.zeros((2, 1, 2, 3)), gradients)
    simulations = study.n_simulations
    counts = edge_ranking.edge_hops(study, certified, study.boxes, [0], nominal, np.array([True, True]), 1e-4)
    assert counts == {"edge_hops": 0, "edge_hop_simulations": 0} and study.n_simulations == simulations
    gains = np.zeros((2, 1, 2, 3))
    gains[0, 0, 1, 1] = 1.0
    steep = gradients.copy()
    steep[0, 0, 1, 1, 1] = 2.0 * edge_ranking.HOP_MAX_PROMISE * certified.scale[0]
    counts = edge_ranking.edge_hops(study, _HopCertifier(study, gains, steep), study.boxes, [0], nominal,
                                    np.array([True, True]), 1e-4)
    assert counts["edge_hops"] == 0
    counts = edge_ranking.edge_hops(study, _HopCertifier(study, gains, gradients), study.boxes, [0], nominal,
                                    np.array([True, True]), 1e-4)
    assert counts["edge_hops"] == 1


def many_scenario(name):
    from bench.reference_many import scenario

    return scenario(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["8", "12", "all"])
def test_many_parameters_are_sound(name):
    scenario = many_scenario(name)
    result = uncertainty.analyze(scenario, progress=False)
    assert len(result.uncertain) == {"8": 8, "12": 12}.get(name, len(scenario.uncertain))
    rng = np.random.default_rng(135792468)  # not the analysis seed (0)
    box = result.boxes[0]
    points = box[:, 0] + rng.random((512, len(box))) * (box[:, 1] - box[:, 0])
    plants = np.tile(scenario.robot, (512, 1))
    plants[:, [INDEX[parameter] for parameter in result.uncertain]] = points
    values = output_values(Simulator.from_scenario(scenario).outputs(plants)[1], result.outputs)
    lower, upper = result.bounds[:, 0, :, 0], result.bounds[:, 0, :, 1]
    assert np.max(lower[None] - values) <= 1e-9
    assert np.max(values - upper[None]) <= 1e-9
    assert np.all(result.bounds[:, 0, :, 0] <= result.bounds[:, 1, :, 0])
    assert np.all(result.bounds[:, 1, :, 1] <= result.bounds[:, 0, :, 1])
    share = result.contributions("e1", 0.0)
    width = result.bound("e1", 0.0) @ np.array([-1.0, 1.0])
    np.testing.assert_allclose(share[width > 0].sum(axis=1), 1.0, rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_compiled_interval_test_decides_as_numpy(seed):
    from uncertainty.search import lines, native_segments

    if not native_segments.available():
        pytest.skip("no C compiler: the numpy test is the one used")
    rng = np.random.default_rng(seed)
    boxes = np.array([[[0.0, 1.0]] * 3, [[0.2, 0.8]] * 3, [[0.5, 0.5]] * 3])
    envelope = Envelope(boxes, 4, 300)
    envelope.bounds[..., 0] = rng.normal(size=(4, 3, 300)) - 1.0
    envelope.bounds[..., 1] = envelope.bounds[..., 0] + 2.0
    n = 400
    middle = rng.random((n, 3))
    # Ends near one bound or far from both, midpoints more or less off the chord.
    base = np.where(rng.random((n, 1, 1)) < 0.5, envelope.bounds[None, :, 0, :, 1], 0.0)
    y_left = (base + rng.normal(size=(n, 4, 300)) * 0.05 - 0.06).astype(np.float32)
    y_right = (y_left + rng.normal(size=y_left.shape) * 1e-3).astype(np.float32)
    y_middle = (0.5 * (y_left + y_right) + rng.normal(size=y_left.shape) * 10.0 ** rng.uniform(-7, -3, (n, 1, 1)))
    y_middle = y_middle.astype(np.float32)
    lower_outputs = np.array([True, False, True, True])
    zero = np.zeros((4, 300))  # the base of the deviations (n_outputs, n_t)
    # Parents' offsets from a fifth to ten times the intervals' own: some entries in the smooth regime.
    parent = (lines.midpoint_offsets(y_left, y_middle, y_right) * 10.0 ** rng.uniform(-0.7, 1.0, y_left.shape))
    parent = parent.astype(np.float32)
    for tolerance, reach, max_reach, parent_offset, below in ((2e-5, 4.0, 3e-2, None, 0.0),
                                                              (3e-4, 2.0, 1e-2, None, 0.0),
                                                              (2e-5, 4.0, 3e-2, parent, 1e-3),
                                                              (2e-5, 4.0, 3e-2, parent, 1e-1)):
        decisions = [lines._open(envelope, middle, y_left, y_middle, y_right, tolerance, lower_outputs, zero, reach,
                                 max_reach, native=native, parent_offset=parent_offset, smooth_below=below)
                     for native in (False, True)]
        assert 0.1 < decisions[0].mean() < 0.9
        np.testing.assert_array_equal(decisions[1], decisions[0])
    # Every entry's offset a tenth of its parent's (all of them below a tenth of the peak width, 2): all smooth,
    # every interval closed; the same with offsets a half of their parents' (a kink's) keeps the plain decision.
    own = lines.midpoint_offsets(y_left, y_middle, y_right)
    plain = lines._open(envelope, middle, y_left, y_middle, y_right, 2e-5, lower_outputs, zero, 4.0, 3e-2)
    for factor, below, expected in ((10.0, 1e-1, np.zeros(n, dtype=bool)), (10.0, 0.0, plain), (2.0, 1e-1, plain)):
        for native in (False, True):
            decision = lines._open(envelope, middle, y_left, y_middle, y_right, 2e-5, lower_outputs, zero, 4.0, 3e-2,
                                   native=native, parent_offset=own * np.float32(factor), smooth_below=below)
            np.testing.assert_array_equal(decision, expected, err_msg=f"{factor}, {below}, native {native}")
