"""The refinement's gradient step (``uncertainty.refine.gradient_step``) against hand-computed moves."""

import numpy as np

from uncertainty.refine import gradient_step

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
