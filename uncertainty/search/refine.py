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
analysis sweeps (``AnalysisState.hold_runs``), so none is rolled out again (those bettered
in passing by another bound's proposal are refreshed when they are next
chosen, or at the end), and trust regions of bounds that did not improve
shrink.  Bounds are chosen by what their linear model promises inside their
trust regions, so one whose steps keep failing falls back, and is left once
that promise is below the tolerance.  Rounds stop when no bound is left to
refine, nothing improves, or two rounds in a row better hardly any bound
(``MIN_YIELD``, ``LEAN_ROUNDS``).
"""

import numpy as np

from uncertainty.search.certify import first_order_gains
from uncertainty.search.refine_steps import (
    bfgs_update,
    compass_steps,
    gradient_steps,
    parallel_tangent_steps,
    quasi_newton_steps,
    secant_pairs,
    zero_error_steps,
)
from uncertainty.search.zero_error import CHUNK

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
#: A quasi-Newton step may reach this many times its bound's trust radius: its length comes from
#: the model's curvature, and the radius, shrunk by failed gradient steps, is the gradient's measure.
QUASI_NEWTON_REACH = 4.0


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


def refine(analysis, certifier, boxes, tolerance, max_rounds=10, progress=None, smooth_gain=None):
    """Refine every uncertified bound until certified, stuck, or ``max_rounds``.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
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
        ``rounds``, ``simulations`` (proposals simulated), ``improved`` (bound updates) and ``settled``:
        False when all ``max_rounds`` rounds ran without the rule that stops them holding (the last
        still moved bounds by more than ``SETTLED`` with its yield above ``MIN_YIELD``).
    """
    envelope = analysis.envelope
    radius = np.full(certifier.gains.shape, INITIAL_RADIUS)
    # Each bound's incumbents one and two moves ago (NaN: none yet), for the parallel tangents.
    n_vars = envelope.arguments.shape[-1]
    previous = np.full(certifier.gains.shape + (2, n_vars), np.nan)
    # Bettered by a proposal of another bound and not refreshed since (``certifier.refresh`` at the end).
    stale = np.zeros(certifier.gains.shape, dtype=bool)
    # Per bound (flat index into the gains) whose incumbent has moved, its BFGS model's Hessian.
    hessians = {}
    names = analysis.outputs
    n_simulated = n_improved = 0
    rounds = lean = 0
    settled = True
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
        for batch, _, raw, states in analysis.simulate_batches_with_states(
                points[s:s + CHUNK] for s in range(0, len(points), CHUNK)):
            analysis.hold_runs(envelope.arguments[o, a, k, side], batch, states, raw)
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
        analysis.forget_runs()
        _update_models(hessians, moved, certifier, incumbents, gradients_before, envelope, boxes)
        stale |= changed & ~chosen
        if progress is not None:
            progress("local refinement", rounds, max_rounds)
        if not changed.any() or largest_move < SETTLED or lean >= LEAN_ROUNDS:
            break
    else:
        settled = False
    certifier.refresh(stale)
    return {"rounds": rounds, "simulations": n_simulated, "improved": n_improved, "settled": settled}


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
