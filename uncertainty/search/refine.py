"""Batched local refinement of uncertified bounds from exact sensitivities.

Every bound whose incumbent fails the first-order test proposes a few points
from its incumbent, inside a trust region of its own (a fraction of the box
width):

* along the projected gradient of its objective (max or min of an output), to
  the edge of its trust region;
* once its gradient step has failed (its trust region shrunk), also one
  coordinate at a time, each the way its gradient component rises, by the
  radius: on a ridge (a crease of the output across some coordinates) the
  gradient is dominated by the coordinates across it and every gradient step
  falls, while moves along the others still rise;
* once its incumbent has moved twice, along the line from its incumbent of two
  moves ago through the present one, at ``PARALLEL_TANGENTS`` multiples of that
  move: the parallel-tangents acceleration, which follows a narrow curved valley
  (or ridge) where gradient steps only zig-zag across it;
* once its incumbent has moved, the quasi-Newton step of a BFGS model of its
  objective's curvature, built from the gradients at its successive incumbents
  (``bfgs_update``, ``quasi_newton_steps``): the curvature tells how far along a
  curved ridge the crest is, which the gradient's length does not;
* for a minimum of e_sum = |e1| + |e2|, also the minimum-norm Newton step
  towards e1 = e2 = 0 of the linearised errors.

All proposals are simulated together, as whole runs: each trajectory updates
every bound it betters at every instant, and a smooth optimum that drifts with
time is often found for the next instants by the run of the last one.  The
incumbents' sensitivities of the bounds that stepped and improved are then
refreshed, by adjoint sweeps from the states of the round's own runs where the
study sweeps (``Study.hold_runs``), so none is rolled out again (those bettered
in passing by another bound's proposal are refreshed when they are next
chosen, or at the end), and trust regions of bounds that did not improve
shrink.  Bounds are chosen by what their linear model promises inside their
trust regions, so one whose steps keep failing falls back, and is left once
that promise is below the tolerance.  Rounds stop when no bound is left to
refine, nothing improves, or two rounds in a row better hardly any bound
(``MIN_YIELD``, ``LEAN_ROUNDS``).
"""

import numpy as np
import scipy.optimize
import scipy.sparse

from uncertainty.search.certify import first_order_gains

#: First trust-region radius, as a fraction of the box width.
INITIAL_RADIUS = 0.25
SHRINK = 0.25
MIN_RADIUS = 1e-4
#: Bounds refined per round at most, largest promise in the trust region first: one
#: trajectory informs every instant, so neighbours of a refined bound often follow.
MAX_ACTIVE = 600
#: Rounds stop once no bound moves by more than this fraction of its output's peak...
SETTLED = 1e-4
#: ...or after ``LEAN_ROUNDS`` lean rounds in a row, rounds that move fewer than this fraction of the
#: bounds they step from by more than ``SETTLED``: a round costs a run or more per bound, and once its
#: steps better a handful of bounds by a little, what is left is the polish's.
MIN_YIELD = 0.01
LEAN_ROUNDS = 2
#: Multiples of the last two moves of a bound's incumbent proposed along their line.
PARALLEL_TANGENTS = (1.0,)
#: A quasi-Newton step may reach this many times its bound's trust radius: its length comes from
#: the model's curvature, and the radius, shrunk by failed gradient steps, is the gradient's measure.
QUASI_NEWTON_REACH = 4.0


def gradient_step(point, gradient, box, direction, radius):
    """Steepest feasible move of ``direction * f`` in width-scaled infinity-norm of size ``radius``.

    The gradient is projected on the box first: a coordinate at an end of its
    interval that the gradient pushes outward does not move (else it would set
    the step's scale and be clipped back, leaving the others a fraction of it).
    Returns None where no coordinate can move (``gradient_steps`` for many).
    """
    step = gradient_steps(point[None], gradient[None], box[None], np.array([direction]), np.array([radius]))
    return None if np.isnan(step[0, 0]) else step[0]


def gradient_steps(points, gradients, boxes, directions, radii):
    """``gradient_step`` of many points at once.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
    boxes : ndarray (n, n_vars, 2)
    directions, radii : ndarray (n,)
        1 for a maximum, -1 for a minimum; trust radii in box widths.

    Returns
    -------
    numpy.ndarray (n, n_vars)
        The steps' end points; rows of NaN where no coordinate can move.
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    width = upper - lower
    scaled = directions[:, None] * gradients * width
    scaled = np.where(pushed_out(points, scaled, lower, upper), 0.0, scaled)
    size = np.max(np.abs(scaled), axis=1)
    movable = size > 0
    steps = np.full(points.shape, np.nan)
    steps[movable] = np.clip(points[movable] + radii[movable, None] * width[movable] * scaled[movable]
                             / size[movable, None], lower[movable], upper[movable])
    return steps


def pushed_out(points, rising, lower, upper):
    """The coordinates at an end of the box that the ascent direction ``rising`` pushes outward (they stay).

    Parameters
    ----------
    points, rising : ndarray (n, n_vars)
        Points and the direction their objective rises in (any positive scaling of it).
    lower, upper : ndarray (n, n_vars)
        The box's ends.

    Returns
    -------
    numpy.ndarray of bool (n, n_vars)
    """
    return ((points >= upper) & (rising > 0)) | ((points <= lower) & (rising < 0))


def free_coordinates(points, gradients, boxes, directions):
    """Which coordinates of each incumbent its bound's objective could still move.

    A coordinate is held when it has zero width or sits at an end of the box
    that the ascent direction (``directions`` times the gradient) pushes
    outward; every other coordinate is free.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
    boxes : ndarray (n, n_vars, 2)
    directions : ndarray (n,)
        1 for a maximum, -1 for a minimum.

    Returns
    -------
    numpy.ndarray of bool (n, n_vars)
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    return (upper > lower) & ~pushed_out(points, directions[:, None] * gradients, lower, upper)


def compass_steps(points, gradients, boxes, directions, radii, least_gain=0.0):
    """One-coordinate moves of ``radii`` box widths, each coordinate the way its gradient component rises.

    For incumbents on a ridge (a crease of the output across some coordinates),
    where the gradient step falls because its largest components cross the
    ridge while moves along the others still rise.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
    boxes : ndarray (n, n_vars, 2)
    directions, radii : ndarray (n,)
        1 for a maximum, -1 for a minimum; trust radii in box widths.
    least_gain : float or ndarray (n,)
        A move is proposed only where its first-order gain (the gradient
        component times the move, clipped to the box) exceeds this.

    Returns
    -------
    numpy.ndarray (n * n_vars, n_vars)
        Block j of n rows moves coordinate j, clipped to the box; rows of NaN
        where that coordinate cannot move the way it rises by more than ``least_gain``.
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    width = upper - lower
    rising = np.sign(directions[:, None] * gradients)
    moved_to = np.clip(points + rising * radii[:, None] * width, lower, upper)
    gain = np.abs(gradients) * np.abs(moved_to - points)
    movable = gain > np.broadcast_to(np.asarray(least_gain, dtype=float), radii.shape)[:, None]
    blocks = []
    for j in range(points.shape[1]):
        moved = points.copy()
        moved[:, j] = moved_to[:, j]
        moved[~movable[:, j]] = np.nan
        blocks.append(moved)
    return np.vstack(blocks)


def parallel_tangent_steps(points, earlier, boxes):
    """Points along the line from ``earlier`` incumbents through ``points``, at ``PARALLEL_TANGENTS`` multiples.

    Parameters
    ----------
    points, earlier : ndarray (n, n_vars)
        Incumbents now and two moves ago (rows of NaN: none).
    boxes : ndarray (n, n_vars, 2)

    Returns
    -------
    numpy.ndarray (len(PARALLEL_TANGENTS) * n, n_vars)
        The proposals, clipped to the boxes, one block of n per multiple; rows of
        NaN where there is no earlier incumbent other than the present one.
    """
    move = points - earlier
    usable = np.all(np.isfinite(move), axis=1) & np.any(move != 0, axis=1)
    move[~usable] = np.nan
    return np.vstack([np.clip(points + factor * move, boxes[..., 0], boxes[..., 1]) for factor in PARALLEL_TANGENTS])


def bfgs_update(hessians, steps, changes):
    """BFGS updates of Hessian approximations of functions to minimise, where the curvature condition holds.

    Parameters
    ----------
    hessians : ndarray (n, n_vars, n_vars)
        Symmetric positive-definite approximations B.
    steps, changes : ndarray (n, n_vars)
        The moves s of the points and the changes y of the gradients along them.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        B - B s s^T B / (s^T B s) + y y^T / (y^T s), which satisfies the secant
        condition B s = y, where y^T s > 0 (the function curves up along s);
        the unchanged B elsewhere.  And which rows were updated.
    """
    hessians, steps, changes = (np.asarray(x, dtype=float) for x in (hessians, steps, changes))
    curvature = np.einsum("nv,nv->n", steps, changes)
    moved = np.einsum("nvw,nw->nv", hessians, steps)
    along = np.einsum("nv,nv->n", steps, moved)
    scale = np.linalg.norm(steps, axis=1) * np.linalg.norm(changes, axis=1)
    ok = (curvature > 1e-12 * scale) & (along > 0)
    updated = hessians.copy()
    updated[ok] += (np.einsum("nv,nw->nvw", changes[ok], changes[ok]) / curvature[ok, None, None]
                    - np.einsum("nv,nw->nvw", moved[ok], moved[ok]) / along[ok, None, None])
    return updated, ok


def quasi_newton_steps(points, gradients, hessians, boxes, directions, radii):
    """Quasi-Newton steps of ``direction * f`` on the coordinates free to move, inside each trust region.

    In box-width units u: the coordinates at an end of the box that the
    gradient pushes outward stay, and so do those of zero width (a parameter
    crisp at this level); on the others the step d solves B d = g of
    the model -direction f(u + d) ~ -direction f(u) - g^T d + d^T B d / 2, is
    shortened to ``radii`` in the infinity norm where longer, and the point is
    clipped to the box.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
        Gradients of f in parameter units.
    hessians : ndarray (n, n_vars, n_vars)
        Positive-definite approximations of the Hessian of -direction f in box-width units (``bfgs_update``).
    boxes : ndarray (n, n_vars, 2)
    directions, radii : ndarray (n,)
        1 for a maximum, -1 for a minimum; the largest step, in box widths.

    Returns
    -------
    numpy.ndarray (n, n_vars)
        The steps' end points; rows of NaN where no coordinate is free or the
        model's step does not rise.
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    width = upper - lower
    rising = directions[:, None] * gradients * width
    u = (points - lower) / np.where(width > 0, width, 1.0)
    free = free_coordinates(points, gradients, boxes, directions)
    # The free coordinates' system, with the fixed ones' rows and columns replaced by the identity (d = 0 there).
    system = np.where(free[:, :, None] & free[:, None, :], hessians, 0.0)
    fixed = np.flatnonzero(~free.ravel())
    system.reshape(-1, system.shape[2])[fixed, fixed % system.shape[2]] = 1.0
    steps = np.full(points.shape, np.nan)
    usable = np.any(free, axis=1) & np.all(np.isfinite(system), axis=(1, 2)) & (np.linalg.cond(system) < 1e12)
    if not np.any(usable):
        return steps
    d = np.linalg.solve(system[usable], np.where(free, rising, 0.0)[usable][..., None])[..., 0]
    rises = np.einsum("nv,nv->n", d, rising[usable]) > 0
    size = np.max(np.abs(d), axis=1)
    d *= np.minimum(1.0, radii[usable] / np.where(size > 0, size, 1.0))[:, None]
    moved = np.clip(u[usable] + d, 0.0, 1.0) * width[usable] + lower[usable]
    steps[np.flatnonzero(usable)[rises]] = moved[rises]
    return steps


def secant_pairs(incumbents, gradients_before, points, gradients, boxes, directions):
    """The moves and gradient changes, in box-width units, of bounds whose incumbents moved (``bfgs_update``).

    Parameters
    ----------
    incumbents, gradients_before : ndarray (n, n_vars)
        Each bound's incumbent and its objective's gradient there, before the move.
    points, gradients : ndarray (n, n_vars)
        The same after it.
    boxes : ndarray (n, n_vars, 2)
    directions : ndarray (n,)

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        s and y (n, n_vars) of -direction f, the function the models minimise.
    """
    width = boxes[..., 1] - boxes[..., 0]
    return ((points - incumbents) / np.where(width > 0, width, 1.0),
            -directions[:, None] * (gradients - gradients_before) * width)


def zero_error_steps(points, errors, jacobians, boxes, radii):
    """Steps towards e = 0 (``_steps_towards_zero``) inside each point's trust region and box.

    Parameters
    ----------
    points : ndarray (n, n_vars)
    errors : ndarray (n, 2)
    jacobians : ndarray (n, 2, n_vars)
        d(e1, e2)/dx in parameter units.
    boxes : ndarray (n, n_vars, 2)
    radii : ndarray (n,)
        Trust regions, in box widths about each point.

    Returns
    -------
    numpy.ndarray (n, n_vars)
    """
    width = boxes[..., 1] - boxes[..., 0]
    trust = np.stack([np.maximum(boxes[..., 0], points - radii[:, None] * width),
                      np.minimum(boxes[..., 1], points + radii[:, None] * width)], axis=-1)
    trust_width = np.where(trust[..., 1] > trust[..., 0], trust[..., 1] - trust[..., 0], 1.0)
    return _steps_towards_zero(points, errors, jacobians * trust_width[:, None, :], trust)


def trust_region_gains(envelope, certifier, boxes, bounds, radius):
    """First-order gain of each bound within its trust region, relative to its output's peak.

    Parameters
    ----------
    envelope : uncertainty.search.envelope.Envelope
    certifier : uncertainty.search.certify.BoundCertifier
        Holds each bound's gradient at its incumbent.
    boxes : ndarray (n_alpha, n_vars, 2)
    bounds : ndarray (m, 4) of int
        The bounds (output, level, lower/upper side, instant).
    radius : ndarray
        Trust-region radius of every bound (shaped like ``certifier.gains``), in box widths.

    Returns
    -------
    numpy.ndarray (m,)
        ``uncertainty.search.certify.first_order_gains`` over the box intersected with the
        incumbent's trust region: what the linear model promises a step there.
    """
    o, a, side, k = bounds.T
    points = envelope.arguments[o, a, k, side]
    box = boxes[a]
    reach = radius[o, a, side, k][:, None] * (box[..., 1] - box[..., 0])
    trust = np.stack([np.maximum(box[..., 0], points - reach), np.minimum(box[..., 1], points + reach)], axis=-1)
    direction = np.where(side == 1, 1.0, -1.0)
    return first_order_gains(points, certifier.gradients[o, a, side, k], trust, direction) / certifier.scale[o]


def refine(study, certifier, boxes, tolerance, max_rounds=10, progress=None, smooth_gain=None):
    """Refine every uncertified bound until certified, stuck, or ``max_rounds``.

    Parameters
    ----------
    study : uncertainty.search.analysis.Study
    certifier : uncertainty.search.certify.BoundCertifier
        Holds the gains (first-order test) and each bound's gradient.
    boxes : ndarray (n_alpha, n_vars, 2)
    tolerance : float
        Gain at or below which a bound counts as certified.
    max_rounds : int
    progress : callable, optional
    smooth_gain : float, optional
        When more than ``MAX_ACTIVE`` bounds are open, those whose gain exceeds
        this (incumbents at switching surfaces, whose linear model promises
        more than a step can reach) come after all the others.

    Returns
    -------
    dict
        ``rounds``, ``simulations`` (proposals simulated) and ``improved`` (bound updates).
    """
    envelope = study.envelope
    radius = np.full(certifier.gains.shape, INITIAL_RADIUS)
    # Each bound's incumbents one and two moves ago (NaN: none yet), for the parallel tangents.
    n_vars = envelope.arguments.shape[-1]
    previous = np.full(certifier.gains.shape + (2, n_vars), np.nan)
    # Bettered by a proposal of another bound and not refreshed since (``certifier.refresh`` at the end).
    stale = np.zeros(certifier.gains.shape, dtype=bool)
    # Per bound (flat index into the gains) whose incumbent has moved, its BFGS model's Hessian.
    hessians = {}
    names = study.outputs
    n_simulated = n_improved = 0
    rounds = lean = 0
    for rounds in range(1, max_rounds + 1):
        active = _select(envelope, certifier, boxes, tolerance, radius, smooth_gain)
        # Bounds bettered in passing by other bounds' proposals were not refreshed then: refresh the
        # chosen ones now and choose again, with their gains and gradients at their incumbents.
        if np.any(stale[tuple(active.T)]):
            mask = np.zeros(stale.shape, dtype=bool)
            mask[tuple(active.T)] = stale[tuple(active.T)]
            certifier.refresh(mask)
            stale &= ~mask
            active = _select(envelope, certifier, boxes, tolerance, radius, smooth_gain)
        if active.size == 0:
            break
        o, a, side, k = active.T
        points = envelope.arguments[o, a, k, side]
        box = boxes[a]
        direction = np.where(side == 1, 1.0, -1.0)
        proposals = [gradient_steps(points, certifier.gradients[o, a, side, k], box, direction, radius[o, a, side, k]),
                     parallel_tangent_steps(points, previous[o, a, side, k, 1], box)]
        modelled = np.array([key in hessians for key in np.ravel_multi_index(active.T, certifier.gains.shape)],
                            dtype=bool)
        if np.any(modelled):
            keys = np.ravel_multi_index(active[modelled].T, certifier.gains.shape)
            proposals.append(quasi_newton_steps(points[modelled], certifier.gradients[o, a, side, k][modelled],
                                                np.stack([hessians[key] for key in keys]), box[modelled],
                                                direction[modelled],
                                                QUASI_NEWTON_REACH * radius[o, a, side, k][modelled]))
        # Bounds whose gradient step fell before (a shrunk radius) also move one coordinate at a time,
        # along the coordinates whose move promises more than the tolerance.
        failed = radius[o, a, side, k] < INITIAL_RADIUS
        if np.any(failed):
            proposals.append(compass_steps(points[failed], certifier.gradients[o, a, side, k][failed], box[failed],
                                           direction[failed], radius[o, a, side, k][failed],
                                           least_gain=tolerance * certifier.scale[o[failed]]))
        if "e_sum" in names:
            # Minima of e_sum also step towards e1 = e2 = 0, all at once.
            o, a, side, k = active[(active[:, 0] == names.index("e_sum")) & (active[:, 2] == 0)].T
            if o.size:
                proposals.append(zero_error_steps(envelope.arguments[o, a, k, side], certifier.errors[o, a, side, k],
                                                  certifier.error_jacobians[o, a, side, k], boxes[a],
                                                  radius[o, a, side, k]))
        proposals = np.vstack(proposals)
        proposals = proposals[np.all(np.isfinite(proposals), axis=1)]
        if not len(proposals):
            break
        before = envelope.bounds.copy()
        incumbents = envelope.arguments.transpose(0, 1, 3, 2, 4).copy()
        points = np.unique(proposals, axis=0)
        # In batches: thousands of whole runs at once would hold their outputs all together.  The runs
        # of the chosen bounds' new incumbents are kept: their gradients are swept from their states.
        o, a, side, k = active.T
        for batch, _, raw, states in study.simulate_batches_with_states(
                points[s:s + CHUNK] for s in range(0, len(points), CHUNK)):
            study.hold_runs(envelope.arguments[o, a, k, side], batch, states, raw)
        n_simulated += len(points)
        changed = (envelope.bounds != before).transpose(0, 1, 3, 2)
        n_improved += int(changed.sum())
        moves = np.abs(envelope.bounds - before) / certifier.scale[:, None, None, None]
        largest_move = np.max(moves)
        lean = lean + 1 if np.count_nonzero(moves > SETTLED) < MIN_YIELD * len(active) else 0
        previous[changed, 1] = previous[changed, 0]
        previous[changed, 0] = incumbents[changed]
        o, a, side, k = active.T
        chosen = np.zeros(changed.shape, dtype=bool)
        chosen[o, a, side, k] = True
        radius[chosen & ~changed] *= SHRINK
        moved = np.argwhere(changed & chosen)
        gradients_before = certifier.gradients[tuple(moved.T)]
        certifier.refresh(changed & chosen)
        study.forget_runs()
        _update_models(hessians, moved, certifier, incumbents, gradients_before, envelope, boxes)
        stale |= changed & ~chosen
        if progress is not None:
            progress("local refinement", rounds, max_rounds)
        if not changed.any() or largest_move < SETTLED or lean >= LEAN_ROUNDS:
            break
    certifier.refresh(stale)
    return {"rounds": rounds, "simulations": n_simulated, "improved": n_improved}


def _update_models(hessians, moved, certifier, incumbents, gradients_before, envelope, boxes):
    """BFGS updates of the models of the bounds ``moved`` (m, 4), from their gradients before and after the move.

    A bound's first model is the identity scaled by y^T y / s^T y of its first
    pair (Nocedal and Wright, Eq. 6.20), then updated by that pair.
    """
    if not len(moved):
        return
    o, a, side, k = moved.T
    steps, changes = secant_pairs(incumbents[o, a, side, k], gradients_before, envelope.arguments[o, a, k, side],
                                  certifier.gradients[o, a, side, k], boxes[a], np.where(side == 1, 1.0, -1.0))
    keys = np.ravel_multi_index(moved.T, certifier.gains.shape)
    curvature = np.einsum("nv,nv->n", steps, changes)
    first = np.where(curvature > 0, np.einsum("nv,nv->n", changes, changes) / np.where(curvature > 0, curvature, 1.0),
                     1.0)
    identity = np.eye(steps.shape[1])
    models = np.stack([hessians[key] if key in hessians else first[i] * identity for i, key in enumerate(keys)])
    models, updated = bfgs_update(models, steps, changes)
    for key, model in zip(keys[updated], models[updated]):
        hessians[key] = model


def _select(envelope, certifier, boxes, tolerance, radius, smooth_gain):
    """The bounds (m, 4) a refinement round steps from: at most ``MAX_ACTIVE``, largest promise first.

    A bound's promise is what its linear model could gain inside its trust
    region (``trust_region_gains``).  A bound whose steps failed is left once
    that is below the tolerance: its output bends away within a smaller step.
    """
    active = np.argwhere((certifier.gains > tolerance) & (radius >= MIN_RADIUS))
    promise = trust_region_gains(envelope, certifier, boxes, active, radius)
    keep = (radius[tuple(active.T)] >= INITIAL_RADIUS) | (promise > tolerance)
    active, promise = active[keep], promise[keep]
    if len(active) > MAX_ACTIVE:
        # A bound at a switching surface (its linear model promises more than ``smooth_gain`` over
        # the box) after every other: no step reaches past the surface.
        gains = certifier.gains[tuple(active.T)]
        priority = np.where(gains > smooth_gain, -1.0, promise) if smooth_gain is not None else promise
        active = active[np.sort(np.argsort(-priority, kind="stable")[:MAX_ACTIVE])]
    return active


#: The zero-error search stops at |e1| + |e2| below this fraction of e_sum's peak width.
ZERO_ERROR = 1e-5
#: Minima still above this fraction of the peak width after Newton from the incumbent
#: (the certification tolerance) start Newton again from ``MULTISTARTS`` other points.
MULTISTART_ABOVE = 1e-4
MULTISTARTS = 2
#: ... and then, where a neighbouring instant (this far before or after) has its minimum below that,
#: from the neighbour's minimum (the zero-error points move with time), for this many sweeps.
NEIGHBOUR_SHIFTS = (-2, -1, 1, 2)
NEIGHBOUR_SWEEPS = 3
#: Simulations per batch.
CHUNK = 256


#: Problems per linear program of ``least_absolute_steps`` (HiGHS solves a block-diagonal
#: program of a few hundred small ones fastest).
LP_CHUNK = 250


def least_absolute_steps(errors, jacobians, lower, upper):
    """Steps d in [lower, upper] minimising |e1 + J1 d| + |e2 + J2 d|, for many problems at once.

    Each problem is the linear program min t1 + t2 subject to
    -t_i <= e_i + J_i d <= t_i and lower <= d <= upper; the problems of a
    chunk of ``LP_CHUNK`` are stacked into one block-diagonal sparse program and
    solved by HiGHS (``scipy.optimize.linprog``), whose simplex returns an
    exact vertex solution of each block.  The cost grows like the number of
    variables, not like the number of vertices (which is exponential in it).

    Parameters
    ----------
    errors : ndarray (m, 2)
    jacobians : ndarray (m, 2, n)
    lower, upper : ndarray (m, n)
        Bounds of the steps (lower <= 0 <= upper).

    Returns
    -------
    numpy.ndarray (m, n)
        The best step of each problem (the zero step where the solver fails or
        is not better).
    """
    errors, jacobians = np.asarray(errors, dtype=float), np.asarray(jacobians, dtype=float)
    m, n = np.shape(lower)
    best = np.zeros((m, n))
    for start in range(0, m, LP_CHUNK):
        part = slice(start, min(start + LP_CHUNK, m))
        best[part] = _least_absolute_block(errors[part], jacobians[part], np.asarray(lower, dtype=float)[part],
                                           np.asarray(upper, dtype=float)[part])
    value = np.abs(errors + np.einsum("mij,mj->mi", jacobians, best)).sum(axis=1)
    return np.where((value <= np.abs(errors).sum(axis=1))[:, None], best, 0.0)


def _least_absolute_block(errors, jacobians, lower, upper):
    """``least_absolute_steps`` of a few hundred problems as one block-diagonal linear program."""
    m, n = lower.shape
    n_columns = n + 2  # d, then t1, t2
    row = np.arange(m)[:, None] * 4
    column = np.arange(m)[:, None] * n_columns
    rows, columns, values = [], [], []
    for i in range(2):
        for sign, offset in ((1.0, 0), (-1.0, 2)):  # +(e_i + J_i d) <= t_i, then -(e_i + J_i d) <= t_i
            rows += [np.repeat(row + offset + i, n, axis=1).ravel(), (row + offset + i).ravel()]
            columns += [(column + np.arange(n)[None, :]).ravel(), (column + n + i).ravel()]
            values += [sign * jacobians[:, i, :].ravel(), np.full(m, -1.0)]
    matrix = scipy.sparse.csr_matrix((np.concatenate(values), (np.concatenate(rows), np.concatenate(columns))),
                                     shape=(4 * m, n_columns * m))
    right = np.column_stack([-errors[:, 0], -errors[:, 1], errors[:, 0], errors[:, 1]]).ravel()
    cost = np.tile(np.r_[np.zeros(n), 1.0, 1.0], m)
    bounds = np.column_stack([np.column_stack([lower, np.zeros((m, 2))]).ravel(),
                              np.column_stack([upper, np.full((m, 2), np.inf)]).ravel()])
    found = scipy.optimize.linprog(cost, A_ub=matrix, b_ub=right, bounds=bounds, method="highs")
    if found.status != 0 or found.x is None:
        return np.zeros((m, n))
    return np.clip(found.x.reshape(m, n_columns)[:, :n], lower, upper)


def _steps_towards_zero(points, errors, jacobians, box):
    """Next iterates towards e = 0 from ``points`` (n, n_vars), Jacobians in box-width units.

    The minimum-norm solution of e + J d = 0 where it stays in the box, the
    least-absolute-value step inside the box (``least_absolute_steps``)
    elsewhere.  ``box`` is (n_vars, 2), or (n, n_vars, 2): one box per point.
    """
    lower, upper = np.broadcast_to(box[..., 0], points.shape), np.broadcast_to(box[..., 1], points.shape)
    width = np.where(upper > lower, upper - lower, 1.0)
    normal = np.einsum("nij,nkj->nik", jacobians, jacobians)
    solvable = np.abs(np.linalg.det(normal)) > 1e-300
    steps = np.zeros(points.shape)
    steps[solvable] = -np.einsum("nij,ni->nj", jacobians[solvable], np.linalg.solve(
        normal[solvable], errors[solvable][..., None])[..., 0])
    candidates = points + steps * width
    outside = np.flatnonzero(~(solvable & np.all((candidates >= lower) & (candidates <= upper), axis=1)))
    if outside.size:
        steps = least_absolute_steps(errors[outside], jacobians[outside],
                                     (lower[outside] - points[outside]) / width[outside],
                                     (upper[outside] - points[outside]) / width[outside])
        candidates[outside] = points[outside] + steps * width[outside]
    return np.clip(candidates, lower, upper)


def _newton(study, box, instants, points, iterations):
    """Newton steps towards e = 0 at ``instants`` from ``points`` (exact Jacobians); returns runs made.

    Every iterate's run updates the envelope (the last one by a plain simulation).
    """
    if len(instants) == 0:
        return 0
    width = np.where(box[:, 1] > box[:, 0], box[:, 1] - box[:, 0], 1.0)
    for _ in range(iterations):
        errors, jacobians = study.error_sensitivities(points, instants)
        points = _steps_towards_zero(points, errors, jacobians * width[None, None, :], box)
    study.raw_at(points, instants)
    return (iterations + 1) * len(instants)


#: A zero of (e1, e2) is looked for only where the envelopes of e1 and e2 found so far both
#: come within this fraction of their peak widths of 0.
ZERO_REACH = 0.05


def _zero_in_reach(study, a, instants):
    """(n,) False where e1 = e2 = 0 cannot hold in level ``a``'s box: e1's or e2's envelope is clear of 0.

    A zero of both errors needs each of them to take the value 0 in the box,
    so 0 must lie within each one's envelope; the envelopes found so far are
    inner ones, hence the margin of ``ZERO_REACH`` of their peak widths.  True
    everywhere when e1 or e2 is not an output of the analysis.
    """
    if not {"e1", "e2"} <= set(study.outputs):
        return np.ones(len(instants), dtype=bool)
    envelope = study.envelope
    reach = np.ones(len(instants), dtype=bool)
    for name in ("e1", "e2"):
        o = study.outputs.index(name)
        margin = ZERO_REACH * envelope.peak_widths()[o]
        bounds = envelope.bounds[o, a, instants]
        reach &= (bounds[:, 0] - margin <= 0.0) & (bounds[:, 1] + margin >= 0.0)
    return reach


def chord_settled(errors, predicted, moved, stopped, bounds, tolerance):
    """(n,) True where the chord iteration stopped on a point that its linear model predicts.

    The chord's model is the centre's: e(x) = e_c + J_c (x - c).  Where it
    predicts the errors at the chord's last accepted iterate to within
    ``tolerance`` (in the 1-norm), the map is linear from the centre to there,
    and where the chord stopped because its next step did not improve, it
    stopped at the model's least |e1| + |e2| in the box; Newton there would
    take the chord's step again.  Not settled: an iterate that never left the
    centre (no evidence of the model), a chord that ran out of iterations
    while still improving, and an instant whose bound (the incumbent, from any
    stage) is below the iterate's e_sum by more than ``tolerance``: the model
    cannot hold at that incumbent, since no point of the box is below the
    model's minimum.

    Parameters
    ----------
    errors, predicted : ndarray (n, 2)
        (e1, e2) simulated at each iterate, and as the centre's model predicts them.
    moved, stopped : ndarray (n,) of bool
        The iterate left the centre; its chord stopped on a step that did not improve.
    bounds : ndarray (n,)
        The minimum of e_sum found so far at each instant.
    tolerance : float
        In the unit of the errors.

    Returns
    -------
    numpy.ndarray (n,) of bool
    """
    model_holds = np.abs(np.asarray(errors) - np.asarray(predicted)).sum(axis=1) <= tolerance
    incumbent_agrees = np.asarray(bounds) >= np.abs(np.asarray(errors)).sum(axis=1) - tolerance
    return np.asarray(moved) & np.asarray(stopped) & model_holds & incumbent_agrees


def _continue_from_neighbours(study, box, o, a, instants, iterations):
    """Newton from the near-zero minima of neighbouring instants for the minima above ``MULTISTART_ABOVE``.

    Returns the runs made.
    """
    envelope = study.envelope
    threshold = MULTISTART_ABOVE * envelope.peak_widths()[o]
    n_runs = 0
    for _ in range(NEIGHBOUR_SWEEPS):
        stuck = instants[envelope.bounds[o, a, instants, 0] > threshold]
        targets, origins = [], []
        for shift in NEIGHBOUR_SHIFTS:
            neighbour = np.clip(stuck + shift, 0, envelope.bounds.shape[2] - 1)
            near_zero = envelope.bounds[o, a, neighbour, 0] <= threshold
            targets.append(stuck[near_zero])
            origins.append(envelope.arguments[o, a, neighbour[near_zero], 0])
        targets = np.concatenate(targets)
        if targets.size == 0:
            break
        before = envelope.bounds[o, a, targets, 0].copy()
        n_runs += _newton(study, box, targets, np.vstack(origins), iterations)
        if not np.any(envelope.bounds[o, a, targets, 0] <= threshold) or \
                np.all(envelope.bounds[o, a, targets, 0] == before):
            break
    return n_runs


def refine_zero_errors(study, boxes, levels, iterations=4, newton_iterations=2, starts=None, start_values=None,
                       alpha_levels=None, progress=None):
    """Drive the minimum of e_sum = |e1| + |e2| towards zero, for every instant at once.

    A chord (simplified Newton) iteration per instant, started from the
    nominal point (the centre of every box, where the errors are small) with
    the Jacobian of (e1, e2) there, from exact sensitivities; the errors come
    from fresh simulations of the iterates.  Each step is the minimum-norm
    solution of e + J d = 0 (in box-width units) when it stays in the box, and
    otherwise the least-absolute-value step inside the box (a small linear
    program).  Only instants where a zero is in reach (``_zero_in_reach``) are
    searched: elsewhere the minimum of e_sum is a constrained one like any other
    bound's, left to the other stages.  The instants still above ``ZERO_ERROR``
    of the peak after that (next to velocity reversals, where the centre's
    Jacobian is a poor model) take up to ``newton_iterations`` Newton steps
    with the exact Jacobian at each iterate, but those where the chord stopped
    on its own linear model (``chord_settled``): there the exact Jacobian is
    the centre's, and Newton's step the one the chord has just rejected.
    Inner boxes go first: their points lie in every outer box, so an outer
    level works only on the instants its inner levels left above ``ZERO_ERROR``.

    Parameters
    ----------
    study : uncertainty.search.analysis.Study
    boxes : ndarray (n_alpha, n_vars, 2)
    levels : sequence of int
        The non-degenerate levels.
    iterations, newton_iterations : int
        Chord iterations from the centre; Newton iterations from each start.
    starts : ndarray (n, n_vars), optional
        Other starting points for the minima Newton leaves above
        ``MULTISTART_ABOVE`` of the peak: the best ``MULTISTARTS`` of them at
        each such instant (e.g. the edge lattice).
    start_values : ndarray (n, n_t), optional
        e_sum of the starts at every instant, when already simulated (else
        they are simulated here).
    alpha_levels : sequence of float, optional
        The levels' alpha values, for the progress report.
    progress : callable, optional

    Returns
    -------
    dict
        ``simulations`` run.
    """
    if "e_sum" not in study.outputs or not levels:
        return {"simulations": 0}
    o = study.outputs.index("e_sum")
    envelope = study.envelope
    target = ZERO_ERROR * envelope.peak_widths()[o]
    centre = np.mean(boxes[levels[0]], axis=1)
    [(y_centre, dy_centre)] = [(y[0], dy[0]) for _, y, dy in study.sensitivity_batches([centre[None]])]
    n_simulated = 0
    for a in sorted(levels, key=lambda level: np.sum(boxes[level][:, 1] - boxes[level][:, 0])):
        box = boxes[a]
        label = f"alpha = {alpha_levels[a]:g}" if alpha_levels is not None else f"level {a}"
        width = np.where(box[:, 1] > box[:, 0], box[:, 1] - box[:, 0], 1.0)
        instants = np.flatnonzero(envelope.bounds[o, a, :, 0] > target)
        # The inner envelopes only widen, so an instant in reach now stays in reach.
        instants = instants[_zero_in_reach(study, a, instants)]
        if instants.size == 0:
            continue
        jacobians = dy_centre[instants, 0:2, :] * width[None, None, :]
        points = np.broadcast_to(centre, (len(instants), len(centre))).copy()
        errors = y_centre[instants, 0:2].copy()
        live = np.ones(len(instants), dtype=bool)
        for iteration in range(1, iterations + 1):
            index = np.flatnonzero(live)
            if index.size == 0:
                break
            candidates = _steps_towards_zero(points[index], errors[index], jacobians[index], box)
            new_errors = study.raw_at(candidates, instants[index])[:, 0:2]
            n_simulated += len(candidates)
            better = np.abs(new_errors).sum(axis=1) < np.abs(errors[index]).sum(axis=1)
            points[index[better]] = candidates[better]
            errors[index[better]] = new_errors[better]
            live[index[~better]] = False
            live[index[np.abs(new_errors).sum(axis=1) <= target]] = False
            if progress is not None:
                progress(f"zero-error search, {label}", iteration, iterations)
        # Where the centre's Jacobian was not good enough (next to velocity reversals):
        # Newton steps with the exact Jacobian at each iterate, from the incumbent; not
        # where the chord stopped on its own linear model (``chord_settled``).
        predicted = y_centre[instants, 0:2] + np.einsum("nij,nj->ni", jacobians, (points - centre) / width)
        settled = chord_settled(errors, predicted, np.any(points != centre, axis=1), ~live,
                                envelope.bounds[o, a, instants, 0], MULTISTART_ABOVE * envelope.peak_widths()[o])
        instants = instants[~settled]
        stuck = instants[envelope.bounds[o, a, instants, 0] > target]
        n_simulated += _newton(study, box, stuck, envelope.arguments[o, a, stuck, 0].copy(), newton_iterations)
        # Where that converged to a local minimum above the certification tolerance (next
        # to a reversal the zero-error points can lie in a narrow strip beyond a switching
        # surface, on a face of the box), Newton starts again from the best of ``starts``
        # at that instant (the edge lattice).
        stuck = instants[envelope.bounds[o, a, instants, 0] > MULTISTART_ABOVE * envelope.peak_widths()[o]]
        if stuck.size and starts is not None:
            inside = np.flatnonzero(np.all((starts >= box[:, 0]) & (starts <= box[:, 1]), axis=1))
            if start_values is None:
                raw = np.concatenate([batch_raw for _, _, batch_raw in study.simulate_batches(
                    starts[inside[s:s + CHUNK]] for s in range(0, len(inside), CHUNK))])
                n_simulated += len(inside)
                e_sum = np.abs(raw[:, stuck, 0]) + np.abs(raw[:, stuck, 1])  # (n_starts, n_stuck)
            else:
                e_sum = start_values[inside][:, stuck]
            best = np.argsort(e_sum, axis=0, kind="stable")[:MULTISTARTS]  # (MULTISTARTS, n_stuck)
            n_simulated += _newton(study, box, np.tile(stuck, len(best)), starts[inside[best.ravel()]],
                                   newton_iterations)
        n_simulated += _continue_from_neighbours(study, box, o, a, instants, newton_iterations + 1)
        if progress is not None:
            progress(f"zero-error Newton, {label}", 1, 1)
    return {"simulations": n_simulated}
