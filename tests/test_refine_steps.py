"""The refinement's steps (gradient, compass, parallel tangents, quasi-Newton) and its trust-region promise, against
hand-computed moves; the refinement itself on a ridge, where only moves of one coordinate rise, and in a narrow curved
valley of a quadratic, where its BFGS models find the crest."""

import warnings

import numpy as np

from uncertainty.search import refine as refine_module
from uncertainty.search import refine_steps
from uncertainty.search.certify import first_order_gains
from uncertainty.search.envelope import Envelope
from uncertainty.search.refine import (
    INITIAL_RADIUS,
    refine,
    trust_region_gains,
)
from uncertainty.search.refine_steps import (
    PARALLEL_TANGENTS,
    bfgs_update,
    compass_steps,
    gradient_step,
    gradient_steps,
    parallel_tangent_steps,
    quasi_newton_steps,
    secant_pairs,
)
from uncertainty.search.zero_error import (
    ZERO_REACH,
    _zero_in_reach,
)

BOX = np.array([[0.0, 2.0], [10.0, 20.0], [-1.0, 1.0]])


def test_the_step_is_the_scaled_gradient_of_inf_norm_radius():
    point = np.array([1.0, 15.0, 0.0])
    gradient = np.array([2.0, -0.1, 0.5])  # scaled by the widths: 4, -1, 1
    step = gradient_step(point, gradient, BOX, 1.0, 0.25)
    np.testing.assert_allclose(step, point + 0.25 * np.array([2.0, 10.0, 2.0]) * np.array([1.0, -0.25, 0.25]),
                               rtol=1e-15)
    np.testing.assert_allclose(gradient_step(point, gradient, BOX, -1.0, 0.25) - point, point - step, rtol=1e-15)


def test_a_coordinate_held_at_its_end_does_not_scale_the_step_of_the_others():
    """x0 at its upper end with the gradient pushing it further out: the others take the whole radius."""
    point = np.array([2.0, 15.0, 0.0])
    gradient = np.array([100.0, 0.1, -0.05])  # x0 would set the scale and be clipped back
    step = gradient_step(point, gradient, BOX, 1.0, 0.25)
    # Scaled gradient of the others: 0.1 * 10 = 1 (the scale) and -0.05 * 2 = -0.1.
    np.testing.assert_allclose(step, [2.0, 15.0 + 0.25 * 10.0, 0.0 - 0.25 * 2.0 * 0.1], rtol=1e-15)
    # The same coordinate at its lower end, pushed outward by a minimum: likewise.
    point = np.array([0.0, 15.0, 0.0])
    step = gradient_step(point, gradient, BOX, -1.0, 0.25)
    np.testing.assert_allclose(step, [0.0, 15.0 - 0.25 * 10.0, 0.0 + 0.25 * 2.0 * 0.1], rtol=1e-15)


def test_no_feasible_move_gives_no_step():
    point = np.array([2.0, 20.0, -1.0])
    assert gradient_step(point, np.array([1.0, 1.0, -1.0]), BOX, 1.0, 0.25) is None
    assert gradient_step(point, np.zeros(3), BOX, 1.0, 0.25) is None


def test_many_steps_at_once_equal_the_single_ones():
    rng = np.random.default_rng(3)
    points = BOX[:, 0] + rng.random((20, 3)) * (BOX[:, 1] - BOX[:, 0])
    points[:5, 0] = BOX[0, 1]  # at an end, pushed further out by some gradients
    gradients = rng.normal(size=(20, 3))
    gradients[7] = 0.0
    directions = np.where(rng.random(20) < 0.5, 1.0, -1.0)
    radii = rng.uniform(0.01, 0.3, 20)
    steps = gradient_steps(points, gradients, np.broadcast_to(BOX, (20, 3, 2)), directions, radii)
    for i in range(20):
        single = gradient_step(points[i], gradients[i], BOX, directions[i], radii[i])
        if single is None:
            assert np.all(np.isnan(steps[i]))
        else:
            np.testing.assert_array_equal(steps[i], single)


def test_compass_moves_one_coordinate_the_way_its_gradient_component_rises():
    point = np.array([[1.0, 15.0, 0.0]])
    gradient = np.array([[2.0, -0.1, 0.0]])  # x2: no slope, no move
    steps = compass_steps(point, gradient, BOX[None], np.array([1.0]), np.array([0.25]))
    assert steps.shape == (3, 3)
    np.testing.assert_allclose(steps[0], [1.0 + 0.25 * 2.0, 15.0, 0.0], rtol=1e-15)
    np.testing.assert_allclose(steps[1], [1.0, 15.0 - 0.25 * 10.0, 0.0], rtol=1e-15)
    assert np.all(np.isnan(steps[2]))
    # A minimum moves the other way.
    steps = compass_steps(point, gradient, BOX[None], np.array([-1.0]), np.array([0.25]))
    np.testing.assert_allclose(steps[:2], [[0.5, 15.0, 0.0], [1.0, 17.5, 0.0]], rtol=1e-15)


def test_compass_moves_are_clipped_to_the_box_and_none_leaves_an_end_outward():
    points = np.array([[1.9, 20.0, 0.0], [0.5, 12.0, 0.0]])
    gradients = np.array([[1.0, 1.0, -1.0], [-1.0, 1.0, 1.0]])
    steps = compass_steps(points, gradients, np.broadcast_to(BOX, (2, 3, 2)), np.array([1.0, 1.0]),
                          np.array([0.25, 0.5])).reshape(3, 2, 3)  # block j moves coordinate j
    np.testing.assert_allclose(steps[0, 0], [2.0, 20.0, 0.0])  # clipped at x0's upper end
    assert np.all(np.isnan(steps[1, 0]))  # x1 at its upper end, rising outward: no move
    np.testing.assert_allclose(steps[2, 0], [1.9, 20.0, -0.5])
    np.testing.assert_allclose(steps[:, 1], [[0.0, 12.0, 0.0], [0.5, 17.0, 0.0], [0.5, 12.0, 1.0]])


def test_no_compass_move_promises_less_than_the_least_gain():
    point = np.array([[1.0, 15.0, 0.0]])
    gradient = np.array([[2.0, -0.1, 0.01]])  # first-order gains at radius 0.25: 1.0, 0.25, 0.005
    steps = compass_steps(point, gradient, BOX[None], np.array([1.0]), np.array([0.25]), least_gain=0.01)
    assert np.all(np.isfinite(steps[:2])) and np.all(np.isnan(steps[2]))
    # The gain of a move clipped at the box's end is that of the clipped move: x0 moves by 0.1 only.
    steps = compass_steps(np.array([[1.9, 15.0, 0.0]]), gradient, BOX[None], np.array([1.0]), np.array([0.25]),
                          least_gain=np.array([0.3]))
    assert np.all(np.isnan(steps))


class _RidgeStudy:
    """Two instants of one output over the unit square: a ridge along x0 = 0.5 at instant 0, a slope at instant 1.

    Instant 0: f = 0.1 x1 - |x0 - 0.5|, whose maximum over the box is on the ridge, at (0.5, 1).  From an
    incumbent just off the ridge the gradient is (-1, 0.1) (scaled: it is the box's), and the gradient step
    crosses the ridge and falls at every radius; moving x1 alone rises.  Instant 1: f = x0 + x1, which
    gradient steps climb for a few rounds (a refinement round stops once no bound improves).
    """

    outputs = ("xp",)
    indices = [0, 1]

    def __init__(self, box):
        self.envelope = Envelope(box[None], 1, 2)

    @staticmethod
    def values(points):
        points = np.atleast_2d(points)
        return np.stack([0.1 * points[:, 1] - np.abs(points[:, 0] - 0.5), points[:, 0] + points[:, 1]], axis=-1)

    @staticmethod
    def gradients(points):
        points = np.atleast_2d(points)
        ridge = np.stack([-np.sign(points[:, 0] - 0.5), np.full(len(points), 0.1)], axis=-1)
        return np.stack([ridge, np.ones_like(ridge)], axis=1)  # (n, instant, variable)

    def simulate(self, points):
        values = self.values(points)[:, None, :]
        self.envelope.update(np.atleast_2d(points), values)
        return values, None

    def simulate_batches(self, batches):
        for points in batches:
            values, raw = self.simulate(points)
            yield points, values, raw

    def simulate_batches_with_states(self, batches):
        for points, values, _ in self.simulate_batches(batches):
            no_run = np.zeros((len(points), 2, 6))  # nothing is swept from these: the certifier is analytic
            yield points, values, no_run, no_run

    def hold_runs(self, incumbents, points, states, raw):
        pass

    def forget_runs(self):
        pass


class _RidgeCertifier:
    """The first-order test of ``uncertainty.search.certify.BoundCertifier``, from the analytic gradients."""

    def __init__(self, study, box):
        self.study, self.box = study, box
        self.scale = study.envelope.peak_widths()
        self.gains = np.zeros((1, 1, 2, 2))
        self.gradients = np.zeros(self.gains.shape + (2,))
        self.errors = np.zeros(self.gains.shape + (2,))
        self.error_jacobians = np.zeros(self.gains.shape + (2, 2))

    def refresh(self, mask=None):
        mask = np.ones(self.gains.shape, dtype=bool) if mask is None else mask
        for o, a, side, k in np.argwhere(mask):
            point = self.study.envelope.arguments[o, a, k, side]
            gradient = self.study.gradients(point)[0, k]
            self.gradients[o, a, side, k] = gradient
            direction = 1.0 if side else -1.0
            self.gains[o, a, side, k] = first_order_gains(point[None], gradient[None], self.box, direction)[0] / \
                self.scale[o]


def test_the_refinement_climbs_a_ridge_along_the_coordinate_that_rises():
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    study = _RidgeStudy(box)
    on_ridge = np.array([0.5 + 1e-9, 0.2])
    study.simulate(np.array([on_ridge, [0.0, 0.0]]))
    certifier = _RidgeCertifier(study, box)
    certifier.refresh()
    start = study.envelope.bounds[0, 0, 0, 1]
    # The gradient step falls at the first radius, and at every smaller one.
    for radius in (INITIAL_RADIUS, INITIAL_RADIUS / 4, INITIAL_RADIUS / 16):
        step = gradient_step(on_ridge, certifier.gradients[0, 0, 1, 0], box, 1.0, radius)
        assert study.values(step)[0, 0] < start
    refine(study, certifier, box[None], tolerance=1e-4)
    climbed = study.envelope.bounds[0, 0, 0, 1]
    incumbent = study.envelope.arguments[0, 0, 0, 1]
    # Up the ridge by at least 5 moves of x1 by a sixteenth of the box (0.1 / 16 each), never past its top.
    assert climbed >= start + 5 * 0.1 / 16
    assert climbed <= 0.1
    assert incumbent[0] == on_ridge[0]


def test_parallel_tangents_extend_the_last_two_moves_inside_the_box(monkeypatch):
    assert PARALLEL_TANGENTS == (1.0,)  # the quasi-Newton step measures how far to go along the line
    monkeypatch.setattr(refine_steps, "PARALLEL_TANGENTS", (1.0, 2.0, 4.0))
    points = np.array([[1.0, 15.0, 0.0], [1.0, 15.0, 0.0], [1.5, 12.0, 0.5]])
    earlier = np.array([[0.8, 14.0, 0.0], [np.nan, np.nan, np.nan], [1.5, 12.0, 0.5]])  # none, and no move
    steps = parallel_tangent_steps(points, earlier, np.broadcast_to(BOX, (3, 3, 2))).reshape(3, 3, 3)
    np.testing.assert_allclose(steps[:, 0], [[1.2, 16.0, 0.0], [1.4, 17.0, 0.0], [1.8, 19.0, 0.0]], rtol=1e-15)
    assert np.all(np.isnan(steps[:, 1:]))
    # Far enough out, the line leaves the box: clipped to it.
    far = parallel_tangent_steps(np.array([[1.9, 19.0, 0.0]]), np.array([[1.0, 15.0, 0.0]]), BOX[None])
    np.testing.assert_allclose(far[-1], [2.0, 20.0, 0.0])


class _Certifier:
    def __init__(self, gradients, scale):
        self.gradients = gradients
        self.scale = scale


class _Arguments:
    def __init__(self, arguments):
        self.arguments = arguments


def test_the_promise_in_a_trust_region_is_the_linear_gain_to_its_edges():
    # One output, one level, one instant; a maximum (side 1) at the point below.
    point = np.array([1.8, 15.0, 0.0])
    arguments = np.zeros((1, 1, 1, 2, 3))
    arguments[0, 0, 0, 1] = point
    gradients = np.zeros((1, 1, 2, 1, 3))
    gradients[0, 0, 1, 0] = [1.0, -0.5, 2.0]
    radius = np.full((1, 1, 2, 1), 0.25)
    promise = trust_region_gains(_Arguments(arguments), _Certifier(gradients, np.array([2.0])), BOX[None],
                                 np.array([[0, 0, 1, 0]]), radius)
    # Up in x0 to the box's end (0.2, not the radius' 0.5), down in x1 by 2.5, up in x2 by 0.5; over the scale 2.
    np.testing.assert_allclose(promise, [(1.0 * 0.2 + 0.5 * 2.5 + 2.0 * 0.5) / 2.0], rtol=1e-14)


class _Envelope:
    def __init__(self, bounds):
        self.bounds = bounds

    def peak_widths(self):
        return np.max(self.bounds[..., 1] - self.bounds[..., 0], axis=(1, 2))


class _Study:
    def __init__(self, outputs, bounds):
        self.outputs = outputs
        self.envelope = _Envelope(bounds)


def test_a_zero_error_is_out_of_reach_where_an_error_envelope_is_clear_of_zero():
    # Two outputs e1, e2, one level, four instants; peak widths 1.0 (e1) and 2.0 (e2).
    bounds = np.zeros((2, 1, 4, 2))
    bounds[0, 0] = [[-0.5, 0.5], [0.04, 1.04], [0.06, 1.06], [-1.0, 0.0]]
    bounds[1, 0] = [[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0], [0.09, 2.09]]
    study = _Study(("e1", "e2"), bounds)
    instants = np.arange(4)
    assert ZERO_REACH == 0.05  # of the peak width: a margin of 0.05 for e1, 0.1 for e2
    np.testing.assert_array_equal(_zero_in_reach(study, 0, instants), [True, True, False, True])
    np.testing.assert_array_equal(_zero_in_reach(study, 0, instants[2:]), [False, True])
    # Without e1 and e2 among the outputs nothing is ruled out.
    assert _zero_in_reach(_Study(("e1", "xp"), bounds), 0, instants).all()


def test_a_bfgs_update_meets_the_secant_condition_and_keeps_the_model_positive_definite():
    rng = np.random.default_rng(5)
    factors = rng.normal(size=(6, 3, 3))
    hessians = np.einsum("nij,nkj->nik", factors, factors) + 0.1 * np.eye(3)
    steps = rng.normal(size=(6, 3))
    changes = rng.normal(size=(6, 3))
    changes[:3] = np.einsum("nij,nj->ni", hessians[:3] * 2.0, steps[:3])  # curving up along the step
    changes[3] = -steps[3]  # curving down: no update
    updated, ok = bfgs_update(hessians, steps, changes)
    expected = np.einsum("ni,ni->n", steps, changes) > 0
    np.testing.assert_array_equal(ok, expected)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", updated[ok], steps[ok]), changes[ok], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(updated[~ok], hessians[~ok])
    np.testing.assert_allclose(updated, updated.transpose(0, 2, 1), rtol=0, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(updated) > 0)


def _concave_quadratic(centre, curvature):
    """f(x) = -(x - c)^T A (x - c) / 2 and its gradient, for points (n, n_vars)."""
    def values(points):
        d = np.atleast_2d(points) - centre
        return -0.5 * np.einsum("ni,ij,nj->n", d, curvature, d)

    def gradients(points):
        return -(np.atleast_2d(points) - centre) @ curvature
    return values, gradients


def test_the_quasi_newton_step_of_the_exact_model_lands_on_the_extremum():
    box = np.array([[0.0, 2.0], [10.0, 20.0], [-1.0, 1.0]])
    width = box[:, 1] - box[:, 0]
    centre = np.array([1.2, 13.0, 0.1])
    curvature = np.array([[4.0, 1.0, 0.0], [1.0, 0.5, 0.1], [0.0, 0.1, 3.0]])
    values, gradients = _concave_quadratic(centre, curvature)
    # The model of -f in box-width units: W A W.
    model = width[:, None] * curvature * width[None, :]
    points = np.array([[0.9, 14.0, -0.2], [1.5, 12.0, 0.5]])
    steps = quasi_newton_steps(points, gradients(points), np.stack([model, model]), np.stack([box, box]),
                               np.array([1.0, 1.0]), np.array([1.0, 1.0]))
    np.testing.assert_allclose(steps, [centre, centre], rtol=1e-12)
    # A minimum of -f is the same point; a shorter radius shortens the step along the same direction.
    minimum = quasi_newton_steps(points[:1], -gradients(points[:1]), model[None], box[None], np.array([-1.0]),
                                 np.array([1.0]))
    np.testing.assert_allclose(minimum[0], centre, rtol=1e-12)
    short = quasi_newton_steps(points[:1], gradients(points[:1]), model[None], box[None], np.array([1.0]),
                               np.array([0.01]))
    move = (short[0] - points[0]) / width
    np.testing.assert_allclose(np.max(np.abs(move)), 0.01, rtol=1e-12)
    full = (centre - points[0]) / width
    np.testing.assert_allclose(move / np.max(np.abs(move)), full / np.max(np.abs(full)), rtol=1e-12)
    assert values(short)[0] > values(points[:1])[0]


def test_a_quasi_newton_step_keeps_the_coordinates_the_gradient_pushes_out_of_the_box():
    box = np.array([[0.0, 2.0], [10.0, 20.0], [-1.0, 1.0]])
    point = np.array([[2.0, 12.0, 0.0]])  # x0 at its upper end, pushed outward
    gradient = np.array([[1.0, 0.3, -0.2]])
    model = np.eye(3)[None]
    step = quasi_newton_steps(point, gradient, model, box[None], np.array([1.0]), np.array([1.0]))
    assert step[0, 0] == 2.0
    # On the free coordinates the step solves the identity model: the gradient in box widths, (3, -0.4),
    # shortened to the radius 1 (by 3) and clipped to the box.
    np.testing.assert_allclose(step[0, 1:], [20.0, -1.0 + 2.0 * (0.5 - 0.4 / 3.0)], rtol=1e-12)
    # Every coordinate at an end the gradient pushes out of: no step.
    corner = quasi_newton_steps(np.array([[2.0, 20.0, -1.0]]), gradient, model, box[None], np.array([1.0]),
                                np.array([1.0]))
    assert np.all(np.isnan(corner))


def test_a_quasi_newton_step_keeps_a_coordinate_of_zero_width_and_warns_of_nothing():
    box = np.array([[0.0, 2.0], [15.0, 15.0], [-1.0, 1.0]])  # x1 crisp at this level
    point = np.array([[1.0, 15.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        step = quasi_newton_steps(point, np.array([[1.0, 5.0, 0.5]]), np.eye(3)[None], box[None], np.array([1.0]),
                                  np.array([0.25]))
        s, y = secant_pairs(point, np.zeros((1, 3)), point + [[0.5, 0.0, 0.1]], np.ones((1, 3)), box[None],
                            np.array([1.0]))
    assert step[0, 1] == 15.0
    np.testing.assert_allclose(step[0, [0, 2]], [1.0 + 0.25 * 2.0, 0.0 + 0.25 * 2.0 * 0.5], rtol=1e-12)
    assert np.all(np.isfinite(s)) and s[0, 1] == 0.0 and y[0, 1] == 0.0


def test_secant_pairs_are_those_of_the_function_the_models_minimise_in_box_widths():
    box = np.array([[0.0, 2.0], [10.0, 20.0]])
    s, y = secant_pairs(np.array([[1.0, 12.0]]), np.array([[0.5, 1.0]]), np.array([[1.5, 14.0]]),
                        np.array([[0.1, 2.0]]), box[None], np.array([-1.0]))
    np.testing.assert_allclose(s, [[0.25, 0.2]], rtol=1e-15)
    np.testing.assert_allclose(y, [[(0.1 - 0.5) * 2.0, (2.0 - 1.0) * 10.0]], rtol=1e-15)


class _ValleyStudy(_RidgeStudy):
    """Both instants: a concave quadratic over the unit square whose crest lies in a narrow ridge at an angle
    (curvatures 10 and 1 across and along it), the maximum inside the square."""

    angle = 0.6
    rotation = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
    curvature = rotation.T @ np.diag([10.0, 1.0]) @ rotation
    centre = np.array([0.62, 0.41])

    @classmethod
    def values(cls, points):
        value = _concave_quadratic(cls.centre, cls.curvature)[0](points)
        return np.stack([value, value], axis=-1)

    @classmethod
    def gradients(cls, points):
        gradient = _concave_quadratic(cls.centre, cls.curvature)[1](points)
        return np.stack([gradient, gradient], axis=1)


def _valley_refined(rounds):
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    study = _ValleyStudy(box)
    study.simulate(np.array([[0.2, 0.5], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
    certifier = _RidgeCertifier(study, box)
    certifier.refresh()
    refine(study, certifier, box[None], tolerance=1e-12, max_rounds=rounds)
    return study.envelope.bounds[0, 0, 0, 1], study.envelope.arguments[0, 0, 0, 1]


def test_the_refinement_finds_the_top_of_a_narrow_ridge_by_its_bfgs_models(monkeypatch):
    top, incumbent = _valley_refined(12)
    np.testing.assert_allclose(incumbent, _ValleyStudy.centre, atol=1e-6)
    assert top > -1e-10
    # Without the quasi-Newton steps every step of the second round overshoots the ridge and the refinement stops.
    monkeypatch.setattr(refine_module, "quasi_newton_steps", lambda points, *args: np.full(points.shape, np.nan))
    without, _ = _valley_refined(12)
    assert without < -1e-3


def test_two_lean_rounds_in_a_row_end_the_refinement(monkeypatch):
    box = np.array([[0.0, 1.0], [0.0, 1.0]])

    def rounds_run():
        study = _ValleyStudy(box)
        study.simulate(np.array([[0.2, 0.5], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
        certifier = _RidgeCertifier(study, box)
        certifier.refresh()
        return refine(study, certifier, box[None], tolerance=1e-12, max_rounds=12)["rounds"]

    assert rounds_run() == 6  # stopped by SETTLED: the last round moved no bound by more than 1e-4 of the peak
    # Where every round is lean, the second is the last (the third with LEAN_ROUNDS = 3).
    monkeypatch.setattr(refine_module, "MIN_YIELD", np.inf)
    assert rounds_run() == 2
    monkeypatch.setattr(refine_module, "LEAN_ROUNDS", 3)
    assert rounds_run() == 3


def test_the_refinement_says_whether_it_settled_or_ran_out_of_rounds():
    box = np.array([[0.0, 1.0], [0.0, 1.0]])

    def refined(max_rounds):
        study = _ValleyStudy(box)
        study.simulate(np.array([[0.2, 0.5], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]))
        certifier = _RidgeCertifier(study, box)
        certifier.refresh()
        return refine(study, certifier, box[None], tolerance=1e-12, max_rounds=max_rounds)

    settled = refined(12)  # stopped by SETTLED in its sixth round
    assert settled["rounds"] == 6 and settled["settled"] is True
    ran_out = refined(3)  # its third round still moved the bound by more than SETTLED
    assert ran_out["rounds"] == 3 and ran_out["settled"] is False
