"""Torque bounds at joint-velocity reversals, by continuation in time across the cliff.

A torque holds its joint's Coulomb compensation d^ tanh(v / eps) at the
measured velocity v (every law that compensates friction on measured states).
Where v comes to zero, a plant of the box may reverse a little later or not at
all, and at an instant after the others' reversal the best torque is that of the
plant that has not reversed yet: a thin sliver of the box, across which the
bound jumps by 2 d^.  The edge and DE searches find such slivers at the first
instants of a reversal, where they are wide, and lose them as they narrow.

This stage follows them in time.  A bound (torque, level, side, instant k)
whose incumbent has reversed (direction * v_j(k) < 0, with j the torque's joint
and direction +1 for a maximum) while the incumbent of the same bound at
k - 1 or k + 1 has not (direction * v_j > 0 at its own instant) is polished by
IPOPT among the plants that have not reversed at k
(``uncertainty.search.polish.BoundPolisher.polish_on_side``), from that
neighbour's incumbent.  Every polished point is simulated (every bound it
betters takes it); where it betters its own bound, the neighbouring instants'
bounds are polished from it in turn, so the continuation runs on along the
reversal until no plant of the box is left on the favourable side.
"""

import collections

import numpy as np

from uncertainty.search.polish import VELOCITY_ROWS, VELOCITY_STATES
from uncertainty.search.state import CHUNK

#: At most this many polishes on one side of a reversal per analysis (each about one IPOPT run of a few dozen
#: roll-outs up to its instant).
REVERSAL_BUDGET = 100
#: A polish that betters its bound by more than this fraction of the output's peak width passes the
#: continuation on to the neighbouring instants.
CONTINUATION_GAIN = 1e-4
#: The constraint's velocity scale (rad/s) where the Coulomb compensation is the exact sign (no smoothing velocity).
EXACT_SIGN_VELOCITY_SCALE = 1e-2


def _velocities(analysis, points):
    """The active joints' velocities (n, n_t, 2) of ``points`` (n, n_vars), simulated (and registered)."""
    starts = range(0, len(points), CHUNK)
    runs = analysis.simulate_batches_with_states(points[s:s + CHUNK] for s in starts)
    return np.concatenate([states[:, :, VELOCITY_STATES] for _, _, _, states in runs])


def _incumbent_velocities(analysis, torques, levels):
    """direction * v_j at every torque bound's incumbent: (len(torques), n_levels, 2, n_t), NaN off ``levels``.

    ``torques`` are (output index, joint) pairs; each distinct incumbent is run once.
    """
    envelope = analysis.envelope
    n_t = envelope.bounds.shape[2]
    points = np.stack([envelope.arguments[o, a, :, side] for o, _ in torques for a in levels for side in (0, 1)])
    unique, inverse = np.unique(points.reshape(-1, points.shape[-1]), axis=0, return_inverse=True)
    velocities = _velocities(analysis, unique)[inverse.ravel(), np.tile(np.arange(n_t), len(points))]
    velocities = velocities.reshape(len(torques), len(levels), 2, n_t, 2)
    signed = np.full((len(torques), envelope.bounds.shape[1], 2, n_t), np.nan)
    for i, (_, joint) in enumerate(torques):
        signed[i, levels] = velocities[i, :, :, :, joint] * np.array([-1.0, 1.0])[:, None]
    return signed


def _first_candidates(analysis, levels):
    """The (output, level, side, instant, start) to polish first, at the instants where the incumbents reverse.

    First the bounds whose incumbent has not reversed while a neighbouring
    instant's has, from their own incumbent (a feasible start); then those
    whose incumbent has reversed while a neighbouring instant's has not, from
    that neighbour's incumbent.
    """
    envelope = analysis.envelope
    torques = [(o, VELOCITY_ROWS[name] - VELOCITY_ROWS["tau1"]) for o, name in enumerate(analysis.outputs)
               if name in VELOCITY_ROWS]
    if not torques or not len(levels):
        return []
    v = _incumbent_velocities(analysis, torques, levels)
    before, after = np.full(v.shape, np.nan), np.full(v.shape, np.nan)
    before[..., 1:], after[..., :-1] = v[..., :-1], v[..., 1:]
    last_on_side = (v > 0) & ((before < 0) | (after < 0))
    first_reversed = (v < 0) & ((before > 0) | (after > 0))
    queue = []
    for i, a, side, k in np.argwhere(last_on_side):
        queue.append((torques[i][0], a, side, k, envelope.arguments[torques[i][0], a, k, side].copy()))
    for i, a, side, k in np.argwhere(first_reversed):
        o = torques[i][0]
        queue.extend((o, a, side, k, envelope.arguments[o, a, n, side].copy())
                     for n, w in ((k - 1, before), (k + 1, after)) if w[i, a, side, k] > 0)
    return queue


def continue_across_reversals(analysis, polisher, boxes, levels, budget=REVERSAL_BUDGET, progress=None):
    """Polish the torque bounds at velocity reversals on the side of the plants that have not reversed.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    polisher : callable
        Returns the analysis' ``uncertainty.search.polish.BoundPolisher`` (built for its torques) when first
        called.
    boxes : ndarray (n_levels, n_vars, 2)
    levels : sequence of int
        The non-degenerate alpha-levels.
    budget : int
        At most this many polishes.
    progress : callable, optional

    Returns
    -------
    dict
        ``reversal_polishes`` (IPOPT runs), ``improved_by_reversal_polish`` (those that bettered their own
        bound) and the mask (n_outputs, n_levels, n_t, 2) of the bounds that changed, ``changed``.
    """
    envelope = analysis.envelope
    before = envelope.bounds.copy()
    scale = envelope.peak_widths()
    velocity_scale = analysis.scenario.simulation.coulomb_smoothing or EXACT_SIGN_VELOCITY_SCALE
    queue = collections.deque(_first_candidates(analysis, levels))
    n_polished = n_improved = 0
    while queue and n_polished < budget:
        o, a, side, k, start = queue.popleft()
        direction = 1 if side == 1 else -1
        value = envelope.bounds[o, a, k, side]
        x, _status = polisher().polish_on_side(analysis.outputs[o], direction, k, boxes[a], start, scale[o],
                                               velocity_scale, start_value=value)
        n_polished += 1
        if progress is not None:
            progress("torques at reversals", n_polished, budget)
        if x is None:
            continue
        analysis.simulate(x[None])
        gain = direction * (envelope.bounds[o, a, k, side] - value) / scale[o]
        if gain > CONTINUATION_GAIN and np.array_equal(envelope.arguments[o, a, k, side], x):
            n_improved += 1
            for neighbour in (k + 1, k - 1):  # next, before any seed
                if 0 <= neighbour < envelope.bounds.shape[2]:
                    queue.appendleft((o, a, side, neighbour, x.copy()))
    if progress is not None:
        progress("torques at reversals", n_polished, n_polished)
    return {"reversal_polishes": n_polished, "improved_by_reversal_polish": n_improved,
            "changed": envelope.bounds != before}
