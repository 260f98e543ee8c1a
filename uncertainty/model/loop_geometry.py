"""Whether the loop of a plant's geometry closes in the working mode beyond the margin, at points and over boxes.

At points the test is exact (``point_verdicts``); over a box of the six lengths
it is proven by interval arithmetic (``prove_geometry``).

The geometry of a box, by interval arithmetic
---------------------------------------------
At one instant the active angles qa = (qa1, qa2) are fixed numbers, and the
configuration depends on the six lengths g = (l1_1, l1_2, l2_1, l2_2, xa_1,
xa_2) alone.  With e_i = (cos qa_i, sin qa_i), B_i = (xa_i, 0) + l1_i e_i and
D = B2 - B1 (|D| = rho, direction psi), the passive links make the triangle
B1 P B2; its angle beta at B1, gamma at B2 and pi - beta - gamma at P follow
from the law of cosines, and in the assembly mode of the generated forward
kinematics (P clockwise of D seen from B1)::

    qp1 = psi - beta,   qp2 = psi + pi + gamma,
    measure 1 = sin(qp1 - qp2) = sin(angle at P),
    measure 2 = sin(qa1 - qp1) = sin(qa1 - psi + beta),
    measure 3 = sin(qp2 - qa2) = sin(qa2 - psi - gamma).

The loop closes and measure 1 >= margin > 0 exactly when the cosine of the
angle at P, (l2_1^2 + l2_2^2 - rho^2) / (2 l2_1 l2_2), lies within
+-c, c = sqrt(1 - margin^2) (c just below 1 for margin 0: strictly inside),
that is when

    l2_1^2 + l2_2^2 - 2 c l2_1 l2_2  <=  rho^2  <=  l2_1^2 + l2_2^2 + 2 c l2_1 l2_2.

The two sides share no parameter.  The left one is convex in (l2_1, l2_2), so
its maximum over the box is at one of its four corners; the right one grows
with both lengths, so its minimum is at the lower corner.  rho^2 = Dx^2 + Dy^2
is enclosed by interval arithmetic on Dx and Dy (each an exact interval: every
parameter appears once in each).  Measures 2 and 3 are enclosed by interval
arithmetic too: psi over the rectangle Dx x Dy (which must exclude the origin;
its extreme directions are at its corners), beta and gamma by arccos of
enclosures of their cosines, and the least sine over the resulting interval of
angles.  Every enclosure is sound: the floating-point operations round
outwards (one ulp, enough for the correctly rounded + - * / sqrt), the
transcendental functions (cos, sin, atan2, arccos) get ``ANGLE_SLACK``.

An enclosure that proves all three conditions at an instant proves them for
every plant of the box at that instant.  Where it does not, the box is bisected
along its widest side (all six are lengths in metres), instant by instant
(branch and bound), until every (sub-box, instant) is proven, or a point fails
the exact test of ``check_plants`` (a witness: the box is refused), or
``MAX_BOX_EVALUATIONS`` enclosures have been computed (the box is refused as
not provable, which only happens within rounding of the limit).  Witnesses are
looked for first where a failure is most likely: each parameter at each end of
its interval (the others nominal), then the corners of the box, then the
centres of the sub-boxes that the enclosures do not prove.  A witness is
pushed to the ends of the intervals where it still fails there, then reduced
to the parameters that make it fail: one that fails alone (the others
nominal), or else those left after resetting each to nominal in turn as long
as the plant still fails (until none can be reset), so that the refusal names
the parameter(s), the end of the interval and the first instant at fault.
"""

import math

import numpy as np

#: Kinds of failure of a configuration.
CLOSES, NO_CLOSURE, OUT_OF_MODE, IN_MARGIN = 0, 1, 2, 3


#: Absolute widening (rad, or a dimensionless sine or cosine) of every cos, sin, atan2 and arccos
#: of the enclosures: far above their rounding error (about 1e-16), far below any margin.
ANGLE_SLACK = 1e-12


#: Plants per chunk of the exact point test (bounds its temporary arrays to a few MB).
_POINT_CHUNK = 64


def trig(angles):
    """cos qa1, sin qa1, cos qa2, sin qa2 of angles (2, n)."""
    angles = np.asarray(angles, dtype=float)
    return np.cos(angles[0]), np.sin(angles[0]), np.cos(angles[1]), np.sin(angles[1])


def configuration_measures(geometry, c1, s1, c2, s2):
    """Closure and singularity measures of configurations, as the generated kinematics computes them.

    Parameters
    ----------
    geometry : ndarray (..., 6)
        Values of ``GEOMETRY``.
    c1, s1, c2, s2 : ndarray
        cos and sin of the active angles, broadcasting against ``geometry[..., 0]``.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        Whether the loop closes; the three measures (3, ...) of ``MEASURES``
        (meaningless where it does not close); and rho = |B1 B2|.
    """
    g = np.asarray(geometry, dtype=float)
    l11, l12, l21, l22, xa1, xa2 = (g[..., j] for j in range(6))
    dx = xa2 + l12 * c2 - xa1 - l11 * c1
    dy = l12 * s2 - l11 * s1
    dd = dx * dx + dy * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        x9 = dd + l21 * l21 - l22 * l22
        radicand = l21 * l21 - x9 * x9 / (4 * dd)
        closes = (dd > 0) & (radicand >= 0)
        along = x9 / (2 * dd)
        height = np.sqrt(np.where(closes, radicand, 0.0)) / np.sqrt(dd)
        px, py = along * dx + height * dy, along * dy - height * dx  # P - B1
        ux1, uy1 = px / l21, py / l21
        ux2, uy2 = (px - dx) / l22, (py - dy) / l22
        measures = np.stack([ux2 * uy1 - uy2 * ux1, ux1 * s1 - uy1 * c1, c2 * uy2 - s2 * ux2])
    return closes, measures, np.sqrt(dd)


def point_verdicts(geometry, trig, margin):
    """Per point (rows of ``geometry``): first failing instant (-1: none), kind, measure index, value."""
    geometry = np.atleast_2d(geometry)
    n = len(geometry)
    first = np.full(n, -1)
    kind = np.zeros(n, dtype=int)
    which = np.zeros(n, dtype=int)
    value = np.zeros(n)
    for start in range(0, n, _POINT_CHUNK):
        part = slice(start, start + _POINT_CHUNK)
        closes, measures, _ = configuration_measures(geometry[part, None, :], *trig)
        closes = np.broadcast_to(closes, measures.shape[1:])
        minimum = np.where(closes, measures.min(axis=0), -np.inf)
        bad = ~closes | (minimum <= 0) | (minimum < margin)
        rows = np.flatnonzero(bad.any(axis=1))
        if not rows.size:
            continue
        k = bad[rows].argmax(axis=1)
        m = measures[:, rows, k]
        j = m.argmin(axis=0)
        first[start + rows] = k
        which[start + rows] = j
        value[start + rows] = m[j, np.arange(len(rows))]
        kind[start + rows] = np.where(~closes[rows, k], NO_CLOSURE,
                                      np.where(value[start + rows] <= 0, OUT_OF_MODE, IN_MARGIN))
    return first, kind, which, value


def fails(geometry, trig, margin):
    return point_verdicts(geometry, trig, margin)[0] >= 0


class _Interval:
    """Closed intervals [lo, hi], elementwise over numpy arrays, every operation rounded outwards."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi

    @classmethod
    def outward(cls, lo, hi):
        return cls(np.nextafter(lo, -np.inf), np.nextafter(hi, np.inf))

    def __add__(self, other):
        return _Interval.outward(self.lo + other.lo, self.hi + other.hi)

    def __sub__(self, other):
        return _Interval.outward(self.lo - other.hi, self.hi - other.lo)

    def __mul__(self, other):
        products = (self.lo * other.lo, self.lo * other.hi, self.hi * other.lo, self.hi * other.hi)
        return _Interval.outward(np.minimum.reduce(products), np.maximum.reduce(products))

    def __truediv__(self, other):
        """Division by a positive interval ([-inf, inf] where ``other`` may be zero or negative)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            quotients = (self.lo / other.lo, self.lo / other.hi, self.hi / other.lo, self.hi / other.hi)
            lo, hi = np.minimum.reduce(quotients), np.maximum.reduce(quotients)
        positive = other.lo > 0
        return _Interval.outward(np.where(positive, lo, -np.inf), np.where(positive, hi, np.inf))

    def square(self):
        a, b = self.lo * self.lo, self.hi * self.hi
        spans_zero = (self.lo <= 0) & (self.hi >= 0)
        return _Interval.outward(np.where(spans_zero, 0.0, np.minimum(a, b)), np.maximum(a, b))

    def sqrt(self):
        return _Interval.outward(np.sqrt(np.maximum(self.lo, 0.0)), np.sqrt(np.maximum(self.hi, 0.0)))


def _point(value):
    value = np.asarray(value, dtype=float)
    return _Interval(value, value)


def _least_sine(lo, hi):
    """A lower bound of sin over [lo, hi] (elementwise)."""
    # The minima of sin are at -pi/2 + 2 pi j; the first one at or after lo, found with room for rounding.
    j = np.ceil((lo - 1e-9 + math.pi / 2) / (2 * math.pi))
    holds_minimum = (-math.pi / 2 + 2 * math.pi * j <= hi + 1e-9) | (hi - lo >= 2 * math.pi)
    return np.where(holds_minimum, -1.0, np.minimum(np.sin(lo), np.sin(hi)) - ANGLE_SLACK)


def _cosine_limit(margin):
    """A float below sqrt(1 - margin^2) by more than its rounding, so below 1 (strict for margin 0)."""
    return math.sqrt(1.0 - margin * margin) * (1.0 - 1e-15)


def _enclosures_prove(lo, hi, trig, qa, margin):
    """Whether interval enclosures prove closure and margin, per pair (sub-box, instant).

    Parameters
    ----------
    lo, hi : ndarray (n_pairs, 6)
        Sub-boxes of ``GEOMETRY``, lengths positive.
    trig : tuple of 4 ndarray (n_pairs,)
        cos qa1, sin qa1, cos qa2, sin qa2 at each pair's instant.
    qa : ndarray (2, n_pairs)
        The active angles at each pair's instant.
    margin : float

    Returns
    -------
    numpy.ndarray of bool (n_pairs,)
    """
    # A NaN or infinite bound (a sub-box far from admissible) makes every comparison below false: unproven.
    with np.errstate(all="ignore"):
        return _enclosure_verdicts(lo, hi, trig, qa, margin)


def _enclosure_verdicts(lo, hi, trig, qa, margin):
    c1, s1, c2, s2 = (_Interval(c - ANGLE_SLACK, c + ANGLE_SLACK) for c in trig)
    l11, l12, l21, l22, xa1, xa2 = (_Interval(lo[:, j], hi[:, j]) for j in range(6))
    dx = (xa2 - xa1) + (l12 * c2 - l11 * c1)
    dy = l12 * s2 - l11 * s1
    dd = dx.square() + dy.square()

    # Closure and measure 1: the cosine of the angle at P within +-c (see the module's docstring).
    twice_c = _point(2 * _cosine_limit(margin))
    most_minus = np.maximum.reduce([(_point(a).square() + _point(b).square() - twice_c * _point(a) * _point(b)).hi
                                    for a in (lo[:, 2], hi[:, 2]) for b in (lo[:, 3], hi[:, 3])])
    a, b = _point(lo[:, 2]), _point(lo[:, 3])
    least_plus = (a.square() + b.square() + twice_c * a * b).lo
    proven = (most_minus < dd.lo) & (dd.hi < least_plus)

    # Measures 2 and 3: psi over the rectangle Dx x Dy, beta and gamma by the law of cosines.
    proven &= (dx.lo > 0) | (dx.hi < 0) | (dy.lo > 0) | (dy.hi < 0)
    reference = np.arctan2(0.5 * (dy.lo + dy.hi), 0.5 * (dx.lo + dx.hi))
    deviations = [np.remainder(np.arctan2(y, x) - reference + math.pi, 2 * math.pi) - math.pi
                  for y in (dy.lo, dy.hi) for x in (dx.lo, dx.hi)]
    psi_lo = reference + np.minimum.reduce(deviations) - ANGLE_SLACK
    psi_hi = reference + np.maximum.reduce(deviations) + ANGLE_SLACK
    rho = dd.sqrt()
    two = _point(2.0)
    angles = []
    for near, far in ((l21, l22), (l22, l21)):
        cosine = (dd + near.square() - far.square()) / (two * rho * near)
        # Where closure is proven the true cosine lies in [-1, 1]: intersecting keeps an enclosure.
        angles.append((np.arccos(np.clip(cosine.hi, -1.0, 1.0)) - ANGLE_SLACK,
                       np.arccos(np.clip(cosine.lo, -1.0, 1.0)) + ANGLE_SLACK))
    (beta_lo, beta_hi), (gamma_lo, gamma_hi) = angles
    slack = 4 * ANGLE_SLACK  # the sums below: a few roundings of numbers below 10
    least_2 = _least_sine(qa[0] - psi_hi + beta_lo - slack, qa[0] - psi_lo + beta_hi + slack)
    least_3 = _least_sine(qa[1] - psi_hi - gamma_hi - slack, qa[1] - psi_lo - gamma_lo + slack)
    for least in (least_2, least_3):
        proven &= (least > 0) & (least >= margin)
    return proven


def prove_geometry(lower, upper, nominal, trig, qa, margin, max_evaluations, search=True):
    """Branch and bound over a box of ``GEOMETRY`` at every instant.

    Returns
    -------
    (str, object, int, int)
        ("proven", None, ...), ("witness", point (6,), ...) or ("undecided",
        None, ...), then the sub-boxes and the enclosures computed.
    """
    n_t = len(trig[0])
    lo, hi, k = np.tile(lower, (n_t, 1)), np.tile(upper, (n_t, 1)), np.arange(n_t)
    evaluations = sub_boxes = 0
    while True:
        proven = _enclosures_prove(lo, hi, tuple(c[k] for c in trig), qa[:, k], margin)
        evaluations += len(k)
        sub_boxes += int(np.sum(proven))
        lo, hi, k = lo[~proven], hi[~proven], k[~proven]
        if not len(k):
            return "proven", None, sub_boxes, evaluations
        if search:  # once: each parameter at each end of its interval, then the corners
            search = False
            varying = [j for j in range(6) if upper[j] > lower[j]]
            ends = []
            for j in varying:
                for end in (lower[j], upper[j]):
                    point = nominal.copy()
                    point[j] = end
                    ends.append(point)
            corners = np.tile(nominal, (2 ** len(varying), 1))  # at most 64
            for bit, j in enumerate(varying):
                corners[:, j] = np.where((np.arange(len(corners)) >> bit) & 1, upper[j], lower[j])
            ends = np.vstack(ends + [corners])
            failing = np.flatnonzero(fails(ends, trig, margin))
            if failing.size:
                return "witness", ends[failing[0]], sub_boxes, evaluations
        centres = 0.5 * (lo + hi)
        closes, measures, _ = configuration_measures(centres, *(c[k] for c in trig))
        least = np.where(closes, measures.min(axis=0), -np.inf)
        failing = np.flatnonzero((least <= 0) | (least < margin))
        if failing.size:
            return "witness", centres[failing[0]], sub_boxes, evaluations
        widths = hi - lo
        side = widths.argmax(axis=1)
        rows = np.arange(len(k))
        splittable = widths[rows, side] > 0  # a point passed its exact test just above
        sub_boxes += int(np.sum(~splittable))
        if evaluations + 2 * int(np.sum(splittable)) > max_evaluations:
            return "undecided", None, sub_boxes, evaluations
        lo, hi, k, side, centres = (a[splittable] for a in (lo, hi, k, side, centres))
        rows = np.arange(len(k))
        upper_half_lo, lower_half_hi = lo.copy(), hi.copy()
        upper_half_lo[rows, side] = centres[rows, side]
        lower_half_hi[rows, side] = centres[rows, side]
        lo, hi, k = np.vstack([lo, upper_half_lo]), np.vstack([lower_half_hi, hi]), np.concatenate([k, k])
