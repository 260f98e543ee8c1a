"""Point-to-point, via-point and sampled paths of P: the trajectory kinds beyond the circle.

Every kind gives P(t) as a CasADi expression of the time symbol, built from
polynomial pieces selected by ``casadi.if_else``, so CasADi's automatic
differentiation gives the exact first and second derivatives on every piece.
Each kind moves from ``t = 0`` to the end of its motion (``motion_time``) and
then holds P at its last point: the expression is the constant last point for
``t > motion_time`` (velocity and acceleration exactly zero there).

The pieces are written in Hermite form, as weighted sums of the data at both
ends of each piece (position, velocity and, for quintic pieces, acceleration),
each half of a piece in the local time measured from its nearer end (see
`hermite_path`).  At every knot that local time is 0, so P passes its knots
exactly (to the last bit) and a velocity or acceleration of zero at a knot is
exactly zero, not a rounding residue.

Kinds: `Line` (rest to rest, quintic or trapezoidal profile), `ViaPoints`
(C2 through given points at given times, at rest at both ends) and `Samples`
(a C2 cubic spline through measured samples; `read_samples` loads them from a
CSV file).  The circle is `uncertainty.model.trajectory.Circle`.

CasADi and SciPy are imported inside the functions that use them, so that reading a scenario
(and refusing a bad one) does not load them.
"""

import csv
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from uncertainty.model.trajectory import Trajectory

PROFILES = ("quintic", "trapezoidal")
SAMPLE_COLUMNS = ("t", "x", "y")
MIN_SAMPLES = 4

# Hermite bases on u in [0, 1]: coefficients of u^0 .. u^degree, one row per datum,
# in the order (p0, h v0, [h^2 a0,] p1, h v1 [, h^2 a1]).
_CUBIC_BASIS = np.array([
    [1.0, 0.0, -3.0, 2.0],   # p0
    [0.0, 1.0, -2.0, 1.0],   # h v0
    [0.0, 0.0, 3.0, -2.0],   # p1
    [0.0, 0.0, -1.0, 1.0],   # h v1
])
_QUINTIC_BASIS = np.array([
    [1.0, 0.0, 0.0, -10.0, 15.0, -6.0],  # p0
    [0.0, 1.0, 0.0, -6.0, 8.0, -3.0],    # h v0
    [0.0, 0.0, 0.5, -1.5, 1.5, -0.5],    # h^2 a0
    [0.0, 0.0, 0.0, 10.0, -15.0, 6.0],   # p1
    [0.0, 0.0, 0.0, -4.0, 7.0, -3.0],    # h v1
    [0.0, 0.0, 0.0, 0.5, -1.0, 0.5],     # h^2 a1
])


class TrajectorySettingError(ValueError):
    """An invalid setting of a trajectory kind; ``key`` names the setting (e.g. ``times[2]``).

    ``geometric`` is true when the setting is well-formed but the robot cannot
    follow it (a point out of reach, out of the working mode or within the
    singularity margin).
    """

    def __init__(self, key, reason, geometric=False):
        super().__init__(f"{key}: {reason}" if key else reason)
        self.key = key
        self.reason = reason
        self.geometric = geometric


class SamplesFileError(ValueError):
    """A samples file that cannot be read or holds bad samples; the message gives the file and row."""


def finite_number(key, value):
    """``value`` as a float, or a ``TrajectorySettingError`` under ``key`` for a non-number or non-finite value."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TrajectorySettingError(key, f"expected a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise TrajectorySettingError(key, f"must be finite, got {value!r}")
    return value


def _point(key, value):
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise TrajectorySettingError(key, f"expected a pair of numbers [x, y], got {value!r}")
    return (finite_number(f"{key}[0]", value[0]), finite_number(f"{key}[1]", value[1]))


def _horner(coefficients, u):
    """sum_j coefficients[j] u^j, by Horner's rule (exact for small integers at u = 0 and 1)."""
    value = float(coefficients[-1])
    for c in coefficients[-2::-1]:
        value = value * u + float(c)
    return value


def _select(t, knots, rows):
    """``rows[k]`` (constant vectors) for t in [knots[k], knots[k + 1]); the first row before, the last after."""
    import casadi as ca
    value = ca.DM(rows[-1])
    for k in range(len(rows) - 2, -1, -1):
        value = ca.if_else(t < knots[k + 1], ca.DM(rows[k]), value)
    return value


def hermite_path(t, knots, positions, velocities, accelerations=None):
    """P(t) through ``positions`` at ``knots``, one Hermite polynomial per interval, held after the last knot.

    Parameters
    ----------
    t : casadi.SX or casadi.MX
        Scalar time symbol.
    knots : array_like (n,)
        Strictly increasing times, n >= 2.
    positions, velocities : array_like (n, 2)
        P and dP/dt at the knots.
    accelerations : array_like (n, 2), optional
        d2P/dt2 at the knots: quintic pieces when given, cubic otherwise.

    Returns
    -------
    casadi expression (2,)
        On [t_k, t_k+1] the polynomial of degree 3 (or 5) with the given
        position, velocity (and acceleration) at both ends; the last position
        for t > t_n-1; the first piece extended for t < t_0.

    Notes
    -----
    Each interval is evaluated from its nearer end: on its first half in
    u = (t - t_k) / h, on its second half in the mirrored w = (t_k+1 - t) / h
    with the ends' data swapped (the same polynomial).  The local variable is
    thus 0 at every knot, where the forward-mode derivative of each basis
    polynomial reduces to its linear (or quadratic) coefficient times the
    datum: a zero velocity or acceleration at a knot comes out exactly zero,
    and P at a knot is the knot's position to the last bit.
    """
    import casadi as ca
    knots = np.asarray(knots, dtype=float)
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    h = np.diff(knots)[:, None]
    first, second = positions[:-1], positions[1:]
    if accelerations is None:
        basis = _CUBIC_BASIS
        near = [first, h * velocities[:-1]]
        far = [second, h * velocities[1:]]
        mirrored_near = [second, -h * velocities[1:]]
        mirrored_far = [first, -h * velocities[:-1]]
    else:
        basis = _QUINTIC_BASIS
        accelerations = np.asarray(accelerations, dtype=float)
        near = [first, h * velocities[:-1], h * h * accelerations[:-1]]
        far = [second, h * velocities[1:], h * h * accelerations[1:]]
        mirrored_near = [second, -h * velocities[1:], h * h * accelerations[1:]]
        mirrored_far = [first, -h * velocities[:-1], h * h * accelerations[:-1]]
    # One row per half interval: the origin of the local variable, its time scale (signed), then each datum's (x, y).
    first_halves = np.column_stack([knots[:-1, None], h] + near + far)
    second_halves = np.column_stack([knots[1:, None], -h] + mirrored_near + mirrored_far)
    rows = np.empty((2 * len(h), first_halves.shape[1]))
    rows[0::2], rows[1::2] = first_halves, second_halves
    breaks = np.empty(2 * len(h) + 1)
    breaks[0::2], breaks[1::2] = knots, knots[:-1] + h[:, 0] / 2
    selected = _select(t, breaks, rows)
    u = (t - selected[0]) / selected[1]
    weights = [_horner(row, u) for row in basis]
    motion = ca.vertcat(*(sum(w * selected[2 + 2 * i + axis] for i, w in enumerate(weights)) for axis in (0, 1)))
    return ca.if_else(t > knots[-1], ca.DM(positions[-1]), motion)


def _check_times(key, times):
    times = [finite_number(f"{key}[{i}]", v) for i, v in enumerate(times)]
    if times[0] != 0:
        raise TrajectorySettingError(f"{key}[0]", f"the first time must be 0, got {times[0]!r}")
    for i in range(1, len(times)):
        if times[i] <= times[i - 1]:
            raise TrajectorySettingError(f"{key}[{i}]", f"times must be strictly increasing, got {times[i]!r} "
                                                        f"after {times[i - 1]!r}")
    return tuple(times)


@dataclass(frozen=True)
class Line(Trajectory):
    """A straight move of P from rest at ``start`` to rest at ``end``, then P holds at ``end``.

    P(t) = (1 - s(t)) start + s(t) end with the profile s rising from 0 to 1
    over ``motion_time``:

    - ``"quintic"``: s = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = t / motion_time
      (the minimum-jerk rest-to-rest move): velocity and acceleration are
      exactly zero at both ends.
    - ``"trapezoidal"``: the linear segment with parabolic blends of the
      Robotics Toolbox (``lspb`` / ``trapezoidal``): constant acceleration
      over ``blend_time``, constant speed V = 1 / (motion_time - blend_time)
      (in s per second), constant deceleration over the last ``blend_time``.
      Velocity is exactly zero at both ends, but the acceleration there is the
      blend's constant +-V / blend_time (it jumps from 0 at t = 0 and back to 0
      at ``motion_time``); velocity is continuous, acceleration is not.

    Parameters
    ----------
    start, end : tuple of float
        P at t = 0 and from ``motion_time`` on (m).
    motion_time : float
        Duration of the move (s), positive.
    profile : {"quintic", "trapezoidal"}
    blend_time : float, optional
        Trapezoidal profile only: length of each blend (s), 0 < blend_time <=
        motion_time / 2 (the upper end is a triangular velocity profile).
        Default motion_time / 3, the toolbox's default (its default speed is
        1.5 times the mean speed).
    """

    start: tuple
    end: tuple
    motion_time: float
    profile: str = "quintic"
    blend_time: float = None

    def __post_init__(self):
        object.__setattr__(self, "start", _point("start", self.start))
        object.__setattr__(self, "end", _point("end", self.end))
        motion_time = finite_number("motion_time", self.motion_time)
        if motion_time <= 0:
            raise TrajectorySettingError("motion_time", f"must be positive, got {motion_time!r}")
        object.__setattr__(self, "motion_time", motion_time)
        if self.profile not in PROFILES:
            raise TrajectorySettingError("profile", f"expected one of {', '.join(map(repr, PROFILES))}, "
                                                    f"got {self.profile!r}")
        if self.profile == "quintic":
            if self.blend_time is not None:
                raise TrajectorySettingError("blend_time", "applies to profile = \"trapezoidal\" only")
            return
        blend_time = motion_time / 3 if self.blend_time is None else finite_number("blend_time", self.blend_time)
        if not 0 < blend_time <= motion_time / 2:
            raise TrajectorySettingError("blend_time", f"must lie in (0, motion_time / 2] = (0, {motion_time / 2:g}] "
                                                       f"s, got {blend_time!r}")
        object.__setattr__(self, "blend_time", blend_time)

    def position(self, t):
        import casadi as ca
        T = self.motion_time
        if self.profile == "quintic":
            # The two-point quintic Hermite interpolant with zero end velocities and accelerations is
            # (1 - s) start + s end with s = 10 tau^3 - 15 tau^4 + 6 tau^5; written from the nearer end.
            rest = np.zeros((2, 2))
            return hermite_path(t, (0.0, T), (self.start, self.end), rest, rest)
        tb = self.blend_time
        speed = 1.0 / (T - tb)
        acceleration = speed / tb
        first_blend = acceleration / 2 * t * t
        linear = speed * (t - tb / 2)
        last_blend = 1.0 - acceleration / 2 * (T - t) * (T - t)
        s = ca.if_else(t < tb, first_blend, ca.if_else(t < T - tb, linear, ca.if_else(t <= T, last_blend, 1.0)))
        return ca.vertcat(*((1 - s) * self.start[axis] + s * self.end[axis] for axis in (0, 1)))

    def describe(self):
        settings = {"kind": "line", "start": list(self.start), "end": list(self.end),
                    "motion_time": self.motion_time, "profile": self.profile}
        if self.profile == "trapezoidal":
            settings["blend_time"] = self.blend_time
        return settings


def clamped_spline(times, points):
    """The C2 cubic spline through ``points`` at ``times`` with zero velocity at both ends."""
    from scipy.interpolate import CubicSpline
    return CubicSpline(np.asarray(times, dtype=float), np.asarray(points, dtype=float), bc_type="clamped")


@dataclass(frozen=True)
class ViaPoints(Trajectory):
    """A C2 path through every point at its time, at rest at the first and the last point.

    Construction: one quintic polynomial per interval [t_k, t_k+1], the
    Hermite interpolant of position, velocity and acceleration at both ends.
    The knot velocities and accelerations are those of the C2 cubic spline
    through the points with zero end velocities (the clamped spline); at the
    first and the last point velocity and acceleration are set to zero.
    Neighbouring pieces share position, velocity and acceleration at their
    common knot, so P is C2 in time by construction, passes each point at its
    time exactly and starts and ends with exactly zero velocity and
    acceleration.  With two points this is the quintic `Line`.  After the last
    time P holds at the last point.

    Parameters
    ----------
    points : sequence of (x, y)
        At least two points (m).
    times : sequence of float
        Arrival time of each point (s): the first 0, strictly increasing.

    Attributes
    ----------
    via_points : numpy.ndarray (n, 2)
        The points, for figures.
    """

    points: tuple
    times: tuple
    _knots: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if isinstance(self.points, (str, bytes)) or not hasattr(self.points, "__len__"):
            raise TrajectorySettingError("points", f"expected a list of points [x, y], got {self.points!r}")
        if isinstance(self.times, (str, bytes)) or not hasattr(self.times, "__len__"):
            raise TrajectorySettingError("times", f"expected a list of times, got {self.times!r}")
        points = tuple(_point(f"points[{i}]", p) for i, p in enumerate(self.points))
        if len(points) < 2:
            raise TrajectorySettingError("points", f"at least 2 points are needed, got {len(points)}")
        if len(self.times) != len(points):
            raise TrajectorySettingError("times", f"one time per point is needed: {len(points)} points, "
                                                  f"{len(self.times)} times")
        times = _check_times("times", self.times)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "times", times)
        spline = clamped_spline(times, points)
        velocities = spline(times, 1)
        accelerations = spline(times, 2)
        velocities[[0, -1]] = 0.0
        accelerations[[0, -1]] = 0.0
        object.__setattr__(self, "_knots", (velocities, accelerations))

    @property
    def via_points(self):
        """The points as an (n, 2) array."""
        return np.array(self.points)

    @property
    def motion_time(self):
        """Arrival time at the last point (s)."""
        return self.times[-1]

    def position(self, t):
        velocities, accelerations = self._knots
        return hermite_path(t, self.times, self.points, velocities, accelerations)

    def describe(self):
        return {"kind": "via_points", "points": [list(p) for p in self.points], "times": list(self.times),
                "motion_time": self.motion_time}


@dataclass(frozen=True)
class Samples(Trajectory):
    """A measured path: the C2 cubic spline through samples of P, at rest at both ends.

    The spline is the clamped one (zero velocity at the first and the last
    sample): the path starts from rest and, when it holds at the last sample
    after ``t[-1]``, its velocity stays continuous (a not-a-knot or natural
    spline would end with a jump in velocity there).  Its acceleration at
    the ends is the spline's, generally not zero.  Each piece is written as
    the cubic Hermite polynomial of the spline's knot positions and
    velocities, which is the spline itself; P passes every sample exactly.

    Parameters
    ----------
    t : sequence of float
        Sample times (s): the first 0, strictly increasing, at least 4.
    xy : sequence of (x, y)
        P at each sample time (m).
    source : str, optional
        Where the samples come from (a file name), for reports.
    """

    t: tuple
    xy: tuple
    source: str = None
    _velocities: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if isinstance(self.xy, (str, bytes)) or not hasattr(self.xy, "__len__"):
            raise TrajectorySettingError("xy", f"expected a list of points [x, y], got {self.xy!r}")
        if isinstance(self.t, (str, bytes)) or not hasattr(self.t, "__len__"):
            raise TrajectorySettingError("t", f"expected a list of times, got {self.t!r}")
        xy = tuple(_point(f"xy[{i}]", p) for i, p in enumerate(self.xy))
        if len(xy) < MIN_SAMPLES:
            raise TrajectorySettingError("xy", f"at least {MIN_SAMPLES} samples are needed, got {len(xy)}")
        if len(self.t) != len(xy):
            raise TrajectorySettingError("t", f"one time per sample is needed: {len(xy)} points, {len(self.t)} times")
        object.__setattr__(self, "t", _check_times("t", self.t))
        object.__setattr__(self, "xy", xy)
        velocities = clamped_spline(self.t, xy)(self.t, 1)
        velocities[[0, -1]] = 0.0
        object.__setattr__(self, "_velocities", velocities)

    @property
    def motion_time(self):
        """Time of the last sample (s)."""
        return self.t[-1]

    def spline(self):
        """The clamped ``scipy.interpolate.CubicSpline`` through the samples (for comparisons)."""
        return clamped_spline(self.t, self.xy)

    def position(self, t):
        return hermite_path(t, self.t, self.xy, self._velocities)

    def describe(self):
        return {"kind": "samples", "file": self.source, "n_samples": len(self.t), "motion_time": self.motion_time}


def read_samples(path):
    """Samples of P from a CSV file with the header ``t,x,y`` (any order, no other column).

    Rows are counted as lines of the file, the header being row 1.

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    Samples

    Raises
    ------
    SamplesFileError
        Naming the file, the row and the reason: a file that does not exist
        or cannot be read, a missing, unknown or repeated column, a row with
        the wrong number of values, an empty row, a value that is not a
        finite number, times that do not start at 0 or do not increase, fewer
        than 4 samples.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SamplesFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SamplesFileError(f"{path}: cannot be read: {error}") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise SamplesFileError(f"{path}: empty file; expected the header {','.join(SAMPLE_COLUMNS)}")
    header = [name.strip() for name in rows[0]]
    for name in header:
        if name not in SAMPLE_COLUMNS:
            raise SamplesFileError(f"{path}, row 1: unknown column {name!r}; the columns are "
                                   f"{', '.join(SAMPLE_COLUMNS)}")
    for name in SAMPLE_COLUMNS:
        if name not in header:
            raise SamplesFileError(f"{path}, row 1: missing column {name!r}")
        if header.count(name) > 1:
            raise SamplesFileError(f"{path}, row 1: column {name!r} appears {header.count(name)} times")
    columns = [header.index(name) for name in SAMPLE_COLUMNS]
    values = []
    for row_number, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            raise SamplesFileError(f"{path}, row {row_number}: empty row")
        if len(row) != len(header):
            raise SamplesFileError(f"{path}, row {row_number}: expected {len(header)} values, got {len(row)}")
        numbers = []
        for name, column in zip(SAMPLE_COLUMNS, columns):
            cell = row[column].strip()
            try:
                number = float(cell)
            except ValueError:
                raise SamplesFileError(f"{path}, row {row_number}: {name} is not a number: {cell!r}") from None
            if not math.isfinite(number):
                raise SamplesFileError(f"{path}, row {row_number}: {name} is not a finite number: {cell!r}")
            numbers.append(number)
        if not values and numbers[0] != 0:
            raise SamplesFileError(f"{path}, row {row_number}: the first time must be 0, got {numbers[0]!r}")
        if values and numbers[0] <= values[-1][0]:
            raise SamplesFileError(f"{path}, row {row_number}: t must be strictly increasing, got {numbers[0]!r} "
                                   f"after {values[-1][0]!r}")
        values.append(numbers)
    if len(values) < MIN_SAMPLES:
        raise SamplesFileError(f"{path}: at least {MIN_SAMPLES} samples are needed, got {len(values)}")
    values = np.array(values)
    return Samples(tuple(values[:, 0]), tuple(map(tuple, values[:, 1:])), source=str(path))
