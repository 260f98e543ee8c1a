"""The zero-error search: the minima of e_sum = |e1| + |e2|, mostly zero inside the box, at every instant.

A chord (simplified Newton) iteration per instant from the nominal point with
the Jacobian of (e1, e2) there, least-absolute-value steps by a linear program
where the minimum-norm step leaves the box, then Newton with the exact Jacobian
where the chord stalls, from the incumbent, from other starts and from the
neighbouring instants' minima (``refine_zero_errors``).
"""

import numpy as np

from uncertainty.search.refine_steps import steps_towards_zero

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


def _newton(analysis, box, instants, points, iterations):
    """Newton steps towards e = 0 at ``instants`` from ``points`` (exact Jacobians); returns runs made.

    Every iterate's run updates the envelope (the last one by a plain simulation).
    """
    if len(instants) == 0:
        return 0
    width = np.where(box[:, 1] > box[:, 0], box[:, 1] - box[:, 0], 1.0)
    for _ in range(iterations):
        errors, jacobians = analysis.error_sensitivities(points, instants)
        points = steps_towards_zero(points, errors, jacobians * width[None, None, :], box)
    analysis.raw_at(points, instants)
    return (iterations + 1) * len(instants)


#: A zero of (e1, e2) is looked for only where the envelopes of e1 and e2 found so far both
#: come within this fraction of their peak widths of 0.
ZERO_REACH = 0.05


def _zero_in_reach(analysis, a, instants):
    """(n,) False where e1 = e2 = 0 cannot hold in level ``a``'s box: e1's or e2's envelope is clear of 0.

    A zero of both errors needs each of them to take the value 0 in the box,
    so 0 must lie within each one's envelope; the envelopes found so far are
    inner ones, hence the margin of ``ZERO_REACH`` of their peak widths.  True
    everywhere when e1 or e2 is not an output of the analysis.
    """
    if not {"e1", "e2"} <= set(analysis.outputs):
        return np.ones(len(instants), dtype=bool)
    envelope = analysis.envelope
    reach = np.ones(len(instants), dtype=bool)
    for name in ("e1", "e2"):
        o = analysis.outputs.index(name)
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


def _continue_from_neighbours(analysis, box, o, a, instants, iterations):
    """Newton from the near-zero minima of neighbouring instants for the minima above ``MULTISTART_ABOVE``.

    Returns the runs made.
    """
    envelope = analysis.envelope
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
        n_runs += _newton(analysis, box, targets, np.vstack(origins), iterations)
        if not np.any(envelope.bounds[o, a, targets, 0] <= threshold) or \
                np.all(envelope.bounds[o, a, targets, 0] == before):
            break
    return n_runs


def refine_zero_errors(analysis, boxes, levels, iterations=4, newton_iterations=2, starts=None, start_values=None,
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
    analysis : uncertainty.search.state.AnalysisState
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
    if "e_sum" not in analysis.outputs or not levels:
        return {"simulations": 0}
    o = analysis.outputs.index("e_sum")
    envelope = analysis.envelope
    target = ZERO_ERROR * envelope.peak_widths()[o]
    centre = np.mean(boxes[levels[0]], axis=1)
    [(y_centre, dy_centre)] = [(y[0], dy[0]) for _, y, dy in analysis.sensitivity_batches([centre[None]])]
    n_simulated = 0
    for a in sorted(levels, key=lambda level: np.sum(boxes[level][:, 1] - boxes[level][:, 0])):
        box = boxes[a]
        label = f"alpha = {alpha_levels[a]:g}" if alpha_levels is not None else f"level {a}"
        width = np.where(box[:, 1] > box[:, 0], box[:, 1] - box[:, 0], 1.0)
        instants = np.flatnonzero(envelope.bounds[o, a, :, 0] > target)
        # The inner envelopes only widen, so an instant in reach now stays in reach.
        instants = instants[_zero_in_reach(analysis, a, instants)]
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
            candidates = steps_towards_zero(points[index], errors[index], jacobians[index], box)
            new_errors = analysis.raw_at(candidates, instants[index])[:, 0:2]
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
        n_simulated += _newton(analysis, box, stuck, envelope.arguments[o, a, stuck, 0].copy(), newton_iterations)
        # Where that converged to a local minimum above the certification tolerance (next
        # to a reversal the zero-error points can lie in a narrow strip beyond a switching
        # surface, on a face of the box), Newton starts again from the best of ``starts``
        # at that instant (the edge lattice).
        stuck = instants[envelope.bounds[o, a, instants, 0] > MULTISTART_ABOVE * envelope.peak_widths()[o]]
        if stuck.size and starts is not None:
            inside = np.flatnonzero(np.all((starts >= box[:, 0]) & (starts <= box[:, 1]), axis=1))
            if start_values is None:
                raw = np.concatenate([batch_raw for _, _, batch_raw in analysis.simulate_batches(
                    starts[inside[s:s + CHUNK]] for s in range(0, len(inside), CHUNK))])
                n_simulated += len(inside)
                e_sum = np.abs(raw[:, stuck, 0]) + np.abs(raw[:, stuck, 1])  # (n_starts, n_stuck)
            else:
                e_sum = start_values[inside][:, stuck]
            best = np.argsort(e_sum, axis=0, kind="stable")[:MULTISTARTS]  # (MULTISTARTS, n_stuck)
            n_simulated += _newton(analysis, box, np.tile(stuck, len(best)), starts[inside[best.ravel()]],
                                   newton_iterations)
        n_simulated += _continue_from_neighbours(analysis, box, o, a, instants, newton_iterations + 1)
        if progress is not None:
            progress(f"zero-error Newton, {label}", 1, 1)
    return {"simulations": n_simulated}
