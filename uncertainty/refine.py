"""Batched local refinement of uncertified bounds from exact sensitivities.

Every bound whose incumbent fails the first-order test proposes one step from
its incumbent, inside a trust region of its own (a fraction of the box width):

* along the scaled gradient of its objective (max or min of an output);
* for a minimum of e_sum = |e1| + |e2|, also the minimum-norm Newton step
  towards e1 = e2 = 0 of the linearised errors.

All proposals are simulated together (each trajectory updates every bound it
betters), the incumbents' sensitivities are refreshed, and trust regions of
bounds that did not improve shrink.  Rounds stop when no bound is left to
refine or nothing improves.
"""

import numpy as np

#: First trust-region radius, as a fraction of the box width.
INITIAL_RADIUS = 0.25
SHRINK = 0.25
MIN_RADIUS = 1e-4
#: Bounds refined per round at most, largest first-order gain first: one
#: trajectory informs every instant, so neighbours of a refined bound often follow.
MAX_ACTIVE = 600
#: Rounds stop once no bound moves by more than this fraction of its output's peak.
SETTLED = 1e-4


def gradient_step(point, gradient, box, direction, radius):
    """Steepest move of ``direction * f`` in width-scaled infinity-norm of size ``radius``."""
    width = box[:, 1] - box[:, 0]
    scaled = direction * gradient * width
    size = np.max(np.abs(scaled))
    if not size > 0:
        return None
    return np.clip(point + radius * width * scaled / size, box[:, 0], box[:, 1])


def zero_error_step(point, errors, jacobian, box, radius):
    """Minimum-norm step (width-scaled) solving e + J d = 0, shortened to the trust region."""
    width = box[:, 1] - box[:, 0]
    scaled = jacobian * width[None, :]
    try:
        step = -scaled.T @ np.linalg.solve(scaled @ scaled.T, errors)
    except np.linalg.LinAlgError:
        return None
    size = np.max(np.abs(step))
    if not np.isfinite(size) or size == 0:
        return None
    step *= min(1.0, radius / size)
    return np.clip(point + width * step, box[:, 0], box[:, 1])


def refine(study, certifier, boxes, tolerance, max_rounds=10, progress=None):
    """Refine every uncertified bound until certified, stuck, or ``max_rounds``.

    Parameters
    ----------
    study : uncertainty.analysis.Study
    certifier : uncertainty.certify.BoundCertifier
        Holds the gains (first-order test) and the sensitivity cache.
    boxes : ndarray (n_alpha, n_vars, 2)
    tolerance : float
        Gain at or below which a bound counts as certified.
    max_rounds : int
    progress : callable, optional

    Returns
    -------
    dict
        ``rounds``, ``simulations`` (proposals simulated) and ``improved`` (bound updates).
    """
    envelope = study.envelope
    radius = np.full(certifier.gains.shape, INITIAL_RADIUS)
    names = study.outputs
    n_simulated = n_improved = 0
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        open_bounds = (certifier.gains > tolerance) & (radius >= MIN_RADIUS)
        active = np.argwhere(open_bounds)
        if active.size == 0:
            break
        if len(active) > MAX_ACTIVE:
            order = np.argsort(-certifier.gains[open_bounds], kind="stable")[:MAX_ACTIVE]
            active = active[np.sort(order)]
        proposals = []
        for o, a, side, k in active:
            point = envelope.arguments[o, a, k, side]
            y, dy = certifier.cache[point.tobytes()]
            direction = 1.0 if side == 1 else -1.0
            e = y[k, 0:2]
            if names[o] == "e_sum":
                signs = np.where(e >= 0, 1.0, -1.0)
                gradient = signs @ dy[k, 0:2, :]
                if direction < 0:
                    step = zero_error_step(point, e, dy[k, 0:2, :], boxes[a], radius[o, a, side, k])
                    if step is not None:
                        proposals.append(step)
            else:
                gradient = dy[k, certifier.rows[names[o]], :]
            step = gradient_step(point, gradient, boxes[a], direction, radius[o, a, side, k])
            if step is not None:
                proposals.append(step)
        if not proposals:
            break
        before = envelope.bounds.copy()
        points = np.unique(np.array(proposals), axis=0)
        study.simulate(points)
        n_simulated += len(points)
        changed = (envelope.bounds != before).transpose(0, 1, 3, 2)
        n_improved += int(changed.sum())
        largest_move = np.max(np.abs(envelope.bounds - before) / certifier.scale[:, None, None, None])
        stuck = np.zeros(changed.shape, dtype=bool)
        stuck[tuple(active.T)] = True
        stuck &= ~changed
        radius[stuck] *= SHRINK
        certifier.refresh(changed)
        if progress is not None:
            progress("local refinement", rounds, max_rounds)
        if not changed.any() or largest_move < SETTLED:
            break
    return {"rounds": rounds, "simulations": n_simulated, "improved": n_improved}


#: The zero-error search stops at this |e1| + |e2| (rad): round-off of the simulation.
ZERO_ERROR = 1e-15


def refine_zero_errors(study, certifier, boxes, levels, iterations=6, progress=None):
    """Drive the minimum of e_sum towards e1 = e2 = 0, for every instant at once.

    A chord (simplified Newton) iteration per instant: the Jacobian of (e1, e2)
    at the box's centre, from exact sensitivities, is kept while the errors
    come from fresh simulations of the iterates; the minimum-norm step keeps
    the iterate close, and it is clipped to the box.  Instants whose minimum is
    not zero (no zero-error point in the box) stop where the errors stop falling.
    Inner boxes go first: their points lie in every outer box, so an outer
    level only works on the instants its inner levels left above ``ZERO_ERROR``.

    Returns
    -------
    dict
        ``simulations`` run.
    """
    if "e_sum" not in study.outputs:
        return {"simulations": 0}
    o = study.outputs.index("e_sum")
    envelope = study.envelope
    n_simulated = 0
    for a in sorted(levels, key=lambda level: np.sum(boxes[level][:, 1] - boxes[level][:, 0])):
        box = boxes[a]
        width = box[:, 1] - box[:, 0]
        instants = np.flatnonzero(envelope.bounds[o, a, :, 0] > ZERO_ERROR)
        points = envelope.arguments[o, a, instants, 0].copy()
        # One Jacobian for every instant, at the box's centre: the chord iteration
        # needs it only roughly, and one sensitivity run replaces thousands.
        centre = box.mean(axis=1)
        certifier.sensitivities(centre[None])
        _, dy_centre = certifier.cache[centre.tobytes()]
        jacobians = dy_centre[instants, 0:2, :] * width[None, None, :]
        unique, inverse = np.unique(points, axis=0, return_inverse=True)
        _, raw = study.simulate(unique)
        n_simulated += len(unique)
        errors = raw[inverse.ravel(), instants, 0:2]
        live = np.ones(len(instants), dtype=bool)
        for iteration in range(1, iterations + 1):
            normal = np.einsum("nij,nkj->nik", jacobians[live], jacobians[live])
            solvable = np.abs(np.linalg.det(normal)) > 1e-300
            index = np.flatnonzero(live)[solvable]
            if index.size == 0:
                break
            multipliers = np.linalg.solve(normal[solvable], errors[index][..., None])[..., 0]
            steps = -np.einsum("nij,ni->nj", jacobians[index], multipliers)
            candidates = np.clip(points[index] + steps * width, box[:, 0], box[:, 1])
            unique, inverse = np.unique(candidates, axis=0, return_inverse=True)
            _, raw = study.simulate(unique)
            n_simulated += len(unique)
            new_errors = raw[inverse.ravel(), instants[index], 0:2]
            better = np.abs(new_errors).sum(axis=1) < np.abs(errors[index]).sum(axis=1)
            points[index[better]] = candidates[better]
            errors[index[better]] = new_errors[better]
            live[index[~better]] = False
            live[index[np.abs(new_errors).sum(axis=1) <= ZERO_ERROR]] = False
            if progress is not None:
                progress(f"zero-error search, alpha {a}", iteration, iterations)
    return {"simulations": n_simulated}
