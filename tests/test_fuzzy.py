"""Tests of ``uncertainty.model.fuzzy``: fuzzy numbers, membership and alpha-cuts (Eqs. 20-23)."""

import dataclasses

import numpy as np
import pytest

from uncertainty.model.fuzzy import FuzzyNumber, alpha_cut_box

ALPHA_GRID = np.linspace(0.0, 1.0, 101)


def random_fuzzy_number(rng, ill_conditioned=False):
    """A random valid piecewise-linear fuzzy number, with repeated points and levels on purpose.

    Segments are between 0.05 and 2 times a random scale long and the support starts within 10
    scales of 0, so an x rounded to double precision moves the membership by at most about
    1e-13; with ``ill_conditioned`` the start is up to 1e6 scales away, where that rounding alone
    moves the membership by up to about 1e-8.
    """
    n_rising, n_plateau, n_falling = rng.integers(1, 5), rng.integers(1, 3), rng.integers(1, 5)
    rising = np.sort(rng.choice([0.25, 0.5, 0.75, rng.random()], size=n_rising - 1))
    falling = np.sort(rng.choice([0.25, 0.5, 0.75, rng.random()], size=n_falling - 1))[::-1]
    memberships = np.concatenate([[0.0], rising, np.ones(n_plateau), falling, [0.0]])
    scale = rng.choice([1e-3, 1.0, 1e3])
    steps = scale * rng.uniform(0.05, 2.0, size=memberships.size - 1)
    steps[rng.random(steps.size) < 0.2] = 0.0  # vertical steps
    start = scale * rng.uniform(-1e6, 1e6) if ill_conditioned else scale * rng.uniform(-10.0, 10.0)
    return FuzzyNumber(start + np.concatenate([[0.0], np.cumsum(steps)]), memberships)


def nesting_levels(rng, fuzzy_number):
    """Sorted alpha levels: a grid, random ones, the breakpoint memberships and their float neighbours."""
    breakpoints = np.array(fuzzy_number.memberships)
    neighbours = np.concatenate([np.nextafter(breakpoints, 0.0), np.nextafter(breakpoints, 1.0)])
    levels = np.concatenate([ALPHA_GRID, rng.random(200), breakpoints, neighbours, [0.0, 1.0, 5e-324]])
    return np.sort(np.clip(levels, 0.0, 1.0))


# --------------------------------------------------------------------------- hand formulas


@pytest.mark.parametrize("left, peak, right", [(1.0, 2.0, 4.0), (-3.5, -1.25, 7.0), (0.1, 0.3, 0.31), (2.0, 2.0, 5.0)])
def test_triangular_alpha_cut_matches_formula(left, peak, right):
    number = FuzzyNumber.triangular(left, peak, right)
    cuts = number.alpha_cuts(ALPHA_GRID)
    expected_lower = left + ALPHA_GRID * (peak - left)
    expected_upper = right - ALPHA_GRID * (right - peak)
    np.testing.assert_allclose(cuts[:, 0], expected_lower, rtol=1e-15, atol=0)
    np.testing.assert_allclose(cuts[:, 1], expected_upper, rtol=1e-15, atol=0)
    assert number.support == (left, right)
    assert number.core == (peak, peak)
    assert number.nominal == peak


def test_trapezoidal_alpha_cut_matches_formula():
    a, b, c, d = -2.0, 1.0, 3.0, 8.0
    number = FuzzyNumber.trapezoidal(a, b, c, d)
    cuts = number.alpha_cuts(ALPHA_GRID)
    np.testing.assert_allclose(cuts[:, 0], a + ALPHA_GRID * (b - a), rtol=1e-15, atol=0)
    np.testing.assert_allclose(cuts[:, 1], d - ALPHA_GRID * (d - c), rtol=1e-15, atol=0)
    assert number.support == (a, d)
    assert number.core == (b, c)
    assert number.nominal == 2.0


def test_piecewise_linear_alpha_cut_matches_formula():
    number = FuzzyNumber.piecewise_linear([0.0, 1.0, 3.0, 4.0, 6.0, 7.0], [0.0, 0.5, 1.0, 1.0, 0.25, 0.0])
    for alpha_level in ALPHA_GRID:
        lower = 2.0 * alpha_level if alpha_level <= 0.5 else 1.0 + (alpha_level - 0.5) / 0.5 * 2.0
        upper = 7.0 - alpha_level / 0.25 if alpha_level <= 0.25 else 6.0 - (alpha_level - 0.25) / 0.75 * 2.0
        np.testing.assert_allclose(number.alpha_cut(alpha_level), (lower, upper), rtol=1e-14, atol=1e-15)
    assert number.core == (3.0, 4.0)
    assert number.nominal == 3.5
    assert number == FuzzyNumber([0, 1, 3, 4, 6, 7], [0, 0.5, 1, 1, 0.25, 0])


def test_support_excludes_leading_and_trailing_zero_membership():
    number = FuzzyNumber([0.0, 1.0, 2.0, 3.0, 5.0], [0.0, 0.0, 1.0, 0.0, 0.0])
    assert number.support == (1.0, 3.0)
    assert number.alpha_cut(0.5) == (1.5, 2.5)
    assert number.membership(0.5) == 0.0


def test_vertical_steps():
    number = FuzzyNumber([0.0, 0.0, 1.0, 2.0, 2.0], [0.0, 0.5, 1.0, 0.5, 0.0])
    assert number.alpha_cut(0.3) == (0.0, 2.0)
    assert number.alpha_cut(0.5) == (0.0, 2.0)
    assert number.alpha_cut(0.75) == (0.5, 1.5)
    assert number.membership(0.0) == 0.5  # upper semicontinuous at the step
    assert number.membership(2.0) == 0.5
    assert number.membership(-1e-12) == 0.0


def test_crisp_and_degenerate_numbers():
    crisp = FuzzyNumber.triangular(1.5, 1.5, 1.5)
    np.testing.assert_array_equal(crisp.alpha_cuts([0.0, 0.3, 1.0]), [[1.5, 1.5]] * 3)
    assert crisp.membership(1.5) == 1.0
    assert crisp.membership(1.6) == 0.0
    box = FuzzyNumber.trapezoidal(0.0, 0.0, 2.0, 2.0)
    assert box.alpha_cut(0.0) == box.alpha_cut(1.0) == (0.0, 2.0)
    point = FuzzyNumber.trapezoidal(3.0, 3.0, 3.0, 3.0)
    assert point.support == point.core == (3.0, 3.0)
    right_triangle = FuzzyNumber.trapezoidal(0.0, 1.0, 1.0, 1.0)
    assert right_triangle.alpha_cut(0.25) == (0.25, 1.0)


def test_membership_values_and_vectorisation():
    number = FuzzyNumber.triangular(1.0, 2.0, 4.0)
    x = np.array([[0.0, 1.0, 1.5], [2.0, 3.0, 5.0]])
    np.testing.assert_allclose(number.membership(x), [[0.0, 0.0, 0.5], [1.0, 0.5, 0.0]], rtol=0, atol=1e-15)
    assert number.membership(x).shape == (2, 3)
    assert isinstance(number.membership(3.0), float)
    assert np.isnan(number.membership(np.nan))
    assert number.membership([1.5, 3.0]).tolist() == [0.5, 0.5]


# --------------------------------------------------------------------------- nesting


@pytest.mark.parametrize("ill_conditioned", [False, True])
def test_cuts_nested_for_random_fuzzy_numbers(ill_conditioned):
    """Exact nesting whatever the conditioning; membership at the cut ends checked when well conditioned."""
    rng = np.random.default_rng(20240521)
    for _ in range(300):
        number = random_fuzzy_number(rng, ill_conditioned)
        levels = nesting_levels(rng, number)
        cuts = number.alpha_cuts(levels)
        assert np.all(np.diff(cuts[:, 0]) >= 0.0), number
        assert np.all(np.diff(cuts[:, 1]) <= 0.0), number
        assert np.all(cuts[:, 0] <= cuts[:, 1]), number
        assert tuple(cuts[0]) == number.support
        assert tuple(cuts[-1]) == number.core
        if ill_conditioned:
            continue
        positive = levels > 0.0
        for column in range(2):
            inside = number.membership(cuts[positive, column])
            assert np.all(inside >= levels[positive] - 1e-12), number


def test_membership_outside_cut_is_below_level():
    rng = np.random.default_rng(7)
    for _ in range(100):
        number = random_fuzzy_number(rng)
        width = number.support[1] - number.support[0]
        offset = 1e-6 * max(width, 1.0)
        for alpha_level in rng.uniform(0.01, 1.0, size=20):
            lower, upper = number.alpha_cut(alpha_level)
            assert number.membership(lower - offset) < alpha_level
            assert number.membership(upper + offset) < alpha_level
        lower, upper = number.support
        assert number.membership(lower - offset) == 0.0
        assert number.membership(upper + offset) == 0.0
        assert np.all(number.membership(np.linspace(*number.core, 7)) == 1.0)


def test_alpha_cuts_equals_alpha_cut():
    number = FuzzyNumber([0.0, 0.3, 0.9, 1.7, 2.0], [0.0, 0.7, 1.0, 0.2, 0.0])
    levels = [0.9, 0.0, 0.2, 1.0, 0.7]
    np.testing.assert_array_equal(number.alpha_cuts(levels), [number.alpha_cut(level) for level in levels])
    assert number.alpha_cuts([]).shape == (0, 2)


# --------------------------------------------------------------------------- dispersion (Eq. 23)


@pytest.mark.parametrize("nominal", [0.1, 2.5, 37.0, -0.7, -12.0])
@pytest.mark.parametrize("percent", [5.0, 20.0, 99.0])
def test_from_dispersion_matches_paper_formula(nominal, percent):
    number = FuzzyNumber.from_dispersion(nominal, percent)
    assert number.nominal == nominal
    for alpha_level in ALPHA_GRID:
        first = nominal * (1 - percent * (1 - alpha_level) / 100)
        second = nominal * (1 + percent * (1 - alpha_level) / 100)
        expected = (min(first, second), max(first, second))
        np.testing.assert_allclose(number.alpha_cut(alpha_level), expected, rtol=1e-14, atol=0)


def test_from_dispersion_negative_nominal_is_ordered():
    number = FuzzyNumber.from_dispersion(-2.0, 5.0)
    assert number.support == pytest.approx((-2.1, -1.9), rel=1e-15)
    assert number.alpha_cut(0.5) == pytest.approx((-2.05, -1.95), rel=1e-15)


@pytest.mark.parametrize("nominal", [0.0, 3.0, -4.0])
def test_from_dispersion_zero_percent_is_crisp(nominal):
    number = FuzzyNumber.from_dispersion(nominal, 0.0)
    assert number.support == number.core == (nominal, nominal)
    zero_width = FuzzyNumber.from_dispersion(0.0, 5.0)
    assert zero_width.support == (0.0, 0.0)


# --------------------------------------------------------------------------- box


def test_alpha_cut_box():
    numbers = [FuzzyNumber.from_dispersion(value, 5.0) for value in (1.0, -2.0, 0.5, 10.0)]
    box = alpha_cut_box(numbers, 0.5)
    assert box.shape == (4, 2)
    np.testing.assert_array_equal(box, [number.alpha_cut(0.5) for number in numbers])
    np.testing.assert_allclose(box, [[0.975, 1.025], [-2.05, -1.95], [0.4875, 0.5125], [9.75, 10.25]], rtol=1e-14)
    np.testing.assert_array_equal(alpha_cut_box(numbers, 1.0), [[1.0, 1.0], [-2.0, -2.0], [0.5, 0.5], [10.0, 10.0]])
    np.testing.assert_array_equal(alpha_cut_box(tuple(numbers[:1]), 0.0), [numbers[0].support])


def test_alpha_cut_box_invalid():
    number = FuzzyNumber.triangular(0.0, 1.0, 2.0)
    with pytest.raises(ValueError, match="alpha_level"):
        alpha_cut_box([number], 1.5)
    with pytest.raises(ValueError, match="fuzzy_numbers"):
        alpha_cut_box([], 0.5)
    with pytest.raises(TypeError, match=r"fuzzy_numbers\[1\]"):
        alpha_cut_box([number, (0.0, 1.0)], 0.5)
    with pytest.raises(TypeError, match="fuzzy_numbers"):
        alpha_cut_box(number, 0.5)


# --------------------------------------------------------------------------- validation


INVALID_CONSTRUCTIONS = [
    ("points", lambda: FuzzyNumber([0.0, 2.0, 1.0], [0.0, 1.0, 0.0])),
    ("points", lambda: FuzzyNumber([0.0], [1.0])),
    ("points", lambda: FuzzyNumber([0.0, np.nan, 1.0], [0.0, 1.0, 0.0])),
    ("points", lambda: FuzzyNumber([0.0, 1.0, np.inf], [0.0, 1.0, 0.0])),
    ("points", lambda: FuzzyNumber([[0.0, 1.0, 2.0]], [0.0, 1.0, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0], [0.0, 1.0, 0.0, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0], [0.0, 1.2, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, -0.1, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0], [0.0, 0.99, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0], [0.2, 1.0, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0], [0.0, 1.0, 0.3])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 0.5, 1.0, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 0.6, 0.4, 1.0, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 0.3, 0.6, 0.0])),
    ("memberships", lambda: FuzzyNumber([0.0, 1.0, 2.0], [0.0, np.nan, 0.0])),
    ("points", lambda: FuzzyNumber.piecewise_linear([1.0, 0.0, 2.0], [0.0, 1.0, 0.0])),
    ("peak", lambda: FuzzyNumber.triangular(1.0, 0.0, 2.0)),
    ("right", lambda: FuzzyNumber.triangular(0.0, 1.0, 0.5)),
    ("left", lambda: FuzzyNumber.triangular(np.nan, 1.0, 2.0)),
    ("right", lambda: FuzzyNumber.triangular(0.0, 1.0, np.inf)),
    ("b", lambda: FuzzyNumber.trapezoidal(1.0, 0.0, 2.0, 3.0)),
    ("d", lambda: FuzzyNumber.trapezoidal(0.0, 1.0, 2.0, 1.5)),
    ("c", lambda: FuzzyNumber.trapezoidal(0.0, 1.0, np.nan, 3.0)),
    ("percent", lambda: FuzzyNumber.from_dispersion(1.0, -1.0)),
    ("percent", lambda: FuzzyNumber.from_dispersion(1.0, 100.0)),
    ("percent", lambda: FuzzyNumber.from_dispersion(1.0, np.nan)),
    ("nominal", lambda: FuzzyNumber.from_dispersion(np.inf, 5.0)),
]


@pytest.mark.parametrize("argument, construct", INVALID_CONSTRUCTIONS)
def test_invalid_construction_names_argument(argument, construct):
    with pytest.raises(ValueError, match=rf"\b{argument}\b"):
        construct()


@pytest.mark.parametrize("alpha_level", [-0.1, 1.0 + 1e-12, np.nan, np.inf, -np.inf])
def test_invalid_alpha_level(alpha_level):
    number = FuzzyNumber.triangular(0.0, 1.0, 2.0)
    with pytest.raises(ValueError, match="alpha_level"):
        number.alpha_cut(alpha_level)
    with pytest.raises(ValueError, match="alpha_levels"):
        number.alpha_cuts([0.5, alpha_level])


def test_non_numeric_arguments():
    with pytest.raises(TypeError, match="alpha_level"):
        FuzzyNumber.triangular(0.0, 1.0, 2.0).alpha_cut("0.5")
    with pytest.raises(TypeError, match="peak"):
        FuzzyNumber.triangular(0.0, "1", 2.0)
    with pytest.raises(ValueError, match="points"):
        FuzzyNumber(["a", "b", "c"], [0.0, 1.0, 0.0])


def test_immutable_and_hashable():
    number = FuzzyNumber.triangular(0.0, 1.0, 2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        number.points = (0.0, 0.5, 1.0)
    assert number.points == (0.0, 1.0, 2.0)
    assert isinstance(number.points, tuple)
    assert {number, FuzzyNumber([0, 1, 2], [0, 1, 0])} == {number}
