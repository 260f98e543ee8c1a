"""Properties of fuzzy numbers: alpha-cuts are nested, contain the core, and agree with the membership."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.properties import count_example, fuzzy_numbers, levels
from uncertainty.model.fuzzy import FuzzyNumber


@given(fuzzy_numbers(), st.lists(levels, min_size=2, max_size=6))
def test_alpha_cuts_are_nested_and_contain_the_core(number, alpha_levels):
    count_example("alpha-cuts nested, containing the core")
    ordered = sorted(alpha_levels)
    cuts = number.alpha_cuts(ordered)
    core_lower, core_upper = number.core
    for (lower, upper), (inner_lower, inner_upper) in zip(cuts, cuts[1:]):
        assert lower <= inner_lower <= inner_upper <= upper  # bit for bit, no tolerance
    assert np.all(cuts[:, 0] <= core_lower) and np.all(cuts[:, 1] >= core_upper)
    assert tuple(number.alpha_cut(1.0)) == number.core
    assert tuple(number.alpha_cut(0.0)) == number.support


def steepest_slope(number):
    """Largest |d mu / dx| over the non-vertical segments of a fuzzy number."""
    slopes = [abs(m1 - m0) / (x1 - x0) for x0, x1, m0, m1 in
              zip(number.points, number.points[1:], number.memberships, number.memberships[1:]) if x1 > x0]
    return max(slopes, default=0.0)


@given(fuzzy_numbers(), levels.filter(lambda level: level > 0))
def test_cut_ends_have_the_level_and_outside_is_below(number, alpha_level):
    count_example("cut ends agree with the membership")
    lower, upper = number.alpha_cut(alpha_level)
    # Rounding: a few ulps of x, amplified by the steepest slope, plus the interpolation's own.
    rounding = 1e-12 + 8 * steepest_slope(number) * np.spacing(max(abs(lower), abs(upper), 1.0))
    assert number.membership(lower) >= alpha_level - rounding
    assert number.membership(upper) >= alpha_level - rounding
    width = number.support[1] - number.support[0]
    if width > 0:
        # A millionth of the support, but at least a few ulps: a smaller step would round back onto the cut's end.
        step = max(1e-6 * width, 4 * np.spacing(max(abs(lower), abs(upper), 1.0)))
        assert number.membership(lower - step) <= alpha_level + rounding
        assert number.membership(upper + step) <= alpha_level + rounding


@given(fuzzy_numbers(), st.integers(1, 3))
def test_a_non_convex_or_subnormal_shape_is_refused(number, defect):
    count_example("invalid shapes refused")
    points, memberships = list(number.points), list(number.memberships)
    if defect == 1:  # a dip after the core: not convex
        points = points + [points[-1], points[-1] + 1.0]
        memberships = memberships[:-1] + [0.5, 0.7, 0.0]
    elif defect == 2:  # no membership of 1: not normal
        memberships = [min(m, 0.9) for m in memberships]
    else:  # breakpoints out of order
        points = points[::-1] if points[0] < points[-1] else [points[0], points[0] - 1.0] + points[2:]
    with pytest.raises(ValueError, match="points|memberships"):
        FuzzyNumber(points, memberships)
