"""SLSQP from the incumbent of every uncertified bound of the errors and the position (``polish_every_bound``).

Where a law leaves the robot in a limit cycle (the joint PID in the
pick-and-place example's hold after the move), the joint velocities keep
crossing zero, where the residual friction switches, and the instants of
those crossings move with the parameters: over the box each output has narrow
crests, and thousands of bounds sit next to one without being on its top.  The
predicted first-order gain does not rank them (the six misses of the
independent search on that example rank 256th to 2,915th of 9,735), the
refinement's steps cross the crests instead of following them, and the IPOPT
polish stops at its first failure; but SLSQP from the bound's own incumbent
reaches the search's value at each.  This stage runs that SLSQP for every
uncertified bound of e1, e2, x_P and y_P (``OUTPUTS``), all of them in lockstep
(``uncertainty.search.lockstep``: the value and gradient at every problem's
point in one batch of the simulator's lanes, the gradient by the adjoint), and
simulates the final points as whole runs, so every bound they better takes
them.  A polish that betters its own bound by more than ``CONTINUATION_GAIN``
of the output's peak passes its point on to the same bound at the next instant
(at both neighbouring instants from a first polish), round after round, as the
reversal stage does: the crests drift with time.

On that example it takes 88.5 s of an analysis of 145.0 s (59.2 s without it;
``python -m bench every_bound``), and on the paper preset, whose uncertified
bounds are no needles, it betters 6 of 2,641 in 42 s.  So by default
(``[analysis] polish_every_bound = "auto"``, `stage_runs`) it runs only where
the local refinement (``uncertainty.search.refine``) used all its rounds
without settling: its steps kept bettering bounds, round after round, which
they do where they cross crests instead of climbing them (every law on the
pick-and-place example; no law on the paper preset, where the refinement
settles within two rounds).  The minimum of e_sum (the zero-error stage's) and
the torques (the reversal stage's) are not part of it.
"""

import numpy as np

from uncertainty.search.envelope import RAW_ROWS
from uncertainty.search.lockstep import maximise_in_lockstep
from uncertainty.search.state import CHUNK

#: The outputs whose uncertified bounds are polished.
OUTPUTS = ("e1", "e2", "xp", "yp")
#: A polish that betters its own bound by more than this fraction of the output's peak width passes its point on
#: to the neighbouring instants.
CONTINUATION_GAIN = 1e-4
#: SLSQP's iterations at most and its tolerance on the objective (the output over its peak width).
ITERATIONS = 50
TOLERANCE = 1e-10


def stage_runs(setting, refinement):
    """Whether the stage runs: ``[analysis] polish_every_bound`` and the refinement's outcome.

    Parameters
    ----------
    setting : bool or str
        True, False or "auto" (``AnalysisSettings.polish_every_bound``).
    refinement : dict
        ``uncertainty.search.refine.refine``'s counts; "auto" runs the stage when its ``settled`` is False.

    Returns
    -------
    bool
    """
    if setting == "auto":
        return not refinement["settled"]
    if isinstance(setting, bool):
        return setting
    raise ValueError(f"polish_every_bound: expected True, False or 'auto', got {setting!r}")


def polish_every_bound(analysis, boxes, levels, uncertified, progress=None):
    """SLSQP from the incumbent of every uncertified bound of ``OUTPUTS``, continued in time where it gains.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    boxes : ndarray (n_levels, n_vars, 2)
    levels : sequence of int
        The non-degenerate alpha-levels.
    uncertified : ndarray of bool (n_outputs, n_levels, 2, n_t)
        The bounds (output, level, side, instant) left uncertified: those of ``OUTPUTS`` are polished.
    progress : callable, optional

    Returns
    -------
    dict
        ``every_bound_polishes`` (SLSQP runs), ``improved_by_every_bound_polish`` (those that bettered their own
        bound by more than ``CONTINUATION_GAIN``), ``every_bound_rounds`` (rounds of the continuation) and the mask
        (n_outputs, n_levels, n_t, 2) of the bounds that changed, ``changed``.
    """
    envelope = analysis.envelope
    before = envelope.bounds.copy()
    scale = envelope.peak_widths()
    # (output, level, side, instant, start, step): start None is the bound's incumbent; step 0 passes a gain on to
    # both neighbouring instants, -1 or +1 on in its direction.
    batch = [(o, a, side, int(k), None, 0) for o, name in enumerate(analysis.outputs) if name in OUTPUTS
             for a in levels for side in (0, 1) for k in np.flatnonzero(uncertified[o, a, side])]
    n_polished = n_improved = n_rounds = 0
    while batch:
        n_rounds += 1
        if progress is not None:
            progress(f"SLSQP on every uncertified bound, round {n_rounds}", 0, len(batch))
        gains, ends = _polish_batch(analysis, boxes, batch, scale)
        n_polished += len(batch)
        onward, queued = [], set()
        for (o, a, side, k, _, step), gain, end in zip(batch, gains, ends):
            if not gain > CONTINUATION_GAIN:
                continue
            n_improved += 1
            for direction in ((1, -1) if step == 0 else (step,)):
                bound = (o, a, side, k + direction)
                if 0 <= k + direction < envelope.bounds.shape[2] and bound not in queued:
                    queued.add(bound)
                    onward.append((*bound, end, direction))
        if progress is not None:
            progress(f"SLSQP on every uncertified bound, round {n_rounds}", len(batch), len(batch))
        batch = onward
    return {"every_bound_polishes": n_polished, "improved_by_every_bound_polish": n_improved,
            "every_bound_rounds": n_rounds, "changed": envelope.bounds != before}


def _polish_batch(analysis, boxes, batch, scale):
    """SLSQP on every bound of ``batch`` in lockstep; their final points simulated.

    Returns each bound's gain (its improvement over its bound before the batch, in peak widths) and its
    incumbent after the batch (the start of a continuation).
    """
    envelope = analysis.envelope
    o, a, side, k = (np.array([entry[i] for entry in batch]) for i in range(4))
    before = envelope.bounds[o, a, k, side].copy()
    lower, upper = boxes[a, :, 0], boxes[a, :, 1]
    width = np.where(upper > lower, upper - lower, 1.0)
    points = np.stack([envelope.arguments[o_, a_, k_, s_] if start is None else start
                       for o_, a_, s_, k_, start, _ in batch])
    starts = np.clip((points - lower) / width, 0.0, 1.0)
    bounds = [[(0.0, 0.0) if fixed else (0.0, 1.0) for fixed in row] for row in upper <= lower]
    rows = np.array([RAW_ROWS[analysis.outputs[i]] for i in o])
    weights = np.where(side == 1, 1.0, -1.0) / scale[o]

    def evaluate(problems, unit_points):
        y, gradients = analysis.instant_sensitivities(lower[problems] + unit_points * width[problems], k[problems],
                                                      rows=rows[problems])
        values = weights[problems] * y[np.arange(len(problems)), rows[problems]]
        return values, weights[problems, None] * gradients[:, 0, :] * width[problems]

    finals = maximise_in_lockstep(starts, bounds, evaluate, {"maxiter": ITERATIONS, "ftol": TOLERANCE})
    ends = lower + np.stack(finals) * width
    for _ in analysis.simulate_batches(ends[first:first + CHUNK] for first in range(0, len(ends), CHUNK)):
        pass
    gains = np.where(side == 1, 1.0, -1.0) * (envelope.bounds[o, a, k, side] - before) / scale[o]
    return gains, [envelope.arguments[o_, a_, k_, s_].copy() for o_, a_, s_, k_ in zip(o, a, side, k)]
