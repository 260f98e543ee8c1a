"""The control laws on the paper preset's fuzzy box: each kind's analysis against computed torque's.

``python -m bench controllers``.  Each kind (``[controller] kind``, docs/controllers.md) analyses
the preset (+-5 % on v1, v2, d1, d2, alpha-levels 0, 0.5, 1, ``substeps = "auto"``) once
untimed, which builds and loads its libraries, and then ``TIMED_REPEATS`` times, the kinds
interleaved so that a slow spell of the host (CPU steal) falls on all of them alike.  Repeats
must give the same bounds bit for bit, or the benchmark fails.  The ratio is the kind's time
over computed torque's, of the fastest and of the medians.  Where the time goes: the analysis'
own stage times (``counts.stage_seconds``) of its fastest repeat.
"""

import dataclasses
import time

import numpy as np

import uncertainty
from bench import Table
from uncertainty.model.settings import KIND_KEYS, ControllerSettings

TIMED_REPEATS = 3
#: Stage times shown (of ``counts.stage_seconds``), the rest summed as "other".
STAGES = ("integration", "segments", "zero_error", "differential_evolution", "certification", "polish")


def scenario_of(kind):
    """The paper preset under the controller ``kind`` with its default keys."""
    scenario = uncertainty.preset("paper")
    return dataclasses.replace(scenario, controller=ControllerSettings(kind=kind, omega_r=scenario.controller.omega_r,
                                                                       xi=scenario.controller.xi))


def run():
    """Time every kind's analysis of the preset, interleaved; the table of ratios to computed torque's."""
    kinds = tuple(KIND_KEYS)
    times, cpu, results = {kind: [] for kind in kinds}, {kind: [] for kind in kinds}, {}
    for kind in kinds:  # libraries built and loaded first, not timed
        uncertainty.analyze(scenario_of(kind), progress=False)
    for _ in range(TIMED_REPEATS):
        for kind in kinds:
            start, start_cpu = time.perf_counter(), time.process_time()
            result = uncertainty.analyze(scenario_of(kind), progress=False)
            seconds = time.perf_counter() - start
            cpu[kind].append(time.process_time() - start_cpu)
            if kind in results and not np.array_equal(result.bounds, results[kind][0].bounds):
                raise AssertionError(f"{kind}: a repeat gave other bounds")
            if kind not in results or seconds < min(times[kind]):
                results[kind] = (result, seconds)
            times[kind].append(seconds)
    table = Table("Control laws on the paper preset's fuzzy box: each analysis against computed torque's",
                  ("kind", "wall s", "x computed_torque", "median wall s", "median x", "mean substeps",
                   "cpu s", "x cpu", "simulations", "polished", "peak width e_sum mrad") + STAGES + ("other",))
    fastest, median = min(times["computed_torque"]), np.median(times["computed_torque"])
    least_cpu = min(cpu["computed_torque"])
    for kind in kinds:
        result, seconds = results[kind]
        stages = result.counts.get("stage_seconds", {})
        shown = [stages.get(stage, 0.0) for stage in STAGES]
        bounds = result.bound("e_sum", 0.0)
        table.add_row(kind, f"{seconds:.1f}", f"{seconds / fastest:.2f}", f"{np.median(times[kind]):.1f}",
                      f"{np.median(times[kind]) / median:.2f}", f"{result.integration['substeps_mean']:.2f}",
                      f"{min(cpu[kind]):.1f}", f"{min(cpu[kind]) / least_cpu:.2f}", str(result.n_simulations),
                      str(result.counts.get("polished", 0)),
                      f"{1e3 * np.max(bounds[:, 1] - bounds[:, 0]):.2f}",
                      *(f"{value:.1f}" for value in shown), f"{sum(stages.values()) - sum(shown):.1f}")
    table.notes += [
        f"wall s: the fastest of {TIMED_REPEATS} analyses per kind, interleaved, after one of each that built and "
        "loaded the libraries (repeats give the same bounds bit for bit, or the benchmark fails); median: of the "
        "same repeats; x computed_torque: over computed torque's fastest (median over median);",
        "cpu s: the process' CPU seconds (user and system, every thread), the least of the repeats; x cpu: over "
        "computed torque's least;",
        "stage columns: the fastest repeat's own stage times (meta.json counts.stage_seconds), s;",
        "feedforward cancels the reference's friction, not the measured one: the plant's whole Coulomb friction is "
        "stiff at every velocity reversal, and its roll-outs take the L-stable Rosenbrock step there and "
        "everywhere (docs/controllers.md, The stiff laws' step); mean substeps are of that step.",
        "Reproduce: .venv/bin/python -m bench controllers"]
    return table
