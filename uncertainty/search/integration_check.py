"""The discretisation error of an analysis: the schedule of RK4 substeps it runs, and its error on the bounds.

``plan`` chooses the schedule of ``substeps = "auto"`` before the search, from two
rules, on the runs of the nominal plant, the corners of the widest box and points
drawn inside it (``representative_points``):

- **stiffness**: where a joint velocity may come near zero and the plants' Coulomb
  friction differs from what the law cancels at the measured velocity (the model's, or
  nothing for the feed-forward law and without friction compensation), enough steps
  that lambda h of that uncompensated friction is at most ``STIFF_LAMBDA_H``
  (``uncertainty.simulation.step_control.stiffness_floor``).  There the runs are
  sensitive to the smallest change (the loop's negative damping near v = 0 makes
  them stick or slip), so their own error says little about the bounds', the
  extremes over many of them: the rule is set from the bounds' convergence
  measured on the paper preset (see ``STIFF_LAMBDA_H``);
- **accuracy**: elsewhere, more steps where an interval's local error exceeds its
  share of the tolerance (``uncertainty.simulation.step_control.refine_locally``).

After the search ``witness_estimate`` runs every bound's witness again with every
step halved; the change of the bounds' extremes over them is the reported
estimate.  Where a bound's witness lies in such a sensitive region, its value
moves with the step by far more than the bound does (another plant nearby takes
its place), so the estimate is an upper figure there; the benchmark
(``python -m bench integration``) measures the bounds themselves against
analyses at 16 and 32 substeps.  Everything is deterministic: the drawn points
come from the analysis' seed.
"""

import numpy as np

from uncertainty.search.envelope import output_values
from uncertainty.search.pipeline import ahead
from uncertainty.simulation import step_control

#: The corners of the widest box that choose the schedule: all of them up to this many, else this many drawn.
MAX_CORNERS = 32
#: Points drawn inside the widest box that choose the schedule too.
INTERIOR_POINTS = 24
#: lambda h of the Coulomb compensation's mismatch allowed by ``plan``'s stiffness rule.  Measured on the paper
#: preset, every bound against the same analysis at 32 substeps everywhere, as a fraction of its output's peak
#: width: 1 substep 4.3e-3, 2 5.7e-4, 4 6.5e-5, 8 4.9e-5, 16 4.9e-5 (the search's own scatter); lambda there is
#: 2.8e3 to 3.0e3 1/s, so 4 substeps are lambda h = 0.75, and this rule gave 1 to 4 substeps (mean 1.57) with
#: every bound within 6.5e-5 of the 32-substep analysis'.
STIFF_LAMBDA_H = 0.75
#: Witnesses run again at once by ``witness_estimate`` (memory: about 0.2 MB each per 1000 instants).
WITNESS_BATCH = 256
#: What the report says when the estimate exceeds the tolerance.
NOT_MET = ("the estimate is above the tolerance; it is an upper figure where witnesses lie where the Coulomb "
           "compensation makes runs stick or slip at the smallest change (docs/performance.md, Integration error)")
#: The same, with a fixed number of substeps.
NOT_MET_FIXED = ("the substeps are fixed: more of them, or [integration] substeps = \"auto\", reduce the error; "
                 + NOT_MET)


def representative_points(box, nominal, seed):
    """The plants a schedule is first chosen on: the nominal point, the corners of ``box`` (n_vars, 2) (all,
    or ``MAX_CORNERS`` drawn) and ``INTERIOR_POINTS`` drawn inside it, both with ``seed``.

    The interior points matter: a bound's witness often sits inside the box (where a joint velocity just
    stops reversing), and its stiff intervals differ from the corners'.

    Returns
    -------
    numpy.ndarray (n_points, n_vars)
    """
    box = np.asarray(box, dtype=float)
    n_vars = len(box)
    rng = np.random.default_rng(seed)
    if 2 ** n_vars <= MAX_CORNERS:
        signs = (np.arange(2 ** n_vars)[:, None] >> np.arange(n_vars)[None, :]) & 1
    else:
        signs = rng.integers(0, 2, size=(MAX_CORNERS, n_vars))
    corners = box[np.arange(n_vars), signs]
    interior = box[:, 0] + rng.random((INTERIOR_POINTS, n_vars)) * (box[:, 1] - box[:, 0])
    return np.unique(np.vstack([np.asarray(nominal, dtype=float)[None], corners, interior]), axis=0)


def plan(simulator, plants, tolerance):
    """The schedule of an analysis with ``substeps = "auto"``, chosen on ``plants``.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    plants : ndarray (n, n_parameters)
        The runs the schedule is chosen on (``representative_points``).
    tolerance : float
        The settings' ``integration_tolerance``.

    Returns
    -------
    (numpy.ndarray, dict)
        The schedule (n_steps,) and what chose it (meta.json's ``integration.plan``).
    """
    plants = np.atleast_2d(plants)
    if simulator.step_method != "rk4":
        return _plan_by_accuracy(simulator, plants, tolerance)
    states, raw = simulator.outputs(plants)
    mismatch = np.max(simulator.uncompensated_coulomb(plants), axis=0)
    stiff = step_control.stiffness_floor(simulator, states, mismatch, STIFF_LAMBDA_H)
    errors = output_values(raw, ("e1", "e2"))
    angle = float(np.min(np.max(errors.max(axis=0) - errors.min(axis=0), axis=1)))
    target = step_control.LOCAL_SHARE * tolerance * (angle if angle > 0 else 1.0)
    substeps = step_control.refine_locally(simulator, plants, stiff, target, angle if angle > 0 else 1.0,
                                           frozen=stiff > 1)
    return substeps, {"plants": len(plants), "stiff_intervals": int(np.sum(stiff > 1)),
                      "stiff_lambda_h": STIFF_LAMBDA_H, "coulomb_mismatch": mismatch.tolist(),
                      "local_target_rad": target,
                      "refined_for_accuracy": int(np.sum((substeps > stiff) & (stiff == 1)))}


def _plan_by_accuracy(simulator, plants, tolerance):
    """The schedule of a law whose step is L-stable (``step_method`` "rosenbrock2"): accuracy alone decides it.

    No stability floor: ``step_control.choose``'s rounds, with the change of e1, e2 and e_sum under one
    more halving measured against their spread over ``plants`` (the envelope the analysis will bound).
    """
    names = ("e1", "e2", "e_sum")

    def measure(outputs, finer):
        errors, errors_finer = output_values(outputs, names), output_values(finer, names)
        spread = np.max(errors.max(axis=0) - errors.min(axis=0), axis=1)  # per output, over the instants
        spread = np.where(spread > 0, spread, 1.0)
        change = np.max(np.abs(errors_finer - errors), axis=(0, 2))
        return ({name: float(c / s) for name, c, s in zip(names, change, spread)},
                {name: float(s) for name, s in zip(names, spread)}, float(spread.min()))

    chosen, report, _ = step_control.choose(simulator, plants, measure, tolerance)
    return np.asarray(chosen.substeps), {"plants": len(plants), "stiff_intervals": 0,
                                          "method": simulator.step_method, "estimate": report.estimate,
                                          "met_on_plants": report.met}


def witness_estimate(simulator, envelope, plants_of, outputs, boxes):
    """The change of every bound when the bounds' witnesses run with every step halved, per output.

    A bound is the extreme of an output over the plants simulated in its box.  Here that extreme is
    taken again over the witnesses of all bounds (the parameter vectors attaining them) run with every
    count of the analysis' schedule doubled; its change is the estimate (an upper figure where a
    witness sits where its run sticks or slips at the smallest change: another plant takes its place).

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
        The analysis' (its schedule made the bounds).
    envelope : uncertainty.search.envelope.Envelope
        The bounds and their arguments (witnesses).
    plants_of : callable
        Plant vectors (n, n_parameters) of points (n, n_vars).
    outputs : sequence of str
    boxes : ndarray (n_alpha, n_vars, 2)
        The alpha-cut boxes.

    Returns
    -------
    (dict, dict)
        Per output, the largest change of a bound as a fraction of its peak width at the widest level,
        and that width.
    """
    bounds, arguments = envelope.bounds, envelope.arguments  # (n_out, n_alpha, n_t, 2), (..., n_vars)
    n_instants = bounds.shape[2]
    flat = arguments.reshape(-1, arguments.shape[-1])
    known = np.all(np.isfinite(flat), axis=1)
    points, inverse = np.unique(flat[known], axis=0, return_inverse=True)
    instants = np.broadcast_to(np.arange(n_instants)[None, None, :, None], bounds.shape).reshape(-1)[known]
    # Each witness runs to the last instant it attains a bound at (the bound's own witness always reaches it).
    horizons = np.zeros(len(points), dtype=np.int64)
    np.maximum.at(horizons, inverse.ravel(), instants)
    finer = simulator.with_substeps(step_control.doubled(simulator.substeps))
    # With the analysis' schedule the extreme over the witnesses in a box is the bound itself (each was simulated
    # and every simulated point updates every box that holds it): only the finer runs are needed.  They run in
    # batches of similar horizons, each folded into the extremes while the next one runs, so that memory does
    # not grow with the witnesses (thousands of whole runs would take gigabytes, whose first touch alone cost
    # more than the runs).  fmin and fmax skip the NaN after a run's horizon, and their folds do not depend on
    # the order: the numbers are those of all runs at once.
    inside = np.all((points[:, None, :] >= boxes[None, :, :, 0]) & (points[:, None, :] <= boxes[None, :, :, 1]),
                    axis=2)  # (n_points, n_alpha)
    lowest = np.full(bounds.shape[:3], np.nan)
    highest = np.full(bounds.shape[:3], np.nan)
    order = np.argsort(horizons, kind="stable")
    batches = [order[start:start + WITNESS_BATCH] for start in range(0, len(order), WITNESS_BATCH)]

    def run(batch):
        return output_values(finer.outputs(plants_of(points[batch]), horizons=horizons[batch])[1], outputs)

    for batch, fine in ahead(run, batches):  # fine: (n_batch, n_out, n_t)
        for a in range(len(boxes)):
            held = fine[inside[batch, a]]
            if len(held):
                lowest[:, a] = np.fmin(lowest[:, a], np.fmin.reduce(held, axis=0))
                highest[:, a] = np.fmax(highest[:, a], np.fmax.reduce(held, axis=0))
    extremes = bounds.copy()
    occupied = np.any(inside, axis=0)  # the levels whose box holds a witness
    extremes[:, occupied] = np.stack([lowest[:, occupied], highest[:, occupied]], axis=-1)
    widths = np.max(bounds[:, 0, :, 1] - bounds[:, 0, :, 0], axis=1)
    change = np.nanmax(np.abs(extremes - bounds), axis=(1, 2, 3))
    return ({name: float(c / w) if w > 0 else 0.0 for name, c, w in zip(outputs, change, widths)},
            {name: float(w) for name, w in zip(outputs, widths)})
