"""Corners and the edges that matter, for many uncertain parameters.

Most bounds of these responses sit on corners of the alpha-cut box, and most
of the others on its edges: next to the switching surfaces of the velocity
reversals the supremum is the value reached as the parameters tend to the
surface, on an edge that the surface cuts.  A box of n parameters has 2^n
corners and n 2^(n-1) edges, so past a few parameters neither can be searched
whole.  This module searches the ones the exact gradients point to:

1. Corners (``VertexRanking``): all of them up to ``MAX_ENUMERATED_VARIABLES``
   parameters; beyond, a corner ascent: the corner the gradient at the nominal
   point points to (x_i at the upper end where the objective grows with x_i),
   for every bound, then, round by round, the corner the gradient at each
   bound's best corner points to, until no bound's best corner changes.  For
   every bound (output, level, instant, side) the ``TOP_VERTICES`` best corners
   simulated are kept.
2. Ranked edges: at each of those corners c the exact gradient g of the
   bound's objective gives, along each of the n edges leaving c, the
   first-order change towards the edge's other end, g_i (x'_i - c_i).  At a
   corner that is a first-order optimum (a KKT point of the box problem) every
   change is <= 0, and to first order no edge can improve the bound.  An edge
   along which the change is positive, from a corner whose value plus
   ``REACH`` times that change comes within reach of the bound, is searched:
   ``EDGE_POINTS`` points, then the segment bisection of ``uncertainty.search.lines``,
   which follows a jump down to the switching surface.

What is proven and what is not: every bound is a value actually simulated (an
inner bound), and the certification afterwards checks first-order optimality
at each incumbent.  The first-order test at the corners is exact for the
linear model of the objective at each corner: edges not searched are those on
which that model cannot beat the bound by more than the tolerance.  That a
switching surface (a jump, which no gradient sees) is cut only by edges leaving
the best corners along a coordinate that the gradient says rises is a
heuristic: on the paper preset, where every edge is searched, the edge holding
each supremum beyond the best corner (by more than 1e-4 of the peak, alpha = 0)
starts at the best corner for 1,312 of 1,366 such bounds and at the second to
fifth best for the others.
"""

import numpy as np

from uncertainty.search.certify import swept_sensitivities
from uncertainty.search.envelope import output_gradients
from uncertainty.search.lines import refine_segments, segment_lattice
from uncertainty.search.seeds import corners
from uncertainty.simulation.sensitivity import points_per_batch

#: Up to this many uncertain parameters every corner of every box is simulated.
MAX_ENUMERATED_VARIABLES = 12
#: Best corners kept per bound, whose edges are ranked.
TOP_VERTICES = 2
#: Rounds of the corner ascent (beyond ``MAX_ENUMERATED_VARIABLES``).
ASCENT_ROUNDS = 6
#: Points of the first lattice on a ranked edge, ends included.
EDGE_POINTS = 5
#: An edge is searched when its first-order change exceeds this fraction of the output's peak width ...
EDGE_GAIN_TOLERANCE = 1e-4
#: ... and the corner's value plus this many times that change reaches the bound (the growth
#: towards a switching surface is steeper than the gradient at the corner says).
REACH = 4.0
#: The segment bisection on ranked edges (``uncertainty.search.lines.refine_segments``): its linearity
#: tolerance, and how far from a bound an interval counts as within reach (``reach`` times its
#: midpoint deviation, at most ``max_reach`` of the peak width).  Looser than on the few edges of a
#: small box: the ranked edges are many, and the later stages refine what they find.
LINEARITY_TOLERANCE = 3e-4
SEGMENT_REACH = 2.0
SEGMENT_MAX_REACH = 1e-2
#: Intervals shorter than this fraction of their edge follow the jump they hold, as a bisection
#: (``follow_below``).
FOLLOW_BELOW = 2.0 ** -6
#: An edge hop (``edge_hops``) is made where the first-order change of its flips is at most this
#: fraction of the output's peak width: beyond, the gradient at the incumbent describes the steep
#: growth towards the switching surface next to it, not the parallel edge (on the 12-parameter
#: benchmark, a hop bettered 6 of 373 such bounds by more than 1e-4 of the peak, 28 of 71 below).
HOP_MAX_PROMISE = 1e-2
#: Simulations per batch.
CHUNK = 256
#: Edges per call of the segment bisection (memory: about EDGE_POINTS x 0.04 MB each).
EDGE_CHUNK = 256


class VertexRanking:
    """The ``top`` best corners simulated so far for every bound, per level.

    Attributes
    ----------
    objective : ndarray (n_outputs, n_alpha, n_instants, 2, top)
        Objective values, best first: the output for an upper bound, minus it for a lower one.
    ids : ndarray of int, same shape
        Their corner ids (-1: none yet), rows of ``points``.
    points : list of ndarray (n_vars,)
    level : list of int
        The level whose box each corner is a corner of.
    kept : list of ndarray (n_instants,)
        Per corner, its values of the output ``keep_output`` (when given), e.g.
        e_sum for the starting points of the zero-error search.
    """

    def __init__(self, n_outputs, n_levels, n_instants, top=TOP_VERTICES, keep_output=None):
        shape = (n_outputs, n_levels, n_instants, 2, top)
        self.objective = np.full(shape, -np.inf)
        self.ids = np.full(shape, -1, dtype=np.int64)
        self.points = []
        self.level = []
        self.keep_output = keep_output
        #: Per corner, its values of output ``keep_output`` at every instant (single precision), if asked.
        self.kept = []
        #: Per entry, once computed (``store_gradients``): the gradient of its objective's output at its
        #: corner, then e1, e2 and their gradients there, packed (n_vars + 2 + 2 n_vars).
        self._stored = None
        self.has_gradient = np.zeros(shape, dtype=bool)
        self._known = {}
        #: The edges searched, {level: (starts, ends)} (``search_corners_and_edges``, ``edge_hops``).
        self.searched_edges = {}

    @property
    def gradients(self):
        """Per entry, the gradient of its objective's output at its corner (where ``has_gradient``), or None."""
        return None if self._stored is None else self._stored[..., :self._n_vars]

    def store_gradients(self, entries, gradients, errors, error_jacobians):
        """Keep the sensitivities of the entries (m, 5): (output, level, instant, side, slot).

        ``gradients`` (m, n_vars) of the entries' outputs, ``errors`` (m, 2) and
        ``error_jacobians`` (m, 2, n_vars): e1, e2 and their gradients, at the
        entries' corners and instants (for ``sensitivities_at``).
        """
        m, n_vars = gradients.shape
        if self._stored is None:
            self._n_vars = n_vars
            self._stored = np.zeros(self.ids.shape + (3 * n_vars + 2,))
        where = tuple(entries.T)
        self._stored[where + (slice(0, n_vars),)] = gradients
        self._stored[where + (slice(n_vars, n_vars + 2),)] = errors
        self._stored[where + (slice(n_vars + 2, None),)] = np.asarray(error_jacobians).reshape(m, 2 * n_vars)
        self.has_gradient[where] = True

    def sensitivities_at(self, o, a, side, k, points):
        """The stored sensitivities of bounds whose incumbent is a corner holding their entry.

        Parameters
        ----------
        o, a, side, k : ndarray (m,) of int
            The bounds: output, level, lower (0) or upper (1), instant.
        points : ndarray (m, n_vars)
            Their incumbents.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray, numpy.ndarray, numpy.ndarray)
            ``covered`` (m,) bool: the incumbent is a corner of level a whose
            entry for the bound holds its sensitivities; and for the covered bounds
            (e1, e2) (c, 2), their gradients (c, 2, n_vars) and the gradient
            of the bound's output (c, n_vars), as the corner's sensitivity run gave them.
        """
        n_vars = np.shape(points)[1]
        covered = np.zeros(len(o), dtype=bool)
        if self._stored is None or len(o) == 0:
            return covered, np.empty((0, 2)), np.empty((0, 2, n_vars)), np.empty((0, n_vars))
        keys, inverse = np.unique(np.column_stack([a, points]), axis=0, return_inverse=True)
        corner = np.array([self._known.get((int(key[0]), np.ascontiguousarray(key[1:]).tobytes()), -1)
                           for key in keys], dtype=np.int64)[inverse.ravel()]
        holds = (self.ids[o, a, k, side] == corner[:, None]) & self.has_gradient[o, a, k, side] & (corner[:, None] >= 0)
        covered = holds.any(axis=1)
        slot = np.argmax(holds, axis=1)[covered]
        stored = self._stored[o[covered], a[covered], k[covered], side[covered], slot]
        return (covered, stored[:, n_vars:n_vars + 2], stored[:, n_vars + 2:].reshape(-1, 2, n_vars),
                stored[:, :n_vars])

    def known(self, a, point):
        """Whether ``point`` has been added as a corner of level ``a``."""
        return (a, np.asarray(point, dtype=float).tobytes()) in self._known

    def add(self, a, points, values):
        """Take corners of level ``a`` (n, n_vars) and their outputs (n, n_outputs, n_instants)."""
        ids = []
        for point, point_values in zip(points, values):
            key = (a, np.asarray(point, dtype=float).tobytes())
            if key not in self._known:
                self._known[key] = len(self.points)
                self.points.append(np.array(point, dtype=float))
                self.level.append(a)
                if self.keep_output is not None:
                    self.kept.append(point_values[self.keep_output].astype(np.float32))
            ids.append(self._known[key])
        ids = np.asarray(ids)
        top = self.objective.shape[-1]
        for side, sign in ((0, -1.0), (1, 1.0)):
            batch = sign * np.asarray(values, dtype=float)  # (n, n_outputs, n_instants)
            # A corner added again must not take two places.
            for slot in range(top):
                batch = np.where(ids[:, None, None] == self.ids[None, :, a, :, side, slot], -np.inf, batch)
            # The batch's own best ``top`` per bound, best first and the earliest of equals first (as a
            # stable sort of the whole batch would give them), then merged with the ones kept.
            best_ids, best_values = [], []
            for _ in range(min(top, len(ids))):
                which = np.argmax(batch, axis=0)
                best_values.append(np.take_along_axis(batch, which[None], axis=0)[0])
                best_ids.append(ids[which])
                np.put_along_axis(batch, which[None], -np.inf, axis=0)
            candidates = np.concatenate([self.objective[:, a, :, side], np.stack(best_values, axis=-1)], axis=-1)
            candidate_ids = np.concatenate([self.ids[:, a, :, side], np.stack(best_ids, axis=-1)], axis=-1)
            order = np.argsort(-candidates, axis=-1, kind="stable")[..., :top]
            self.objective[:, a, :, side] = np.take_along_axis(candidates, order, axis=-1)
            self.ids[:, a, :, side] = np.where(np.isfinite(self.objective[:, a, :, side]),
                                               np.take_along_axis(candidate_ids, order, axis=-1), -1)
            # The gradients move with their corners; new corners have none yet.
            n_new = candidates.shape[-1] - top
            has = np.concatenate([self.has_gradient[:, a, :, side], np.zeros(candidates.shape[:-1] + (n_new,),
                                                                             dtype=bool)], axis=-1)
            self.has_gradient[:, a, :, side] = np.take_along_axis(has, order, axis=-1)
            if self._stored is not None:
                old = self._stored[:, a, :, side]
                padded = np.concatenate([old, np.zeros(old.shape[:-2] + (n_new, old.shape[-1]), dtype=old.dtype)],
                                        axis=-2)
                self._stored[:, a, :, side] = np.take_along_axis(padded, order[..., None], axis=-2)


def _add_corners(analysis, ranking, a, points):
    """Simulate the corners of level a in ``points`` not known yet and rank them; returns how many."""
    points = np.unique(np.asarray(points, dtype=float), axis=0)
    fresh = np.array([point for point in points if not ranking.known(a, point)])
    if len(fresh) == 0:
        return 0
    starts = range(0, len(fresh), CHUNK)
    for batch, values, _ in analysis.simulate_batches(fresh[s:s + CHUNK] for s in starts):
        ranking.add(a, batch, values)
    return len(fresh)


def _objective_gradients(analysis, y, dy, rows_of_bounds, instants):
    """Gradients (m, n_vars) of the bounds' outputs at their instants from one batch's sensitivities.

    ``rows_of_bounds`` are (point row in the batch, output index) pairs.
    """
    point, output = rows_of_bounds
    return output_gradients(np.asarray(analysis.outputs)[output], y[point, instants, 0:2], dy[point, instants])


def _store_entries(analysis, ranking, entries, vertex, chunk, y, dy):
    """Store, for the entries (m, 5) held by corners ``vertex`` of a batch ``chunk``, their sensitivities there.

    Returns the gradients (m, n_vars) of the entries' outputs.
    """
    point, k = np.searchsorted(chunk, vertex), entries[:, 2]
    gradient = _objective_gradients(analysis, y, dy, (point, entries[:, 0]), k)
    ranking.store_gradients(entries, gradient, y[point, k, 0:2], dy[point, k, 0:2])
    return gradient


def _entry_gradients(analysis, ranking, entries, vertex):
    """Compute and store the sensitivities of ranking entries (m, 5) at their corners ``vertex`` (m,).

    By adjoint sweeps where the analysis takes them and a corner holds few
    instants (``uncertainty.search.certify.swept_sensitivities``), the others by
    forward-sensitivity runs of each corner, each only as far as the last
    instant of its entries (``_chunks_by_horizon``).

    Returns
    -------
    (numpy.ndarray, int)
        The gradients (m, n_vars) of the entries' outputs, and the sensitivity runs made.
    """
    n_vars, n_instants = len(analysis.indices), analysis.envelope.bounds.shape[2]
    gradient = np.empty((len(entries), n_vars))
    forward = np.ones(len(entries), dtype=bool)
    n_runs = 0
    if analysis.adjoint and len(entries):
        before = analysis.n_sensitivity_runs
        swept, e, de, swept_gradient = swept_sensitivities(analysis, vertex, np.asarray(ranking.points), entries[:, 2],
                                                           np.asarray(analysis.outputs)[entries[:, 0]])
        ranking.store_gradients(entries[swept], swept_gradient, e, de)
        gradient[swept], forward = swept_gradient, ~swept
        n_runs += analysis.n_sensitivity_runs - before
    chunks, horizons = _chunks_by_horizon(vertex[forward], entries[forward, 2], points_per_batch(n_vars, n_instants))
    runs = analysis.sensitivity_batches((np.array([ranking.points[v] for v in chunk]) for chunk in chunks),
                                     horizons=horizons)
    for chunk, (_, y, dy) in zip(chunks, runs):
        n_runs += len(chunk)
        mine = forward & np.isin(vertex, chunk)
        gradient[mine] = _store_entries(analysis, ranking, entries[mine], vertex[mine], chunk, y, dy)
    return gradient, n_runs


def _bounds_at(ranking, slots, vertex_ids):
    """Entries (o, a, k, side, slot) of the ranking whose corner is one of ``vertex_ids``, and which one."""
    selected = ranking.ids[..., :slots]
    where = np.isin(selected, vertex_ids)
    entries = np.argwhere(where)
    return entries, selected[where]


def _chunks_by_horizon(ids, instants, size):
    """Corner ids in chunks of at most ``size`` for sensitivity runs, each run only as far as it is needed.

    ``ids`` and ``instants`` pair every entry that needs a corner's gradient with
    its instant.  A corner's run goes to the last instant of its entries (its
    outputs up to there equal those of its whole run, simulated before): the
    corners are chunked in the order of those horizons, each chunk sorted by id.

    Returns
    -------
    (list of ndarray, list of ndarray)
        The chunks of distinct ids and, beside each, the horizon of every id in it.
    """
    vertices, inverse = np.unique(ids, return_inverse=True)
    horizon = np.zeros(len(vertices), dtype=np.int64)
    np.maximum.at(horizon, inverse.ravel(), instants)
    order = np.argsort(horizon, kind="stable")
    chunks, horizons = [], []
    for s in range(0, len(order), size):
        part = np.sort(order[s:s + size])  # the vertices are sorted, so each chunk is
        chunks.append(vertices[part])
        horizons.append(horizon[part])
    return chunks, horizons


def _corner_ascent(analysis, ranking, boxes, levels, lower_outputs, progress):
    """Sign corners of the nominal gradient, then of each bound's best corner, until none changes.

    Returns the simulations and sensitivity runs of the ascent.
    """
    n_vars = len(analysis.indices)
    nominal = np.asarray(analysis.scenario.robot, dtype=float)[analysis.indices]
    [(y0, dy0)] = [(y, dy) for _, y, dy in analysis.sensitivity_batches([nominal[None]])]
    n_instants = y0.shape[1]
    n_outputs = len(analysis.outputs)
    simulated, sensitivity_runs = 0, 1
    instants = np.arange(n_instants)
    for a in levels:
        box = boxes[a]
        proposals = []
        for o in range(n_outputs):
            rows = (np.zeros(n_instants, dtype=int), np.full(n_instants, o))
            gradient = _objective_gradients(analysis, y0, dy0, rows, instants)  # (n_t, n_vars)
            for side, sign in ((0, -1.0), (1, 1.0)):
                if side == 0 and not lower_outputs[o]:
                    continue
                proposals.append(np.where(sign * gradient > 0, box[:, 1], box[:, 0]))
        simulated += _add_corners(analysis, ranking, a, np.vstack(proposals))
    ascended = set()
    for round_ in range(1, ASCENT_ROUNDS + 1):
        best = np.unique(ranking.ids[..., 0][ranking.ids[..., 0] >= 0])
        best = np.array([v for v in best if v not in ascended], dtype=np.int64)
        if best.size == 0:
            break
        ascended |= set(best.tolist())
        proposals = {a: [] for a in levels}
        # Every entry these corners hold keeps its gradient (for the ranked edges); the best ones ascend.
        entries, vertex = _bounds_at(ranking, ranking.ids.shape[-1], best)
        keep = (entries[:, 3] == 1) | lower_outputs[entries[:, 0]]
        entries, vertex = entries[keep], vertex[keep]
        gradient, runs = _entry_gradients(analysis, ranking, entries, vertex)
        sensitivity_runs += runs
        best_slot = entries[:, 4] == 0
        entries, vertex, gradient = entries[best_slot], vertex[best_slot], gradient[best_slot]
        o, a_, side = entries[:, 0], entries[:, 1], entries[:, 3]
        sign = np.where(side == 1, 1.0, -1.0)[:, None]
        for a in levels:
            mine = a_ == a
            box = boxes[a]
            current = np.array([ranking.points[v] for v in vertex[mine]]).reshape(-1, n_vars)
            g = sign[mine] * gradient[mine]
            proposals[a].append(np.where(g > 0, box[:, 1], np.where(g < 0, box[:, 0], current)))
        added = sum(_add_corners(analysis, ranking, a, np.vstack(proposals[a])) for a in levels if proposals[a])
        simulated += added
        if progress is not None:
            progress("corner ascent", round_, ASCENT_ROUNDS)
        if added == 0:
            break
    if progress is not None:
        progress("corner ascent", 1, 1)
    return simulated, sensitivity_runs


def _ranked_edges(analysis, ranking, boxes, levels, lower_outputs):
    """The edges worth searching (``REACH`` and ``EDGE_GAIN_TOLERANCE``) at every bound's best corners.

    Returns
    -------
    (dict, int)
        {level: (starts, ends)} of distinct edges, and the sensitivity runs made.
    """
    envelope = analysis.envelope
    scale = envelope.peak_widths()
    n_vars = len(analysis.indices)
    served = ranking.ids >= 0
    served[~lower_outputs, :, :, 0] = False  # lower bounds not searched here
    missing = served & ~ranking.has_gradient
    _, n_runs = _entry_gradients(analysis, ranking, np.argwhere(missing), ranking.ids[missing])
    edges = {a: [] for a in levels}
    entries = np.argwhere(served)
    if len(entries):
        o, a_, k, side, slot = entries.T
        vertex = ranking.ids[served]
        gradient = ranking.gradients[served]
        sign = np.where(side == 1, 1.0, -1.0)
        value = ranking.objective[served]
        incumbent = sign * envelope.bounds[o, a_, k, side]
        for a in levels:
            mine = np.flatnonzero(a_ == a)
            if mine.size == 0:
                continue
            box = boxes[a]
            corner = np.array([ranking.points[v] for v in vertex[mine]])
            other = np.where(corner == box[:, 0], box[:, 1], box[:, 0])
            change = sign[mine, None] * gradient[mine] * (other - corner)  # first order, per edge
            reach = value[mine, None] + REACH * change >= incumbent[mine, None]
            selected = (change > EDGE_GAIN_TOLERANCE * scale[o[mine], None]) & reach
            bound, free = np.nonzero(selected)
            if bound.size:
                start = corner[bound].copy()
                start[np.arange(len(bound)), free] = box[free, 0]
                end = start.copy()
                end[np.arange(len(bound)), free] = box[free, 1]
                edges[a].append(np.hstack([start, end]))
    distinct = {}
    for a in levels:
        if edges[a]:
            pairs = np.unique(np.vstack(edges[a]), axis=0)
            distinct[a] = (pairs[:, :n_vars], pairs[:, n_vars:])
    return distinct, n_runs


def _search_edges(analysis, edges, base, lower_outputs, progress, keep_output=None):
    """Lattice of ``EDGE_POINTS`` on every edge, then the segment bisection, in chunks of ``EDGE_CHUNK`` edges.

    The bisection works on deviations from ``base`` (n_outputs, n_t), the
    outputs of a point of the box (``uncertainty.search.lines.refine_segments``).
    Returns the simulations, the intervals left open at the floor, and the
    lattice's points with their values of output ``keep_output`` (or None).
    """
    simulations = at_floor = 0
    kept_points, kept_values = [], []
    pieces = [(starts[s:s + EDGE_CHUNK], ends[s:s + EDGE_CHUNK])
              for starts, ends in edges.values() for s in range(0, len(starts), EDGE_CHUNK)]
    n_outputs, n_instants = analysis.envelope.bounds.shape[0], analysis.envelope.bounds.shape[2]
    for number, (starts, ends) in enumerate(pieces, start=1):
        lattice = segment_lattice(starts, ends, EDGE_POINTS)
        flat = lattice.reshape(-1, lattice.shape[2])
        values = np.empty((len(flat), n_outputs, n_instants), dtype=np.float32)
        batches = range(0, len(flat), CHUNK)
        for s, (_, batch_values, _) in zip(batches, analysis.simulate_batches(flat[s:s + CHUNK] for s in batches)):
            values[s:s + len(batch_values)] = batch_values - base
        simulations += len(flat)
        if keep_output is not None:
            kept_points.append(flat)
            kept_values.append(values[:, keep_output] + base[keep_output])
        found = refine_segments(analysis, lattice, values.reshape(lattice.shape[:2] + values.shape[1:]), base,
                                tolerance=LINEARITY_TOLERANCE, lower_outputs=lower_outputs,
                                follow_below=FOLLOW_BELOW, reach=SEGMENT_REACH, max_reach=SEGMENT_MAX_REACH)
        simulations += found["simulations"]
        at_floor += found["at_floor"]
        if progress is not None:
            progress("ranked edges", number, len(pieces))
    if keep_output is None or not kept_points:
        return simulations, at_floor, None, None
    return simulations, at_floor, np.vstack(kept_points), np.vstack(kept_values)


def edge_hops(analysis, certifier, boxes, levels, base, lower_outputs, tolerance, searched=None, progress=None):
    """Search, for every uncertified bound whose incumbent lies on an edge, the parallel edge the gradient points to.

    An incumbent on an edge (one coordinate inside its interval, every other at
    an end) is typically the value reached at a switching surface that the edge
    cuts.  Where the gradient there says the objective still rises towards the
    other end of some of the fixed coordinates (a first-order change above
    ``EDGE_GAIN_TOLERANCE`` of the output's peak width), the supremum lies
    where the surface cuts the edge with those coordinates at their other ends:
    that edge (along the same free coordinate) is searched like the ranked ones
    (``_search_edges``), unless it is one of ``searched`` ({level: (starts,
    ends)}, e.g. ``VertexRanking.searched_edges``; the edges searched here are
    added to it).  The bounds it betters are certified again.

    Returns
    -------
    dict
        ``edge_hops`` (edges searched) and ``edge_hop_simulations``.
    """
    envelope = analysis.envelope
    open_bounds = certifier.gains > tolerance
    open_bounds[:, [a for a in range(len(boxes)) if a not in levels]] = False
    open_bounds[~np.asarray(lower_outputs), :, 0] = False
    o, a, side, k = np.nonzero(open_bounds)
    if o.size == 0:
        return {"edge_hops": 0, "edge_hop_simulations": 0}
    points = envelope.arguments[o, a, k, side]
    lower, upper = boxes[a][..., 0], boxes[a][..., 1]
    width = upper - lower
    slack = 1e-12 * np.maximum(np.abs(boxes[a]).max(axis=-1), 1.0)
    at_lower, at_upper = points - lower <= slack, upper - points <= slack
    inside = ~(at_lower | at_upper) & (width > 0)
    on_edge = inside.sum(axis=1) == 1
    other = np.where(at_lower, upper, lower)
    direction = np.where(side == 1, 1.0, -1.0)[:, None]
    change = direction * certifier.gradients[o, a, side, k] * (other - points)
    flip = (change > EDGE_GAIN_TOLERANCE * certifier.scale[o][:, None]) & ~inside & (width > 0)
    promise = np.where(flip, change, 0.0).sum(axis=1) / certifier.scale[o]
    hop = on_edge & flip.any(axis=1) & (promise <= HOP_MAX_PROMISE)
    edges = {}
    for level in levels:
        mine = np.flatnonzero(hop & (a == level))
        if mine.size == 0:
            continue
        start = np.where(flip[mine], other[mine], points[mine])
        free = np.argmax(inside[mine], axis=1)
        rows = np.arange(len(mine))
        end = start.copy()
        start[rows, free], end[rows, free] = boxes[level][free, 0], boxes[level][free, 1]
        pairs = np.unique(np.hstack([start, end]), axis=0)
        if searched is not None and level in searched:
            done = {row.tobytes() for row in np.hstack(searched[level])}
            pairs = pairs[[row.tobytes() not in done for row in pairs]]
        if len(pairs):
            edges[level] = (pairs[:, :start.shape[1]], pairs[:, start.shape[1]:])
    if not edges:
        return {"edge_hops": 0, "edge_hop_simulations": 0}
    if searched is not None:
        for level, (starts, ends) in edges.items():
            known = searched.get(level, (np.empty((0, starts.shape[1])),) * 2)
            searched[level] = (np.vstack([known[0], starts]), np.vstack([known[1], ends]))
    before = envelope.bounds.copy()
    simulations, _, _, _ = _search_edges(analysis, edges, base, lower_outputs, progress)
    changed = (envelope.bounds != before).transpose(0, 1, 3, 2)
    certifier.refresh(changed)
    return {"edge_hops": int(sum(len(starts) for starts, _ in edges.values())), "edge_hop_simulations": simulations}


def search_corners_and_edges(analysis, boxes, levels, base, lower_outputs, progress=None):
    """Corners (all, or by the corner ascent) and the ranked edges of every non-degenerate box.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    boxes : ndarray (n_alpha, n_vars, 2)
    levels : sequence of int
        The non-degenerate levels.
    base : ndarray (n_outputs, n_t)
        The outputs of a point of the box (the nominal one): the edges' segment
        search works on deviations from them.
    lower_outputs : ndarray of bool (n_outputs,)
        Outputs whose lower bounds are searched (the minima of e_sum have a search of their own).
    progress : callable, optional

    Returns
    -------
    (dict, numpy.ndarray, numpy.ndarray, VertexRanking)
        Counts (``corners``, ``corner_simulations``, ``ascent_sensitivity_runs``,
        ``ranked_edges``, ``edge_simulations``, ``edge_sensitivity_runs``,
        ``edge_intervals_at_floor``); the starting points of the zero-error
        search, the distinct corners among the best for a minimum of e_sum and
        the points of the edges' first lattice (None without e_sum), and their
        e_sum at every instant (single precision); the ranking, whose
        ``sensitivities_at`` spares the certification a run at every incumbent
        that is a corner whose sensitivities were computed here.
    """
    envelope = analysis.envelope
    n_vars = len(analysis.indices)
    o_sum = analysis.outputs.index("e_sum") if "e_sum" in analysis.outputs else None
    ranking = VertexRanking(envelope.bounds.shape[0], len(boxes), envelope.bounds.shape[2], top=TOP_VERTICES,
                            keep_output=o_sum)
    counts = {"corner_simulations": 0, "ascent_sensitivity_runs": 0}
    if n_vars <= MAX_ENUMERATED_VARIABLES:
        for a in levels:
            counts["corner_simulations"] += _add_corners(analysis, ranking, a, corners(boxes[a]))
        if progress is not None:
            progress("corners", 1, 1)
    else:
        counts["corner_simulations"], counts["ascent_sensitivity_runs"] = _corner_ascent(
            analysis, ranking, boxes, levels, lower_outputs, progress)
    counts["corners"] = len(ranking.points)
    edges, counts["edge_sensitivity_runs"] = _ranked_edges(analysis, ranking, boxes, levels, lower_outputs)
    ranking.searched_edges = edges
    counts["ranked_edges"] = int(sum(len(starts) for starts, _ in edges.values()))
    counts["edge_simulations"], counts["edge_intervals_at_floor"], points, values = _search_edges(
        analysis, edges, base, lower_outputs, progress, keep_output=o_sum)
    if o_sum is None:
        return counts, None, None, ranking
    # Starting points of the zero-error search: the best corners for a minimum of e_sum and the edges' lattice.
    ids = np.unique(ranking.ids[o_sum, :, :, 0][ranking.ids[o_sum, :, :, 0] >= 0])
    if ids.size == 0 and points is None:
        return counts, None, None, ranking
    starts = [np.array([ranking.points[v] for v in ids]).reshape(-1, n_vars)]
    start_values = [np.array([ranking.kept[v] for v in ids]).reshape(len(ids), envelope.bounds.shape[2])]
    if points is not None:
        starts.append(points)
        start_values.append(values)
    starts, first = np.unique(np.vstack(starts), axis=0, return_index=True)
    return counts, starts, np.vstack(start_values)[first], ranking
