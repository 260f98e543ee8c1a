"""An independent search of an example's extremes, to check an analysis' bounds against (slow tests).

It shares nothing with the analysis but the simulator, at chosen instants of
the alpha = 0 box:

* a full-factorial grid of ``POINTS_PER_VARIABLE`` points per uncertain
  variable over the box (its edges and corners included), simulated in batches;
* bounded Nelder-Mead (scipy) from the ``STARTS`` best grid points of every
  problem (output, instant, max or min), in unit coordinates of the box, all
  problems in lockstep so that each round of evaluations is one batch.

The instants: the fixed ones a test names, the instant the joint speeds reach
the Coulomb smoothing velocity, and those where the grid's interior beats its
own points on the box edges by most (where extremes lie off the edges).
"""

import itertools
import threading

import numpy as np
from scipy.optimize import minimize

from uncertainty.model.parameters import INDEX
from uncertainty.simulation.simulate import Simulator

OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
POINTS_PER_VARIABLE = 7
STARTS = 3
BATCH = 512


#: Column of each output in the roll-out's raw outputs (e1, e2, xp, yp, tau1, tau2); e_sum is |e1| + |e2|.
RAW_COLUMNS = {"e1": 0, "e2": 1, "xp": 2, "yp": 3, "tau1": 4, "tau2": 5}


def outputs_of(raw, names=OUTPUTS):
    """(n, n_t, len(names)): the outputs ``names`` from the roll-out's (e1, e2, xp, yp, tau1, tau2)."""
    return np.stack([np.abs(raw[..., 0]) + np.abs(raw[..., 1]) if name == "e_sum" else raw[..., RAW_COLUMNS[name]]
                     for name in names], axis=-1)


class Problem:
    """The example's simulator and its alpha = 0 box, in unit coordinates.

    ``substeps``: the RK4 steps of each output interval (the analysed result's
    schedule, which ``"auto"`` chose); default the scenario's fixed count.
    ``outputs``: the outputs searched (default ``OUTPUTS``).
    """

    def __init__(self, scenario, substeps=None, outputs=OUTPUTS):
        self.scenario = scenario
        self.output_names = tuple(outputs)
        self.simulator = Simulator.from_scenario(scenario, substeps=substeps)
        numbers = scenario.fuzzy_numbers()
        self.names = tuple(numbers)
        self.box = np.array([numbers[name].support for name in self.names])
        self.indices = [INDEX[name] for name in self.names]

    def outputs(self, unit_points):
        plants = np.tile(self.scenario.robot, (len(unit_points), 1))
        plants[:, self.indices] = self.box[:, 0] + np.asarray(unit_points) * (self.box[:, 1] - self.box[:, 0])
        return outputs_of(self.simulator.outputs(plants)[1], self.output_names)


def grid_search(problem, points_per_variable=POINTS_PER_VARIABLE, starts=STARTS):
    """Max and min of every output at every instant over the grid, over its edge points, and the best starts.

    Returns
    -------
    dict
        ``max``, ``min``, ``edge_max``, ``edge_min`` (n_t, n_outputs); ``best_max``,
        ``best_min`` (starts, n_t, n_outputs) grid indices of the best points, best first;
        ``grid`` (n_grid, n_vars) unit points.
    """
    n = len(problem.names)
    levels = np.linspace(0.0, 1.0, points_per_variable)
    grid = np.array(list(itertools.product(levels, repeat=n)))
    on_edge = np.sum((grid == 0.0) | (grid == 1.0), axis=1) >= n - 1
    n_t, n_out = len(problem.simulator.times), len(problem.output_names)
    found = {key: np.full((n_t, n_out), np.inf if "min" in key else -np.inf)
             for key in ("max", "min", "edge_max", "edge_min")}
    top = {side: (np.full((starts, n_t, n_out), -np.inf), np.zeros((starts, n_t, n_out), dtype=int))
           for side in ("max", "min")}
    for start in range(0, len(grid), BATCH):
        values = problem.outputs(grid[start:start + BATCH])  # (m, n_t, n_outputs)
        edge = values[on_edge[start:start + BATCH]]
        found["max"] = np.maximum(found["max"], values.max(axis=0))
        found["min"] = np.minimum(found["min"], values.min(axis=0))
        if len(edge):
            found["edge_max"] = np.maximum(found["edge_max"], edge.max(axis=0))
            found["edge_min"] = np.minimum(found["edge_min"], edge.min(axis=0))
        index = np.broadcast_to(np.arange(start, start + len(values))[:, None, None], values.shape)
        for side, sign in (("max", 1.0), ("min", -1.0)):
            best, best_index = top[side]
            merged = np.concatenate([best, sign * values])
            merged_index = np.concatenate([best_index, index])
            order = np.argsort(-merged, axis=0, kind="stable")[:starts]
            top[side] = (np.take_along_axis(merged, order, axis=0), np.take_along_axis(merged_index, order, axis=0))
    return {**found, "best_max": top["max"][1], "best_min": top["min"][1], "grid": grid}


def lockstep_nelder_mead(problem, tasks, max_evaluations=600):
    """Bounded Nelder-Mead on every task at once; every round of evaluations is one batch.

    Parameters
    ----------
    tasks : list of (start, instant, output, sign)
        A unit start point, the instant index, the output index and +1 (max) or -1 (min).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The best value of each task's output found (in the output's unit), (n_tasks,),
        and the unit point where it was found, (n_tasks, n_vars).
    """
    condition = threading.Condition()
    pending = []
    state = {"active": len(tasks)}
    best = np.array([-sign * np.inf for _, _, _, sign in tasks])
    best_points = np.array([start for start, _, _, _ in tasks], dtype=float)
    errors = []

    def objective(u, task):
        slot = {}
        with condition:
            pending.append((np.clip(u, 0.0, 1.0), task, slot))
            condition.notify_all()
            while "value" not in slot:
                condition.wait()
        return slot["value"]

    def run(i, start, instant, output, sign):
        try:
            n = len(start)
            inward = np.where(start + 1.0 / (POINTS_PER_VARIABLE - 1) <= 1.0, 1.0, -1.0) / (POINTS_PER_VARIABLE - 1)
            simplex = np.vstack([start, start + np.diag(inward)])
            minimize(objective, start, args=(i,), method="Nelder-Mead", bounds=[(0.0, 1.0)] * n,
                     options={"initial_simplex": simplex, "xatol": 1e-9, "fatol": 1e-12, "maxfev": max_evaluations})
        except BaseException as error:  # re-raised in the caller's thread
            errors.append(error)
        finally:
            with condition:
                state["active"] -= 1
                condition.notify_all()

    threads = [threading.Thread(target=run, args=(i, *task), daemon=True) for i, task in enumerate(tasks)]
    for thread in threads:
        thread.start()
    with condition:
        while True:
            while len(pending) < state["active"]:
                condition.wait()
            if not pending:
                break
            batch, pending[:] = list(pending), []
            values = problem.outputs(np.array([u for u, _, _ in batch]))
            for row, (u, i, slot) in enumerate(batch):
                _, instant, output, sign = tasks[i]
                value = values[row, instant, output]
                if sign * value > sign * best[i]:
                    best[i], best_points[i] = value, u
                slot["value"] = -sign * value
            condition.notify_all()
    for thread in threads:
        thread.join()
    if errors:
        raise errors[0]
    return best, best_points


def choose_instants(problem, grid, fixed_s, n_from_gaps):
    """The fixed instants, the one where the joint speeds reach the smoothing velocity, and the widest gaps."""
    dt = problem.scenario.simulation.dt
    speeds = np.abs(problem.simulator.reference_outputs[2:4]).max(axis=0)
    onset = int(np.argmax(speeds >= problem.scenario.simulation.coulomb_smoothing))
    fixed = sorted({round(t / dt) for t in fixed_s} | {onset})
    peak = np.max(grid["max"] - grid["min"], axis=0)
    gaps = np.maximum((grid["max"] - grid["edge_max"]) / peak, (grid["edge_min"] - grid["min"]) / peak)
    if "e_sum" in problem.output_names:  # e_sum: its maxima only
        o = problem.output_names.index("e_sum")
        gaps[:, o] = (grid["max"][:, o] - grid["edge_max"][:, o]) / peak[o]
    gap = gaps.max(axis=1)
    chosen = list(fixed)
    for k in np.argsort(-gap, kind="stable"):
        if len(chosen) == len(fixed) + n_from_gaps:
            break
        if all(abs(int(k) - c) >= 5 for c in chosen):
            chosen.append(int(k))
    return np.array(sorted(chosen)), onset, gap


def search(scenario, result, fixed_s, n_from_gaps, max_evaluations=600, outputs=OUTPUTS):
    """The grid and the Nelder-Mead searches at the chosen instants; what ``bound_misses`` compares.

    ``fixed_s`` are instants in seconds, ``n_from_gaps`` how many are added where
    the grid's interior beats its edges by most, ``max_evaluations`` each
    Nelder-Mead search's budget.  The runs take the result's RK4 schedule
    (``result.substeps``): the search is of the same discretised model.
    ``outputs`` are those searched (each among the result's).

    Returns
    -------
    dict
        ``result``, ``problem``, ``instants``, ``onset``, ``gap``; ``true_max``,
        ``true_min`` (n_instants, n_outputs) the best values found, ``argmax``,
        ``argmin`` (n_instants, n_outputs, n_vars) their unit points; ``grid``.
    """
    problem = Problem(scenario, substeps=result.substeps, outputs=outputs)
    grid = grid_search(problem)
    instants, onset, gap = choose_instants(problem, grid, fixed_s, n_from_gaps)
    tasks = []
    for k in instants:
        for o in range(len(problem.output_names)):
            for sign, side in ((1.0, "max"), (-1.0, "min")):
                for s in range(STARTS):
                    tasks.append((grid["grid"][grid[f"best_{side}"][s, k, o]], int(k), o, sign))
    found, points = lockstep_nelder_mead(problem, tasks, max_evaluations)
    true = {1.0: grid["max"][instants].copy(), -1.0: grid["min"][instants].copy()}
    where = {sign: grid["grid"][grid[f"best_{side}"][0, instants]] for sign, side in ((1.0, "max"), (-1.0, "min"))}
    for (_, k, o, sign), value, point in zip(tasks, found, points):
        j = int(np.searchsorted(instants, k))
        if sign * value > sign * true[sign][j, o]:
            true[sign][j, o], where[sign][j, o] = value, point
    return {"scenario": scenario, "result": result, "problem": problem, "instants": instants, "onset": onset,
            "gap": gap, "true_max": true[1.0], "true_min": true[-1.0], "argmax": where[1.0], "argmin": where[-1.0],
            "grid": grid}


def bound_misses(searched, tolerance, clearly_above_zero):
    """How far the search beats each bound at its instants, as fractions of the output's peak; printed.

    A minimum of e_sum is compared only where the search finds it above
    ``clearly_above_zero`` of the peak (elsewhere both are 0 to within the
    search's resolution).

    Returns
    -------
    dict
        (output, "max" or "min") -> (n_instants,) misses, -inf where not compared.
    """
    result, problem, instants = searched["result"], searched["problem"], searched["instants"]
    t = result.t[instants]
    width = problem.box[:, 1] - problem.box[:, 0]
    print(f"\ninstants (s): {np.array2string(t, precision=3, separator=', ')}; the joint speeds reach the smoothing "
          f"velocity at t = {result.t[searched['onset']]:.3f} s; unit points in the order {', '.join(problem.names)}")
    misses = {}
    for o, name in enumerate(problem.output_names):
        bounds = result.bound(name, 0.0)
        peak = np.max(bounds[:, 1] - bounds[:, 0])
        informative = np.ones(len(instants), dtype=bool)
        if name == "e_sum":
            informative = searched["true_min"][:, o] > clearly_above_zero * peak
        for side, sign, key in ((1, 1.0, "max"), (0, -1.0, "min")):
            miss = sign * (searched[f"true_{key}"][:, o] - bounds[instants, side]) / peak
            if side == 0:
                miss = np.where(informative, miss, -np.inf)
            misses[name, key] = miss
            if not np.isfinite(miss).any():
                print(f"{name:6s} {key}: no informative instant (the search finds it at most "
                      f"{clearly_above_zero:g} of the peak above 0 everywhere)")
                continue
            j = int(np.argmax(miss))
            a = result.alpha_levels.index(0.0)
            analysis_point = (result.arguments[result.outputs.index(name), a, instants[j], side]
                              - problem.box[:, 0]) / width
            print(f"{name:6s} {key}: missed by at most {miss[j]:+.2e} of the peak {peak:.3e} (t = {t[j]:.3f} s; "
                  f"search at {np.array2string(searched[f'arg{key}'][j, o], precision=4)}, analysis at "
                  f"{np.array2string(analysis_point, precision=4)}); {int(np.sum(miss > tolerance))} of "
                  f"{int(np.isfinite(miss).sum())} instants beyond {tolerance:g}; the search short of the analysis "
                  f"by up to {-miss[np.isfinite(miss)].min():.2e}")
    return misses


def grid_misses(searched, outputs, tolerance, clearly_above_zero):
    """How far the grid's points lie beyond each output's bounds at any instant, as fractions of its peak; printed.

    A minimum of e_sum is compared only where the grid finds it above ``clearly_above_zero`` of the peak.

    Returns
    -------
    dict
        output -> the largest miss over the instants and both sides.
    """
    result, grid = searched["result"], searched["grid"]
    worst = {}
    for o, name in enumerate(outputs):
        bounds = result.bound(name, 0.0)
        peak = np.max(bounds[:, 1] - bounds[:, 0])
        above = (grid["max"][:, o] - bounds[:, 1]) / peak
        below = (bounds[:, 0] - grid["min"][:, o]) / peak
        if name == "e_sum":
            below = np.where(grid["min"][:, o] > clearly_above_zero * peak, below, -np.inf)
        print(f"{name:6s} grid beyond the upper bound by at most {above.max():+.2e} of the peak {peak:.3e} "
              f"(t = {result.t[np.argmax(above)]:.3f} s, {int(np.sum(above > tolerance))} instants beyond "
              f"{tolerance:g}), below the lower by {below.max():+.2e} (t = {result.t[np.argmax(below)]:.3f} s, "
              f"{int(np.sum(below > tolerance))} instants)")
        worst[name] = max(above.max(), below.max())
    return worst
