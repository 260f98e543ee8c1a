"""The pieces both reference builds share (``bench.reference_common``), against answers worked out by hand."""

import numpy as np
import pytest

from bench import reference_common as common


def test_the_kink_step_reaches_a_zero_inside_its_trust_region_and_stops_at_its_edge():
    jacobian = np.array([[1.0, 0.0], [0.0, 2.0]])
    e = np.array([0.01, -0.02])  # zero at du = (-0.01, 0.01)
    u = np.array([0.5, 0.5])
    np.testing.assert_allclose(common.kink_step(jacobian, e, u, radius=0.05), [-0.01, 0.01], atol=1e-12)
    # A trust region of 0.005: the best is its corner towards the zero.
    np.testing.assert_allclose(common.kink_step(jacobian, e, u, radius=0.005), [-0.005, 0.005], atol=1e-12)
    # The unit box bounds the step too: from u = 0 no step goes below 0.
    np.testing.assert_allclose(common.kink_step(jacobian, e, np.zeros(2), radius=0.05), [0.0, 0.01], atol=1e-12)


def test_forward_steps_turn_back_at_the_upper_end():
    np.testing.assert_array_equal(common.forward_steps(np.array([0.0, 0.5, 1.0])),
                                  [common.FD_STEP, common.FD_STEP, -common.FD_STEP])


def test_unit_coordinates_go_there_and_back():
    box = np.array([[1.0, 3.0], [-2.0, -1.0], [5.0, 5.0]])
    points = np.array([[2.0, -1.5, 5.0], [1.0, -1.0, 5.0]])
    u = common.unit(box, points)
    np.testing.assert_array_equal(u, [[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(common.from_unit(box, u), points)
    np.testing.assert_array_equal(common.from_unit(box, np.array([[2.0, -1.0, 0.3]])), [[3.0, -2.0, 5.0]])


def test_segments_and_the_side_of_a_jump():
    points = common.segment_points(np.array([[0.0, 1.0]]), np.array([[1.0, 3.0]]), 5)
    np.testing.assert_array_equal(points[0], [[0.0, 1.0], [0.25, 1.5], [0.5, 2.0], [0.75, 2.5], [1.0, 3.0]])
    a, b = np.zeros((2, 3)), np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    peaks = np.array([1.0, 10.0])
    assert common.jump_is_left(b.copy(), a, b, peaks)  # the middle already has b's values
    assert not common.jump_is_left(a.copy(), a, b, peaks)
    # Relative to the peaks (1 and 100): the middle is 0.2 of the way in output 0, 0.09 in output 1 (which,
    # not scaled, would put the jump on the left: 9 against 1).
    a, b, middle = np.array([[0.0], [0.0]]), np.array([[1.0], [10.0]]), np.array([[0.2], [9.0]])
    assert not common.jump_is_left(middle, a, b, np.array([1.0, 100.0]))


def test_spread_and_relative_errors_leave_out_what_is_not_finite():
    stacked = np.array([[1.0, np.inf, np.nan], [3.0, 2.0, np.nan]])
    np.testing.assert_array_equal(common.spread(stacked), [2.0, 0.0, 0.0])
    bounds = np.zeros((1, 1, 2, 2))
    source = np.array([[[[0.5, -1.0], [np.inf, 0.0]]]])
    np.testing.assert_array_equal(common.relative_errors(source, bounds, np.array([[2.0]])),
                                  [[[[0.25, 0.5], [np.inf, 0.0]]]])


def test_a_missing_cache_file_names_what_builds_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="build it with"):
        common.read_npz(tmp_path / "none.npz", "none.npz is missing; build it with `python -m bench.x`")
