"""Adaptive search along segments of the box: bisection of kinks and cliffs.

Most extremes of these responses sit on corners of the alpha-cut box, and most
of the others on its edges.  Near joint-velocity reversals, though, the closed
loop has branch switches: a joint either breaks away from near-zero velocity
one way or the other, and which way depends on the parameters.  Across the
switching surface the trajectory jumps, and on the side that lingers longest
the errors grow steeply (like the logarithm of the distance to the surface),
so the extreme of an instant after the reversal is the value reached as the
parameters tend to the surface.  No sampling of fixed resolution finds it.

``refine_segments`` samples segments adaptively: an interval [a, b] whose
midpoint's outputs differ from the average of its ends by more than a
tolerance at an instant where the interval could still move a bound is split
in two.  On smooth stretches this stops after a few levels; an interval that
holds a jump keeps the jump in one half at every level, and is bisected down
to ``min_length`` (a fraction of the segment), i.e. to the switching surface
to near machine precision.  Every simulated point updates every bound.

Where the outputs are smooth the offsets fall by four per halving, and once
they fall by more than ``SMOOTH_RATIO`` from the parent interval's while below
``SMOOTH_BELOW`` of the peak width, what further halvings could gain is below
what the certification accepts: such entries no longer keep an interval open
(an oscillating output, such as the hunting of a robot at rest, would
otherwise be bisected to the tolerance wherever it bends).
"""

import numpy as np

from uncertainty.search import native_segments

#: An interval is split when its midpoint's outputs differ from the mean of its
#: ends by more than this fraction of the output's envelope peak width.
LINEARITY_TOLERANCE = 2e-5
#: Intervals shorter than this fraction of their segment are not split further.
MIN_LENGTH = 2.0 ** -46
#: A bound is "within reach" of an interval when the interval's best end is at
#: most this many times its midpoint deviation (plus the tolerance) from the bound.
REACH = 4.0
#: ...but never more than this fraction of the peak width: at a jump the deviation
#: stays about half the jump at every level, while what the values can still gain
#: towards the switching surface is the slow growth on its lingering side.
MAX_REACH = 3e-2
#: An entry (output, instant) of an interval whose midpoint offset fell by more than this
#: factor from its parent interval's is in the smooth regime: a smooth output's offset falls
#: by 4 per halving, a kink's by 2 on average, a jump's or a logarithmic cliff's not at all...
SMOOTH_RATIO = 3.0
#: ...and when its offset is also below this fraction of the peak width, it does not keep the
#: interval open: further halvings could gain at most about a third of it (offsets of 1/4,
#: 1/16, ... of it), a third of the first-order gain the certification accepts
#: (``uncertainty.search.certify.CERTIFY_TOLERANCE``).
SMOOTH_BELOW = 1e-4
#: Intervals handled per batch of simulations (memory: about 0.5 MB per interval).
CHUNK = 256


def segment_lattice(starts, ends, points_per_segment):
    """Points at equal fractions along segments.

    Parameters
    ----------
    starts, ends : ndarray (n_segments, n_vars)
    points_per_segment : int
        Ends included.

    Returns
    -------
    numpy.ndarray (n_segments, points_per_segment, n_vars)
    """
    fractions = np.linspace(0.0, 1.0, points_per_segment)
    return starts[:, None, :] + fractions[None, :, None] * (ends - starts)[:, None, :]


def box_edges(box):
    """The edges of a box (n_vars, 2) as segments: (starts, ends), each (n_edges, n_vars).

    Coordinates of zero width give no edge along them.
    """
    n = box.shape[0]
    starts, ends = [], []
    for free in range(n):
        if not box[free, 1] > box[free, 0]:
            continue
        others = [j for j in range(n) if j != free]
        codes = (np.arange(2 ** (n - 1))[:, None] >> np.arange(n - 1)[None, :]) & 1
        corner = np.where(codes == 1, box[others, 1][None, :], box[others, 0][None, :])
        start = np.empty((len(codes), n))
        start[:, others] = corner
        start[:, free] = box[free, 0]
        end = start.copy()
        end[:, free] = box[free, 1]
        starts.append(start)
        ends.append(end)
    unique = np.unique(np.hstack([np.vstack(starts), np.vstack(ends)]), axis=0)
    return unique[:, :n], unique[:, n:]


def _open(envelope, middle, y_left, y_middle, y_right, tolerance, lower_outputs, base, reach=REACH,
          max_reach=MAX_REACH, native=True, parent_offset=None, smooth_ratio=SMOOTH_RATIO, smooth_below=SMOOTH_BELOW):
    """(n,) True for the intervals to split: not linear where they could still move a bound.

    The values are deviations from ``base`` (n_outputs, n_t), the outputs of one
    point of the box, so that single precision resolves them however far the
    outputs themselves are from 0 (x_P of 0.05 m with an envelope of micrometres).

    An interval is not linear at an instant when its midpoint's output is off
    the mean of its ends by more than ``tolerance`` (relative to the output's
    peak width); it could move a bound there when its three values come within
    ``reach`` deviations (at most ``max_reach`` of the peak width, plus the
    tolerance) of that bound, at any level whose box holds the interval.
    Lower bounds count only for ``lower_outputs``.  With ``parent_offset``
    (the midpoint offsets, ``midpoint_offsets``, of each interval's parent, of
    which it is a half), an entry whose offset is below ``smooth_below`` of the
    peak width and fell by more than ``smooth_ratio`` from its parent's is
    smooth there and does not keep the interval open (``SMOOTH_RATIO``).  The
    test runs as one compiled loop (``uncertainty.search.native_segments``) where it
    can be built (``native``), else in numpy; both perform the same
    single-precision operations.
    """
    # The bounds as deviations from the base too, rounded to single precision only after the subtraction.
    bounds = (envelope.bounds - np.asarray(base, dtype=float)[:, None, :, None]).astype(np.float32)
    if native and native_segments.available():
        return native_segments.segment_open(
            y_left, y_middle, y_right, envelope.peak_widths().astype(np.float32),
            bounds.transpose(1, 0, 2, 3), envelope.inside(middle),
            np.asarray(lower_outputs, dtype=bool), tolerance, reach, max_reach, parent_offset, smooth_ratio,
            smooth_below)
    scale = envelope.peak_widths().astype(y_middle.dtype)[None, :, None]
    offset = midpoint_offsets(y_left, y_middle, y_right)
    nonlinear = offset > tolerance * scale
    rows = np.flatnonzero(nonlinear.any(axis=(1, 2)))
    result = np.zeros(len(middle), dtype=bool)
    if rows.size == 0:
        return result
    # Dense over the intervals that are not linear somewhere: cheaper than gathering the entries.
    nonlinear, offset = nonlinear[rows], offset[rows]
    y_left, y_middle, y_right = y_left[rows], y_middle[rows], y_right[rows]
    fell = None if parent_offset is None else offset * np.float32(smooth_ratio) < parent_offset[rows]
    offset /= scale  # the deviation, relative to the peak width
    if fell is not None:
        nonlinear &= ~(fell & (offset < np.float32(smooth_below)))
    margin = (np.minimum(reach * offset, max_reach) + tolerance) * scale
    upper = np.maximum(np.maximum(y_left, y_right), y_middle) + margin
    lower = np.minimum(np.minimum(y_left, y_right), y_middle) - margin
    inside = envelope.inside(middle[rows])
    lower_outputs = np.asarray(lower_outputs)[None, :, None]
    near = np.zeros(nonlinear.shape, dtype=bool)
    for a in range(inside.shape[1]):
        if not inside[:, a].any():
            continue
        level = bounds[:, a]  # single precision like the values: no double-precision temporaries of their size
        reach = (upper >= level[None, :, :, 1]) | (lower_outputs & (lower <= level[None, :, :, 0]))
        near |= inside[:, a, None, None] & reach
    result[rows] = (nonlinear & near).any(axis=(1, 2))
    return result


def midpoint_offsets(y_left, y_middle, y_right):
    """|y_middle - (y_left + y_right) / 2| in the precision of the values (single in the segment search)."""
    offset = np.add(y_left, y_right)  # then, in place
    offset *= 0.5
    np.subtract(y_middle, offset, out=offset)
    np.abs(offset, out=offset)
    return offset


def refine_segments(analysis, lattice, values, base, tolerance=LINEARITY_TOLERANCE, min_length=MIN_LENGTH,
                    max_rounds=60, lower_outputs=None, progress=None, follow_below=None, reach=REACH,
                    max_reach=MAX_REACH, smooth_ratio=SMOOTH_RATIO, smooth_below=SMOOTH_BELOW):
    """Bisect the intervals of sampled segments where the outputs are not linear.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
        Simulates points and updates the envelope.
    lattice : ndarray (n_segments, m, n_vars)
        Points along each segment (``segment_lattice``), all inside the box of
        the analysis' outermost level.
    values : ndarray (n_segments, m, n_outputs, n_t)
        Their simulated outputs, as deviations from ``base``.  The ends of open
        intervals are kept so, in single precision: ample for the linearity
        test (the bounds themselves come from the double-precision simulations).
    base : ndarray (n_outputs, n_t)
        The outputs the deviations are taken from (those of a point of the box).
    tolerance : float
        Relative midpoint deviation below which an interval is taken as linear.
    min_length : float
        Smallest interval, as a fraction of its segment.
    lower_outputs : ndarray of bool (n_outputs,), optional
        Outputs whose lower bounds the search serves (default all).  The
        minima of e_sum sit on its kinks, mostly inside the box, and have a
        search of their own.
    max_rounds : int
    progress : callable, optional
    follow_below : float, optional
        Intervals shorter than this fraction of their segment keep only the
        half across which the outputs change most (the one holding the jump),
        as a bisection does: at a switching surface the values on its
        lingering side grow towards it, so the other half, further from the
        surface, cannot hold the supremum.  Default: both halves of every open
        interval are kept.
    reach, max_reach : float
        An interval could still move a bound within ``reach`` times its
        midpoint deviation of it, at most ``max_reach`` of the peak width
        (``REACH``, ``MAX_REACH``).
    smooth_ratio, smooth_below : float
        Entries in the smooth regime do not keep a half of an interval open
        (``SMOOTH_RATIO``, ``SMOOTH_BELOW``; the lattice's intervals have no
        parent); ``smooth_below = 0`` bisects smooth stretches to the tolerance.

    Returns
    -------
    dict
        ``simulations`` run, ``rounds``, ``at_floor``: intervals still open at
        ``min_length`` (jumps bisected to the end, and next to a jump its
        other half where rounding noise still looks non-linear).
    """
    envelope = analysis.envelope
    m = lattice.shape[1]
    lower_outputs = np.ones(values.shape[2], dtype=bool) if lower_outputs is None else np.asarray(lower_outputs)
    left = lattice[:, :-1].reshape(-1, lattice.shape[2])
    right = lattice[:, 1:].reshape(-1, lattice.shape[2])
    y_left = values[:, :-1].reshape((-1,) + values.shape[2:]).astype(np.float32, copy=False)
    y_right = values[:, 1:].reshape((-1,) + values.shape[2:]).astype(np.float32, copy=False)
    length = np.full(len(left), 1.0 / (m - 1))
    parent = None  # the midpoint offsets of each interval's parent (``_open``)
    n_simulated = rounds = at_floor_total = 0
    for rounds in range(1, max_rounds + 1):
        if len(left) == 0:
            break
        children = []
        starts = range(0, len(left), CHUNK)
        middles = (0.5 * (left[s:s + CHUNK] + right[s:s + CHUNK]) for s in starts)
        for chunk, (middle, y_middle, _) in zip(starts, analysis.simulate_batches(middles)):
            part = slice(chunk, chunk + CHUNK)
            y_middle = (y_middle - base).astype(np.float32)
            n_simulated += len(middle)
            keep = _open(envelope, middle, y_left[part], y_middle, y_right[part], tolerance, lower_outputs, base,
                         reach, max_reach, parent_offset=None if parent is None else parent[part],
                         smooth_ratio=smooth_ratio, smooth_below=smooth_below)
            at_floor = keep & (length[part] / 2 < min_length)
            at_floor_total += int(at_floor.sum())
            split = keep & ~at_floor
            take_left = take_right = split
            if follow_below is not None:
                following = split & (length[part] < follow_below)
                if following.any():
                    scale = envelope.peak_widths().astype(np.float32)[None, :, None]
                    change_left = (np.abs(y_middle - y_left[part]) / scale).max(axis=(1, 2))
                    change_right = (np.abs(y_right[part] - y_middle) / scale).max(axis=(1, 2))
                    take_left = split & ~(following & (change_left < change_right))
                    take_right = split & ~(following & (change_left >= change_right))
            index_left, index_right = np.flatnonzero(take_left), np.flatnonzero(take_right)
            offset = midpoint_offsets(y_left[part], y_middle, y_right[part])
            children.append((np.concatenate([left[part][index_left], middle[index_right]]),
                             np.concatenate([middle[index_left], right[part][index_right]]),
                             np.concatenate([y_left[part][index_left], y_middle[index_right]]),
                             np.concatenate([y_middle[index_left], y_right[part][index_right]]),
                             np.concatenate([length[part][index_left], length[part][index_right]]) / 2,
                             np.concatenate([offset[index_left], offset[index_right]])))
        left, right, y_left, y_right, length, parent = (np.concatenate(column) for column in zip(*children))
        if progress is not None:
            progress("segment bisection", rounds, max_rounds)
    if progress is not None:
        progress("segment bisection", rounds, rounds)  # done: complete the bar
    return {"simulations": n_simulated, "rounds": rounds, "at_floor": at_floor_total}
