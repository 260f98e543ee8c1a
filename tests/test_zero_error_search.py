"""The zero-error search (``zero_error.refine_zero_errors``) on maps of two parameters to (e1, e2) whose zeros and
constrained minima are known: which instants it searches, and where its Newton steps are spent."""

import itertools

import numpy as np
import pytest

from uncertainty.search.envelope import Envelope, output_values
from uncertainty.search.zero_error import ZERO_ERROR, chord_settled, refine_zero_errors

BOX = np.array([[-1.0, 1.0], [-1.0, 1.0]])
N_T = 4
#: Per instant: e = A x + b (+ curvature x0^2 in e1).  At instant 0 the zero (0.5, -0.25) is in the box; at
#: 1 and 2 it lies outside (x0 = 1.2, then x1 = 1.05) while each error still takes the value 0 in it; at 3 e1
#: never does (e1 <= -3.5).
A = np.array([[[1.0, 0.5], [0.2, 1.0]]] * N_T)
ZEROS = np.array([[0.5, -0.25], [1.2, -0.9], [0.3, 1.05], [5.0, 0.0]])
B = -np.einsum("tij,tj->ti", A, ZEROS)


class _Study:
    """Closed-form 'simulations' of e1, e2; counts the Newton steps' Jacobian requests."""

    outputs = ("e1", "e2", "e_sum")

    def __init__(self, curvature):
        self.curvature = curvature
        self.envelope = Envelope(BOX[None], len(self.outputs), N_T)
        self.jacobian_requests = 0

    def _errors(self, points):
        e = np.einsum("tij,nj->nti", A, points) + B[None]
        e[..., 0] += self.curvature * points[:, None, 0] ** 2
        return e

    def _raw(self, points):
        raw = np.zeros((len(points), N_T, 6))
        raw[..., 0:2] = self._errors(points)
        return raw

    def simulate(self, points):
        raw = self._raw(np.atleast_2d(points))
        self.envelope.update(np.atleast_2d(points), output_values(raw, self.outputs))
        return raw

    def sensitivity_batches(self, batches):
        for points in batches:
            raw = self.simulate(points)
            dy = np.zeros((len(points), N_T, 6, 2))
            dy[..., 0:2, :] = A[None]
            dy[..., 0, 0] += 2.0 * self.curvature * np.asarray(points)[:, None, 0]
            yield points, raw, dy

    def raw_at(self, points, instants):
        raw = self.simulate(points)
        return raw[np.arange(len(raw)), instants]

    def error_sensitivities(self, points, instants):
        self.jacobian_requests += len(points)
        [(_, raw, dy)] = list(self.sensitivity_batches([np.atleast_2d(points)]))
        rows = np.arange(len(raw))
        return raw[rows, instants, 0:2], dy[rows, instants, 0:2, :]


def _lattice_minimum(study, side=2001):
    """The least e_sum at every instant over a fine grid of the box, and the grid step."""
    grid = np.linspace(-1.0, 1.0, side)
    points = np.array(list(itertools.product(grid, grid)))
    return np.abs(study._errors(points)).sum(axis=2).min(axis=0)


def _search(study):
    # The seeds: the corners and the centre, as the analysis' first stage gives them.
    study.simulate(np.array(list(itertools.product(*BOX)) + [[0.0, 0.0]]))
    return refine_zero_errors(study, BOX[None], [0])


def test_on_a_linear_map_the_chord_finds_every_zero_and_constrained_minimum_and_newton_is_not_called():
    study = _Study(curvature=0.0)
    _search(study)
    found = study.envelope.bounds[2, 0, :, 0]
    reference = _lattice_minimum(study)
    assert found[0] <= 1e-12  # the zero inside the box
    # Instants 1 and 2: the least-absolute step of the chord is the linear program's exact vertex solution,
    # which the 2001 x 2001 grid holds too (at x0 = 1, then x1 = 1).
    np.testing.assert_allclose(found[1:3], reference[1:3], rtol=0, atol=1e-12)
    assert study.jacobian_requests == 0
    # Instant 3 is out of reach (e1 > 0 on the whole box): not searched, its bound is the seeds'.
    seeds_only = _Study(curvature=0.0)
    seeds_only.simulate(np.array(list(itertools.product(*BOX)) + [[0.0, 0.0]]))
    assert found[3] == seeds_only.envelope.bounds[2, 0, 3, 0]


def test_where_the_centre_model_fails_the_chord_hands_over_to_newton():
    # x0^2 in e1: the centre's Jacobian mispredicts the iterates by far more than the tolerance.
    study = _Study(curvature=0.8)
    _search(study)
    assert study.jacobian_requests > 0
    found = study.envelope.bounds[2, 0, :, 0]
    reference = _lattice_minimum(study)
    # The zero of instant 0 moves, but stays in the box (the grid comes within its resolution of it); Newton
    # reaches it, to the search's target.
    assert reference[0] <= 1e-3
    assert found[0] <= ZERO_ERROR * study.envelope.peak_widths()[2]


@pytest.mark.parametrize("change, settled", [
    ({}, True),
    ({"moved": False}, False),  # never left the centre: no evidence of the model
    ({"stopped": False}, False),  # still improving when its iterations ran out
    ({"predicted": [[0.3, 0.2]]}, False),  # the model misses the iterate by 0.1 > the tolerance
    ({"bounds": [0.35]}, False),  # an incumbent 0.05 below the iterate: the model cannot hold there
    ({"bounds": [0.395]}, True),  # 0.005 below: within the tolerance
])
def test_chord_settled(change, settled):
    # e_sum 0.4 at the iterate, which the model predicts to within 0.005; tolerance 0.01.
    arguments = {"errors": [[0.3, 0.1]], "predicted": [[0.3, 0.105]], "moved": [True], "stopped": [True],
                 "bounds": [0.4]}
    arguments.update(change)
    assert chord_settled(**{key: np.asarray(value) for key, value in arguments.items()}, tolerance=0.01).tolist() \
        == [settled]
