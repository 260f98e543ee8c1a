"""Convex fuzzy numbers with piecewise-linear membership and their alpha-cuts.

The alpha-cut of a fuzzy number A (Eqs. 20-21 of the paper) is
``A_alpha = {x : mu_A(x) >= alpha}``; for a convex, normal fuzzy number it is a closed
interval ``[lower(alpha), upper(alpha)]``. The cut at ``alpha = 0`` is, by convention, the
support (the closure of ``{x : mu_A(x) > 0}``).

A :class:`FuzzyNumber` is given by breakpoints ``points`` (non-decreasing) and the
memberships at them; between breakpoints the membership is linear. Equal consecutive
points make a vertical step, so crisp numbers and degenerate trapezoids are allowed.

Alpha-cuts are computed on the rising and falling branches separately, by linear
interpolation inside the one segment that contains the level, clamped to that segment's
breakpoints. Every floating-point operation involved is monotone in ``alpha_level``, so the
cuts are exactly nested: ``alpha_i <= alpha_k`` implies that the cut at ``alpha_k`` lies
inside the cut at ``alpha_i``, bit for bit.
"""

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from numbers import Real

import numpy as np

__all__ = ["FuzzyNumber", "alpha_cut_box", "validate_alpha_level"]


def validate_alpha_level(alpha_level, name="alpha_level"):
    """Check an alpha level and return it as a float.

    Parameters
    ----------
    alpha_level : float
        A level in ``[0, 1]``.
    name : str
        How the level is called in error messages.

    Returns
    -------
    float

    Raises
    ------
    TypeError
        If the level is not a real number (booleans are rejected).
    ValueError
        If the level is NaN or outside ``[0, 1]``.
    """
    if isinstance(alpha_level, (bool, np.bool_)) or not isinstance(alpha_level, Real):
        raise TypeError(f"{name} must be a real number in [0, 1], got {alpha_level!r}")
    level = float(alpha_level)
    if not 0.0 <= level <= 1.0:  # also rejects NaN
        raise ValueError(f"{name} must be in [0, 1], got {alpha_level!r}")
    return level


def _as_breakpoint_array(values, name):
    """A finite 1-D float array of breakpoint data, or ``ValueError`` naming ``name``."""
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 1-D sequence of real numbers, got {values!r}") from None
    if array.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {array.tolist()}")
    return array


def _check_points(points):
    """Raise ``ValueError`` unless the breakpoints are non-decreasing."""
    decreasing = np.flatnonzero(np.diff(points) < 0)
    if decreasing.size:
        index = int(decreasing[0])
        raise ValueError(
            f"points must be non-decreasing, got points[{index}] = {float(points[index])!r} > "
            f"points[{index + 1}] = {float(points[index + 1])!r} in {points.tolist()}"
        )


def _check_memberships(memberships):
    """Raise ``ValueError`` unless the memberships describe a normal, convex, closed fuzzy number."""
    values = memberships.tolist()
    if np.any((memberships < 0.0) | (memberships > 1.0)):
        raise ValueError(f"memberships must lie in [0, 1], got {values}")
    if memberships[0] != 0.0 or memberships[-1] != 0.0:
        raise ValueError(f"memberships must start and end at 0 (closed support), got {values}")
    core = np.flatnonzero(memberships == 1.0)
    if core.size == 0:
        raise ValueError(f"memberships must reach exactly 1 somewhere (normal fuzzy number), got {values}")
    first_core, last_core = int(core[0]), int(core[-1])
    rising = memberships[: first_core + 1]
    plateau = memberships[first_core : last_core + 1]
    falling = memberships[last_core:]
    if np.any(np.diff(rising) < 0) or np.any(plateau != 1.0) or np.any(np.diff(falling) > 0):
        raise ValueError(
            f"memberships must be non-decreasing up to a plateau of 1 and non-increasing after it "
            f"(convex fuzzy number), got {values}"
        )
    return first_core, last_core


def _check_real(value, name):
    """A finite float, or ``ValueError`` / ``TypeError`` naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number


def _check_order(names, values):
    """Raise ``ValueError`` unless ``values`` are non-decreasing; the message names the first offender."""
    for index in range(len(values) - 1):
        if values[index] > values[index + 1]:
            listing = ", ".join(f"{name}={value!r}" for name, value in zip(names, values, strict=True))
            raise ValueError(
                f"{names[index + 1]} must not be smaller than {names[index]} (need {' <= '.join(names)}), got {listing}"
            )


@dataclass(frozen=True)
class FuzzyNumber:
    """A convex, normal fuzzy number with piecewise-linear membership.

    Parameters
    ----------
    points : sequence of float
        Breakpoints, non-decreasing, at least 2, finite.
    memberships : sequence of float
        Membership at each breakpoint, in ``[0, 1]``: 0 at the first and last breakpoint,
        non-decreasing up to a plateau of exactly 1, then non-increasing.

    Raises
    ------
    ValueError
        If the breakpoints or memberships are invalid; the message names the argument.

    Notes
    -----
    Instances are immutable and hashable; ``points`` and ``memberships`` are stored as tuples
    of floats.
    """

    points: tuple
    memberships: tuple
    _first_core: int = field(init=False, repr=False, compare=False)
    _last_core: int = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        points = _as_breakpoint_array(self.points, "points")
        memberships = _as_breakpoint_array(self.memberships, "memberships")
        if points.size != memberships.size:
            raise ValueError(
                f"points and memberships must have the same length, got {points.size} points "
                f"and {memberships.size} memberships"
            )
        if points.size < 2:
            raise ValueError(f"points must have at least 2 breakpoints, got {points.size}")
        _check_points(points)
        first_core, last_core = _check_memberships(memberships)
        object.__setattr__(self, "points", tuple(points.tolist()))
        object.__setattr__(self, "memberships", tuple(memberships.tolist()))
        object.__setattr__(self, "_first_core", first_core)
        object.__setattr__(self, "_last_core", last_core)

    # ----------------------------------------------------------------- constructors

    @classmethod
    def piecewise_linear(cls, points, memberships):
        """A fuzzy number from membership breakpoints (same as the constructor).

        Parameters
        ----------
        points : sequence of float
            Non-decreasing breakpoints.
        memberships : sequence of float
            Membership at each breakpoint (see :class:`FuzzyNumber`).

        Returns
        -------
        FuzzyNumber
        """
        return cls(points, memberships)

    @classmethod
    def triangular(cls, left, peak, right):
        """The triangular fuzzy number ``(left, peak, right)``.

        Parameters
        ----------
        left, peak, right : float
            Lower end of the support, the single point of membership 1, upper end of the
            support; ``left <= peak <= right`` (equality allowed: ``left == peak == right``
            is a crisp number).

        Returns
        -------
        FuzzyNumber
        """
        names = ("left", "peak", "right")
        values = [_check_real(value, name) for value, name in zip((left, peak, right), names, strict=True)]
        _check_order(names, values)
        return cls(values, (0.0, 1.0, 0.0))

    @classmethod
    def trapezoidal(cls, a, b, c, d):
        """The trapezoidal fuzzy number with support ``[a, d]`` and core ``[b, c]``.

        Parameters
        ----------
        a, b, c, d : float
            Breakpoints ``a <= b <= c <= d``; degenerate trapezoids (any equalities) are allowed.

        Returns
        -------
        FuzzyNumber
        """
        names = ("a", "b", "c", "d")
        values = [_check_real(value, name) for value, name in zip((a, b, c, d), names, strict=True)]
        _check_order(names, values)
        return cls(values, (0.0, 1.0, 1.0, 0.0))

    @classmethod
    def from_dispersion(cls, nominal, percent):
        """The triangular number ``nominal * (1 - percent/100, 1, 1 + percent/100)`` (Eq. 23).

        Parameters
        ----------
        nominal : float
            The peak; may be negative or zero (the support is then ordered accordingly).
        percent : float
            Dispersion in per cent, ``0 <= percent < 100``; 0 gives a crisp number.

        Returns
        -------
        FuzzyNumber
        """
        nominal = _check_real(nominal, "nominal")
        percent = _check_real(percent, "percent")
        if not 0.0 <= percent < 100.0:
            raise ValueError(f"percent must satisfy 0 <= percent < 100, got {percent!r}")
        first = nominal * (1.0 - percent / 100.0)
        second = nominal * (1.0 + percent / 100.0)
        return cls.triangular(min(first, second), nominal, max(first, second))

    # ----------------------------------------------------------------- properties

    @property
    def support(self):
        """``(lower, upper)``: the closure of ``{x : mu(x) > 0}``, i.e. the cut at alpha 0."""
        return self.alpha_cut(0.0)

    @property
    def core(self):
        """``(lower, upper)``: the set ``{x : mu(x) = 1}``, i.e. the cut at alpha 1."""
        return self.points[self._first_core], self.points[self._last_core]

    @property
    def nominal(self):
        """The midpoint of the core (the peak of a triangular number)."""
        lower, upper = self.core
        return 0.5 * lower + 0.5 * upper

    # ----------------------------------------------------------------- evaluation

    def membership(self, x):
        """Membership degree ``mu(x)``, vectorised.

        Parameters
        ----------
        x : float or array_like
            Where to evaluate.

        Returns
        -------
        float or numpy.ndarray
            A float for scalar input, else an array of the shape of ``x``. At a vertical step
            (equal consecutive breakpoints) the larger membership is returned (upper
            semicontinuity, consistent with the closed alpha-cuts); NaN maps to NaN.
        """
        values = np.asarray(x, dtype=float)
        result = np.zeros(values.shape)
        points, memberships = self.points, self.memberships
        for index in range(len(points) - 1):
            start, stop = points[index], points[index + 1]
            low, high = memberships[index], memberships[index + 1]
            inside = (values >= start) & (values <= stop)
            if stop > start:
                # Inside the segment only: beyond a tiny one the quotient would overflow (unused there).
                segment = np.zeros(values.shape)
                segment[inside] = low + (high - low) * (values[inside] - start) / (stop - start)
            else:
                segment = np.full(values.shape, max(low, high))
            result = np.where(inside, np.maximum(result, segment), result)
        result = np.clip(result, 0.0, 1.0)
        result = np.where(np.isnan(values), np.nan, result)
        return float(result) if result.ndim == 0 else result

    def _lower_bound(self, level):
        """Lower end of the cut at ``level`` from the rising branch."""
        points, memberships = self.points, self.memberships
        if level == 0.0:
            index = next(i for i, value in enumerate(memberships) if value > 0.0)
            return points[index - 1]
        index = next(i for i, value in enumerate(memberships) if value >= level)
        if memberships[index] == level:
            return points[index]
        start, stop = points[index - 1], points[index]
        low, high = memberships[index - 1], memberships[index]
        bound = start + (level - low) / (high - low) * (stop - start)
        return min(max(bound, start), stop)

    def _upper_bound(self, level):
        """Upper end of the cut at ``level`` from the falling branch."""
        points, memberships = self.points, self.memberships
        last = len(points) - 1
        if level == 0.0:
            index = next(i for i in range(last, -1, -1) if memberships[i] > 0.0)
            return points[index + 1]
        index = next(i for i in range(last, -1, -1) if memberships[i] >= level)
        if memberships[index] == level:
            return points[index]
        start, stop = points[index], points[index + 1]
        high, low = memberships[index], memberships[index + 1]
        bound = stop - (level - low) / (high - low) * (stop - start)
        return min(max(bound, start), stop)

    def alpha_cut(self, alpha_level):
        """The alpha-cut ``{x : mu(x) >= alpha_level}`` as an interval.

        Parameters
        ----------
        alpha_level : float
            Level in ``[0, 1]``; 0 gives the support, 1 the core.

        Returns
        -------
        tuple of float
            ``(lower, upper)``.

        Raises
        ------
        ValueError
            If ``alpha_level`` is NaN or outside ``[0, 1]``.
        """
        level = validate_alpha_level(alpha_level)
        return self._lower_bound(level), self._upper_bound(level)

    def alpha_cuts(self, alpha_levels):
        """Alpha-cuts at several levels.

        Parameters
        ----------
        alpha_levels : array_like of float, shape (n,)
            Levels in ``[0, 1]``, in any order.

        Returns
        -------
        numpy.ndarray, shape (n, 2)
            Row ``i`` is ``alpha_cut(alpha_levels[i])``.
        """
        levels = np.asarray(alpha_levels, dtype=float)
        if levels.ndim != 1:
            raise ValueError(f"alpha_levels must be 1-D, got shape {levels.shape}")
        cuts = np.empty((levels.size, 2))
        for row, level in enumerate(levels):
            cuts[row] = self.alpha_cut(validate_alpha_level(level, f"alpha_levels[{row}]"))
        return cuts


def alpha_cut_box(fuzzy_numbers, alpha_level):
    """The box (Cartesian product of alpha-cuts) of a vector of fuzzy numbers.

    Parameters
    ----------
    fuzzy_numbers : sequence of FuzzyNumber
        One fuzzy number per uncertain variable (at least one).
    alpha_level : float
        Level in ``[0, 1]``.

    Returns
    -------
    numpy.ndarray, shape (n_vars, 2)
        Row ``i`` is ``(lower, upper)`` of the cut of ``fuzzy_numbers[i]``.
    """
    if isinstance(fuzzy_numbers, (FuzzyNumber, str, bytes)) or not isinstance(fuzzy_numbers, Iterable):
        raise TypeError(f"fuzzy_numbers must be a sequence of FuzzyNumber, got {type(fuzzy_numbers).__name__}")
    fuzzy_numbers = list(fuzzy_numbers)
    if len(fuzzy_numbers) == 0:
        raise ValueError("fuzzy_numbers must contain at least one FuzzyNumber, got an empty sequence")
    for index, number in enumerate(fuzzy_numbers):
        if not isinstance(number, FuzzyNumber):
            raise TypeError(f"fuzzy_numbers[{index}] must be a FuzzyNumber, got {type(number).__name__}")
    level = validate_alpha_level(alpha_level)
    return np.array([number.alpha_cut(level) for number in fuzzy_numbers], dtype=float).reshape(-1, 2)
