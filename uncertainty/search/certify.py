"""First-order optimality of every bound's incumbent, from exact sensitivities.

A bound (output, alpha-level, lower or upper, instant) is certified when the
first-order gain its incumbent could still make over the box is at most
``CERTIFY_TOLERANCE`` of the output's envelope peak: the Karush-Kuhn-Tucker
conditions of its box problem, to that tolerance.
"""

import numpy as np

from uncertainty.search.envelope import RAW_ROWS, output_gradients
from uncertainty.simulation.sensitivity import pass_widths, points_per_batch

#: A bound is certified when the first-order gain its incumbent could still make
#: over the box is at most this fraction of the output's envelope peak.
CERTIFY_TOLERANCE = 1e-4

#: Adjoint sweeps that cost about one pass of forward sensitivities (``uncertainty.simulation.adjoint``): a
#: point needing at most this many sweeps per pass (``swept_sensitivities``) is swept, not run forward.
SWEEPS_PER_PASS = 2
#: The seeds of a sweep of e1 and e2 together (``swept_sensitivities``); other sweeps name their raw output's row.
BOTH_ERRORS = -1

#: Incumbents whose sensitivities are computed at once (about 0.5 MB each).
CHUNK = 128


def incumbent_sensitivities(analysis, o, a, side, k, chunk=CHUNK):
    """Errors, their Jacobian and the objective's gradient at the incumbents of many bounds.

    Each distinct incumbent is run once, with forward sensitivities, up to the
    last instant of the bounds it holds; runs of similar horizons share a batch
    of at most ``chunk`` points (so memory does not grow with their number).
    Where the analysis takes gradients by the adjoint (``AnalysisState.adjoint``), an
    incumbent that holds bounds at no more instants than a forward run would
    take passes (``uncertainty.simulation.sensitivity.pass_widths``) has adjoint sweeps
    instead (``swept_sensitivities``): a sweep costs about one pass.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    o, a, side, k : ndarray (m,) of int
        The bounds: output, level, lower (0) or upper (1), instant.
    chunk : int

    Yields
    ------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray, numpy.ndarray)
        Per batch: the bounds it serves (a boolean mask over the m), and for
        those (e1, e2) (n, 2), d(e1, e2)/dx (n, 2, n_vars) and the gradient of
        the bound's output (n, n_vars) at the incumbent.  d(e1, e2)/dx is NaN
        for the swept bounds of outputs other than e_sum (``swept_sensitivities``).
    """
    if not analysis.adjoint:
        yield from _forward_sensitivities(analysis, o, a, side, k, chunk)
        return
    unique, inverse = np.unique(analysis.envelope.arguments[o, a, k, side], axis=0, return_inverse=True)
    swept, e, de, gradient = swept_sensitivities(analysis, inverse.ravel(), unique, k, np.asarray(analysis.outputs)[o])
    if np.any(swept):
        yield swept, e, de, gradient
    forward = np.flatnonzero(~swept)
    if forward.size:
        for served, e, de, gradient in _forward_sensitivities(analysis, o[forward], a[forward], side[forward],
                                                             k[forward], chunk):
            mask = np.zeros(len(o), dtype=bool)
            mask[forward[served]] = True
            yield mask, e, de, gradient


def swept_sensitivities(analysis, ids, points, k, names):
    """Errors, their Jacobian and the objective's gradient by adjoint sweeps, where a point holds few instants.

    An entry (a bound, or a corner's ranking entry) is swept when its point
    needs no more sweeps than a forward run would take passes
    (``uncertainty.simulation.sensitivity.pass_widths``): a sweep costs about one pass.
    An entry of e_sum takes a sweep of the two seeds e1, e2 at its point and
    instant (its gradient is sign(e1) de1 + sign(e2) de2, and the steps
    towards e = 0 of its minima take the Jacobian of both); an entry of e1,
    e2, x_P or y_P takes a sweep of its own output's seed alone, unless the
    two-seed sweep of an e_sum entry at the same point and instant holds it.
    One sweep per distinct (point, instant, seeds), by ``AnalysisState.instant_sensitivities``.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    ids : ndarray (m,) of int
        The point of each entry, a row of ``points``.
    points : ndarray (n_points, n_vars)
    k : ndarray (m,) of int
        The instant of each entry.
    names : ndarray (m,) of str
        The output of each entry.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray, numpy.ndarray)
        The entries swept (a boolean mask over the m), and for those (e1, e2)
        (n, 2), d(e1, e2)/dx (n, 2, n_vars) and the gradient of the entry's
        output (n, n_vars).  The Jacobian d(e1, e2)/dx is NaN for the entries
        that took a one-seed sweep: only those of e_sum need it.
    """
    ids, k = np.asarray(ids, dtype=np.int64), np.asarray(k, dtype=np.int64)
    names = np.asarray(names)
    n_vars = len(analysis.indices)
    if len(ids) == 0:
        return np.zeros(0, dtype=bool), np.empty((0, 2)), np.empty((0, 2, n_vars)), np.empty((0, n_vars))
    # The seeds of each entry's sweep: BOTH_ERRORS (e1 and e2), or the raw output row of its output.
    seeds = np.array([BOTH_ERRORS if name == "e_sum" else RAW_ROWS[name] for name in names], dtype=np.int64)
    with_errors = np.unique(np.column_stack([ids, k])[seeds == BOTH_ERRORS], axis=0)
    if len(with_errors):
        # e1 and e2 entries at a point and instant an e_sum entry's two-seed sweep covers take that sweep.
        covered = (seeds < 2) & _rows_in(np.column_stack([ids, k]), with_errors)
        seeds = np.where(covered, BOTH_ERRORS, seeds)
    sweeps, sweep = np.unique(np.column_stack([ids, k, seeds]), axis=0, return_inverse=True)
    sweep = sweep.ravel()
    per_point = np.bincount(sweeps[:, 0], minlength=len(points))
    swept = per_point[ids] <= SWEEPS_PER_PASS * len(pass_widths(n_vars))
    if not np.any(swept):
        return swept, np.empty((0, 2)), np.empty((0, 2, n_vars)), np.empty((0, n_vars))
    needed = np.unique(sweep[swept])
    y = np.empty((len(needed), 6))
    jacobians = np.full((len(needed), 2, n_vars), np.nan)
    single = np.full((len(needed), n_vars), np.nan)
    both = sweeps[needed, 2] == BOTH_ERRORS
    runs = np.asarray(points)[sweeps[needed, 0]]
    if np.any(both):
        y[both], jacobians[both] = analysis.instant_sensitivities(runs[both], sweeps[needed[both], 1])
    if np.any(~both):
        y[~both], gradient = analysis.instant_sensitivities(runs[~both], sweeps[needed[~both], 1],
                                                         rows=sweeps[needed[~both], 2])
        single[~both] = gradient[:, 0]
    at = np.searchsorted(needed, sweep[swept])
    e, de = y[at, 0:2], jacobians[at]
    sensitivities = np.full((len(at), 6, n_vars), np.nan)
    sensitivities[:, 0:2] = de
    alone = ~both[at]
    sensitivities[np.flatnonzero(alone), seeds[swept][alone]] = single[at[alone]]
    return swept, e, de, output_gradients(names[swept], e, sensitivities)


def _rows_in(rows, table):
    """(n,) bool: which rows of ``rows`` (n, 2) of non-negative int appear among those of ``table`` (m, 2)."""
    span = max(rows[:, 1].max(), table[:, 1].max()) + 1
    return np.isin(rows[:, 0] * span + rows[:, 1], table[:, 0] * span + table[:, 1])


def _forward_sensitivities(analysis, o, a, side, k, chunk):
    """``incumbent_sensitivities`` by forward-sensitivity runs of every distinct incumbent."""
    envelope = analysis.envelope
    unique, inverse = np.unique(envelope.arguments[o, a, k, side], axis=0, return_inverse=True)
    inverse = inverse.ravel()
    names = np.asarray(analysis.outputs)[o]
    horizon = np.zeros(len(unique), dtype=np.int64)
    np.maximum.at(horizon, inverse, k)
    order = np.argsort(horizon, kind="stable")  # batches of similar horizons
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    unique, horizon, inverse = unique[order], horizon[order], rank[inverse]
    size = min(chunk, points_per_batch(len(analysis.indices), envelope.bounds.shape[2]))
    starts = range(0, len(unique), size)
    runs = analysis.sensitivity_batches((unique[s:s + size] for s in starts),
                                     horizons=(horizon[s:s + size] for s in starts))
    for start, (_, y, dy) in zip(starts, runs):
        served = (inverse >= start) & (inverse < start + size)
        i, kc = inverse[served] - start, k[served]
        e, de = y[i, kc, 0:2], dy[i, kc, 0:2, :]
        yield served, e, de, output_gradients(names[served], e, dy[i, kc])


def first_order_gains(points, gradients, box, direction):
    """Gain a first-order move inside the box could still make, for many bounds at once.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
        Incumbents and the gradients of their objectives there.
    box : ndarray (n_vars, 2), or (n, n_vars, 2): one box per bound
    direction : float or ndarray (n,)
        1 for a maximum, -1 for a minimum.

    Returns
    -------
    numpy.ndarray (n,)
        sum_i max(g_i, 0) (room up) + max(-g_i, 0) (room down), g = direction * gradient:
        zero exactly where the first-order (KKT) conditions of the box problem hold.
    """
    g = np.asarray(direction)[..., None] * gradients
    lower, upper = box[..., 0], box[..., 1]
    width = upper - lower
    tol = 1e-12 * np.maximum(np.abs(box).max(axis=-1), 1.0)
    room_up = np.where(width > 0, upper - points, 0.0)
    room_down = np.where(width > 0, points - lower, 0.0)
    room_up = np.where(room_up > tol, room_up, 0.0)
    room_down = np.where(room_down > tol, room_down, 0.0)
    return np.sum(np.maximum(g, 0.0) * room_up + np.maximum(-g, 0.0) * room_down, axis=-1)


class BoundCertifier:
    """First-order optimality of every bound's incumbent, from exact sensitivities.

    ``gains[o, a, side, k]`` is the first-order gain still available to the
    bound (output o, level a, lower/upper side, instant k), relative to the
    output's envelope peak; a bound is certified when it is at most
    ``CERTIFY_TOLERANCE``.  A minimum of e_sum whose incumbent has e_i = 0
    sits on a kink; it is never certified by this test (the polish decides).

    For the refinement it also keeps, per bound, the errors (e1, e2) at its
    incumbent, their Jacobian and the gradient of the bound's objective there
    (``errors``, ``error_jacobians``, ``gradients``): a few numbers per bound
    instead of whole sensitivity trajectories.  The Jacobian serves the steps
    towards e = 0 of the minima of e_sum; bounds of other outputs whose
    gradients came from one-seed adjoint sweeps hold NaN there.
    """

    def __init__(self, analysis, boxes, levels):
        self.analysis = analysis
        self.boxes = boxes
        self.levels = levels
        envelope = analysis.envelope
        self.scale = envelope.peak_widths()
        n_out, _, n_t, _ = envelope.bounds.shape
        n_vars = len(analysis.indices)
        self.gains = np.zeros((n_out, len(boxes), 2, n_t))
        self.errors = np.zeros(self.gains.shape + (2,))
        self.error_jacobians = np.zeros(self.gains.shape + (2, n_vars))
        self.gradients = np.zeros(self.gains.shape + (n_vars,))

    def refresh(self, mask=None, known=None):
        """Recompute the gains of the bounds in ``mask`` (o, a, side, k), or of all.

        From the incumbents' sensitivities (``incumbent_sensitivities``).

        Parameters
        ----------
        mask : ndarray of bool, shaped like ``gains``, optional
        known : callable, optional
            ``known(o, a, side, k, points)`` returns, for bounds whose incumbents'
            sensitivities were computed before (at the same points and instants,
            so the same numbers), ``(covered, e, de, gradient)`` as
            ``uncertainty.search.edge_ranking.VertexRanking.sensitivities_at`` does;
            only the other bounds' incumbents are run.
        """
        envelope = self.analysis.envelope
        if mask is None:
            mask = np.zeros(self.gains.shape, dtype=bool)
            mask[:, self.levels] = True
        names = self.analysis.outputs
        if "e_sum" in names:
            # A minimum of |e1| + |e2| at most the tolerance is certified by its value alone.
            o = names.index("e_sum")
            value = envelope.bounds[o, :, :, 0] / self.scale[o]
            settled = mask[o, :, 0] & (value <= CERTIFY_TOLERANCE)
            self.gains[o, :, 0][settled] = value[settled]
            mask = mask.copy()
            mask[o, :, 0] &= ~settled
        selected = np.argwhere(mask)
        if selected.size == 0:
            return
        o, a, side, k = selected.T
        points = envelope.arguments[o, a, k, side]
        if known is not None:
            covered, e, de, gradient = known(o, a, side, k, points)
            self._take(o[covered], a[covered], side[covered], k[covered], points[covered], e, de, gradient)
            o, a, side, k, points = o[~covered], a[~covered], side[~covered], k[~covered], points[~covered]
        for chunk, e, de, gradient in incumbent_sensitivities(self.analysis, o, a, side, k):
            self._take(o[chunk], a[chunk], side[chunk], k[chunk], points[chunk], e, de, gradient)

    def _take(self, o, a, side, k, points, e, de, gradient):
        """Keep the errors, their Jacobian and the objective's gradient at the bounds' incumbents; set their gains."""
        where = (o, a, side, k)
        self.errors[where], self.error_jacobians[where], self.gradients[where] = e, de, gradient
        direction = np.where(side == 1, 1.0, -1.0)
        gains = first_order_gains(points, gradient, self.boxes[a], direction) / self.scale[o]
        minimum_of_sum = (np.asarray(self.analysis.outputs)[o] == "e_sum") & (direction < 0)
        # |e1| + |e2| >= 0: a minimum cannot fall by more than its value.
        value = np.abs(e).sum(axis=1) / self.scale[o]
        gains = np.where(minimum_of_sum, np.minimum(gains, value), gains)
        kink = minimum_of_sum & np.any(np.abs(e) < 1e-14, axis=1) & np.any(np.abs(de).sum(axis=2) > 0, axis=1)
        self.gains[where] = np.where(kink, np.inf, gains)

