"""Torque bounds at joint-velocity reversals, by continuation in time along the reversal.

A torque holds its joint's Coulomb compensation d^ tanh(v / eps) at the
measured velocity v (every law that compensates friction on measured states).
Where v comes to zero, a plant of the box may reverse a little later, or not at
all, and after the others have reversed the best torque is that of a plant that
has not: a sliver of the box, across which the bound jumps by up to 2 d^, and
which narrows instant by instant (on the pick-and-place example under computed
torque, 5e-4 of d1's range at 0.065 s).  The edge and DE searches find the
sliver at a reversal's first instants, where it is wide, and lose it as it
narrows.

This stage polishes such bounds among the plants on the favourable side
(direction * v_j >= 0 at the instant, j the torque's joint, direction +1 for a
maximum; ``uncertainty.search.polish.BoundPolisher.polish_on_side``), from
their own incumbents: every bound whose incumbent has not reversed while a
neighbouring instant's incumbent has; every bound on the compensation's slope
(its incumbent on the side by less than ``SLOPE_VELOCITIES`` velocity scales)
that its incumbent with one coordinate moved to the other end of the box
betters (``_flip``: on the slope a bound may have optima at both ends of an
interval), and the other slope bounds at a stride.  The bounds last on their
side are polished, as well, from the points furthest on the side along the
ridge of the joint's velocity (``_ridge_seeds``: the side may fall apart into
pieces of which the earlier stages found one).  Every polished point is
simulated (every bound it betters takes it).  Where it betters its own bound by
more than ``CONTINUATION_GAIN``, the next instant's bound (and, from a first
polish, the previous one's) is polished from the incumbent it left, in turn:
the continuation runs along the reversal until the side is empty or nothing
improves.
"""

import collections

import numpy as np
from scipy.stats import qmc

from uncertainty.search.polish import VELOCITY_ROWS, VELOCITY_STATES
from uncertainty.search.state import CHUNK

#: At most this many polishes on one side of a reversal per analysis (each a few dozen roll-outs up to its instant).
REVERSAL_BUDGET = 400
#: A polish that betters its bound by more than this fraction of the output's peak width passes the
#: continuation on to the neighbouring instants.
CONTINUATION_GAIN = 1e-4
#: The constraint's velocity scale (rad/s) where the Coulomb compensation is the exact sign (no smoothing velocity).
EXACT_SIGN_VELOCITY_SCALE = 1e-2
#: An incumbent whose joint velocity is on the favourable side by less than this many velocity scales sits on the
#: compensation's slope (tanh(2) = 0.96), where its torque follows the velocity steeply.
SLOPE_VELOCITIES = 2.0
#: Of each run of consecutive instants whose incumbents sit on the slope, the first and every instant that is
#: a multiple of this are polished from their incumbents (a gain is carried on to the rest by the continuation).
SLOPE_STRIDE = 8
#: Starts of the search along the ridge of the reversing velocity from each bound last on its side (``_ridge_seeds``).
RIDGE_STARTS = 8
#: Ridge points closer than this in every unit coordinate of the box are one.
RIDGE_RESOLUTION = 1e-3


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


def _first_candidates(analysis, boxes, levels, velocity_scale, uncertified):
    """The bounds (output, level, side, instant) to polish first, from their incumbents, and which are last.

    Returns (bounds, n_last): first the ``n_last`` bounds whose incumbent has
    not reversed its joint while a neighbouring instant's incumbent has (the
    last plants found on the side); then those on the compensation's slope
    (0 < direction * v < ``SLOPE_VELOCITIES`` velocity scales) that a flipped
    start betters (``_flip``); then, of the other slope bounds that are
    ``uncertified``, those at the start of each run of consecutive instants and
    at every ``SLOPE_STRIDE``-th instant of it (pick-and-place under PID, tau1 at 1.009 s: its incumbent on the slope,
    29.12 N m, the side's best 31.21 from that incumbent, no flip bettering it).
    """
    torques = [(o, VELOCITY_ROWS[name] - VELOCITY_ROWS["tau1"]) for o, name in enumerate(analysis.outputs)
               if name in VELOCITY_ROWS]
    if not torques or not len(levels):
        return [], 0
    v = _incumbent_velocities(analysis, torques, levels)
    reversed_next = np.zeros(v.shape, dtype=bool)
    reversed_next[..., 1:] |= v[..., :-1] < 0
    reversed_next[..., :-1] |= v[..., 1:] < 0
    last_on_side = (v > 0) & reversed_next
    on_slope = [(torques[i][0], a, side, k) for i, a, side, k in
                np.argwhere((v > 0) & (v < SLOPE_VELOCITIES * velocity_scale) & ~last_on_side)]
    flipped = _flip(analysis, boxes, on_slope)
    flipped_set = set(flipped)
    open_slope = [bound for bound in on_slope if bound not in flipped_set and uncertified[bound]]
    open_set = set(open_slope)
    sampled = [(o, a, side, k) for o, a, side, k in open_slope
               if k % SLOPE_STRIDE == 0 or (o, a, side, k - 1) not in open_set]
    last = [(torques[i][0], a, side, k) for i, a, side, k in np.argwhere(last_on_side)]
    return last + flipped + sampled, len(last)


def _ridge_seeds(analysis, polisher, boxes, bounds, velocity_scale):
    """Plants furthest on each bound's side of its reversal, along the ridge of the joint's velocity.

    Where the side is a sliver of the box it may fall apart into pieces along
    it, each with its own best plant, and the earlier stages may have found one
    piece only (pick-and-place under PID, tau1 at 0.063-0.065 s: the incumbents
    on the box's edge v2 = d2 = 1, the best plant at v2 = 0, d2 = 0.566).  The
    sliver is thin along the variable the velocity is most sensitive to: from
    ``RIDGE_STARTS`` starts that keep the incumbent's value of that variable
    (the others at the first points of the unscrambled Halton sequence over the
    box), the velocity is maximised with it held
    (``BoundPolisher.maximise_velocity``); the polish from each point frees
    it.  Returns (output, level, side, instant, point) for each distinct point
    that ends on the side.
    """
    envelope = analysis.envelope
    n_vars = boxes.shape[1]
    if n_vars < 2 or not bounds:
        return []
    others = qmc.Halton(n_vars - 1, scramble=False).random(RIDGE_STARTS + 1)[1:]  # its first point is 0
    found, points = [], []
    for o, a, side, k in bounds:
        name, direction, box = analysis.outputs[o], (1 if side == 1 else -1), boxes[a]
        incumbent = envelope.arguments[o, a, k, side]
        held = int(np.argmax(np.abs(polisher().velocity_sensitivities(name, k, box, incumbent))))
        free = np.arange(n_vars) != held
        for other in others:
            start = incumbent.copy()
            start[free] = box[free, 0] + other * (box[free, 1] - box[free, 0])
            points.append(polisher().maximise_velocity(name, direction, k, box, start, velocity_scale, held=held))
            found.append((o, a, side, k))
    velocities = _velocities(analysis, np.array(points))
    seeds = []
    for (o, a, side, k), point, velocity in zip(found, points, velocities):
        width = np.where(boxes[a, :, 1] > boxes[a, :, 0], boxes[a, :, 1] - boxes[a, :, 0], 1.0)
        joint = VELOCITY_ROWS[analysis.outputs[o]] - VELOCITY_ROWS["tau1"]
        on_side = (1 if side == 1 else -1) * velocity[k, joint] > 0
        if on_side and not any(seed[:4] == (o, a, side, k)
                               and np.all(np.abs(seed[4] - point) <= RIDGE_RESOLUTION * width) for seed in seeds):
            seeds.append((o, a, side, k, point))
    return seeds


def _flip(analysis, boxes, bounds):
    """Simulate each bound's incumbent with one coordinate at a time moved to its other end of the box.

    On the compensation's slope the torque follows the velocity so steeply that
    a bound may have optima at both ends of a parameter's interval with a dip
    between (pick-and-place under computed torque, tau1 at 1.000 s: along v1, 23.85
    N m at its lower end, 22.8 in between, 24.6 at its upper end), which no
    local polish crosses.  Returns the bounds that a flipped point betters by
    more than ``CONTINUATION_GAIN`` (their incumbent is now that point).
    """
    envelope = analysis.envelope
    if not bounds:
        return []
    o, a, side, k = np.array(bounds).T
    before = envelope.bounds[o, a, k, side].copy()
    points = envelope.arguments[o, a, k, side]
    lower, upper = boxes[a, :, 0], boxes[a, :, 1]
    starts = []
    for j in range(points.shape[1]):
        flipped = points.copy()
        at_lower, at_upper = points[:, j] <= lower[:, j], points[:, j] >= upper[:, j]
        flipped[:, j] = np.where(at_lower, upper[:, j], lower[:, j])
        starts.append(flipped[(at_lower | at_upper) & (upper[:, j] > lower[:, j])])
    unique = np.unique(np.concatenate(starts), axis=0)
    for start in range(0, len(unique), CHUNK):
        analysis.simulate(unique[start:start + CHUNK])
    gains = np.where(side == 1, 1.0, -1.0) * (envelope.bounds[o, a, k, side] - before) / envelope.peak_widths()[o]
    return [bound for bound, gain in zip(bounds, gains) if gain > CONTINUATION_GAIN]


def continue_across_reversals(analysis, polisher, boxes, levels, uncertified, budget=REVERSAL_BUDGET,
                              progress=None):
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
    uncertified : ndarray of bool (n_outputs, n_levels, 2, n_t)
        The bounds (output, level, side, instant) that the certification leaves uncertified: of the bounds on
        the compensation's slope that no flipped start betters, only these are polished from their incumbents
        (the others are local optima to first order).
    budget : int
        At most this many polishes.
    progress : callable, optional

    Returns
    -------
    dict
        ``reversal_polishes`` (SLSQP runs on a side), ``improved_by_reversal_polish`` (those that bettered
        their own bound), ``ridge_seeds`` (the distinct ridge points polished from) and the mask
        (n_outputs, n_levels, n_t, 2) of the bounds that changed, ``changed``.
    """
    envelope = analysis.envelope
    before = envelope.bounds.copy()
    scale = envelope.peak_widths()
    velocity_scale = analysis.scenario.simulation.coulomb_smoothing or EXACT_SIGN_VELOCITY_SCALE
    # (output, level, side, instant, start, step, baseline): a seed (step 0) passes an improvement on to both
    # neighbouring instants, a continuation (step -1 or +1) carries on in its direction.  A seed from an
    # incumbent (start None) starts at its bound's incumbent as it is when the seed is taken (an earlier polish
    # may have bettered it); a continuation, at the incumbent its improvement left at the instant before.  The
    # gain is measured from the bound when the entry is taken, but a ridge seed's from the bound before the
    # ridge's points were simulated (``baseline``): the point alone may have bettered it.
    first, n_last = _first_candidates(analysis, boxes, levels, velocity_scale, uncertified)
    before_ridge = envelope.bounds.copy()
    ridge = _ridge_seeds(analysis, polisher, boxes, first[:n_last], velocity_scale)
    queue = collections.deque([(o, a, side, k, None, 0, None) for o, a, side, k in first]
                              + [(o, a, side, k, point, 0, before_ridge[o, a, k, side])
                                 for o, a, side, k, point in ridge])
    n_polished = n_improved = 0
    while queue and n_polished < budget:
        o, a, side, k, start, step, baseline = queue.popleft()
        direction = 1 if side == 1 else -1
        value = envelope.bounds[o, a, k, side] if baseline is None else baseline
        if start is None:
            start = envelope.arguments[o, a, k, side].copy()
        x, _ = polisher().polish_on_side(analysis.outputs[o], direction, k, boxes[a], start, scale[o], velocity_scale)
        n_polished += 1
        if progress is not None:
            progress("torques at reversals", n_polished, budget)
        analysis.simulate(x[None])
        gain = direction * (envelope.bounds[o, a, k, side] - value) / scale[o]
        if gain > CONTINUATION_GAIN:
            n_improved += 1
            onward_start = envelope.arguments[o, a, k, side].copy()
            for onward in ((1, -1) if step == 0 else (step,)):
                if 0 <= k + onward < envelope.bounds.shape[2]:
                    queue.appendleft((o, a, side, k + onward, onward_start, onward, None))  # before any seed
    if progress is not None:
        progress("torques at reversals", n_polished, n_polished)
    return {"reversal_polishes": n_polished, "improved_by_reversal_polish": n_improved, "ridge_seeds": len(ridge),
            "changed": envelope.bounds != before}
