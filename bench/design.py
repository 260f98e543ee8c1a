"""Benchmark of robust design: the optimiser against a sweep, and the cost of a design run per evaluation.

1. One variable, one objective on the paper preset's fuzzy box: omega_r in [30, 150] rad/s, minimising
   the alpha = 0 worst case of e_sum.  A 25-point ``fivebar study`` sweep of the range (5 rad/s apart)
   against ``uncertainty.design`` (pattern search, at most 25 evaluations), each in a directory of its
   own so that neither reuses the other's analyses.
2. The example ``examples/design_pick_and_place.toml`` (NSGA-II over omega_r, xi and the controller's
   kind), its budget cut to two generations of its population: its wall time per evaluation against
   one analysis of its base design (the same criteria's levels and outputs), serial (on the default
   simulation threads, and on one) and on 2 local processes, with the numbers of the runs compared.

Every kernel is built before anything is timed.
"""

import multiprocessing
import pathlib
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import tomllib

from bench import Table
from uncertainty.designs import description as design_description
from uncertainty.designs import evaluations as design_evaluations
from uncertainty.designs.run import design
from uncertainty.search.analysis import analyze
from uncertainty.studies import description as study_description
from uncertainty.studies.run import study

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "design_pick_and_place.toml"
N_WORKERS = 2
SWEEP_POINTS = 25
ONE_VARIABLE = {
    "variables": {"controller.omega_r": [30, 150]},
    "objectives": {"worst": {"output": "e_sum", "alpha": 0.0, "statistic": "max_upper"}},
    "optimiser": {"evaluations": SWEEP_POINTS},
}


def _sweep_against_design():
    described = design_description.from_dict(ONE_VARIABLE)
    omegas = np.linspace(30.0, 150.0, SWEEP_POINTS)
    criterion = described.objectives[0]
    sweep = study_description.from_dict({"base": described.scenario_settings({}),
                                         "sweep": {"controller.omega_r": omegas.tolist()}})
    analyze(sweep.cases[0].scenario, progress=False)  # the kernels, before anything is timed
    start = time.perf_counter()
    swept = study(sweep, progress=False)
    sweep_s = time.perf_counter() - start
    values = np.array([criterion.value(swept["bounds"].isel(case=k)) for k in range(len(omegas))])
    with tempfile.TemporaryDirectory(prefix="fivebar-bench-design-") as tmp:
        start = time.perf_counter()
        outcome = design(described, directory=pathlib.Path(tmp) / "design", progress=False, full_analyses=False)
        design_s = time.perf_counter() - start
    best = outcome.rows[outcome.best]
    found = best.criteria[criterion.name]
    k = int(np.argmin(values))
    analyses = outcome.counts["computed"] + (outcome.base.status == "computed")
    table = Table("One variable (omega_r in [30, 150] rad/s), one objective (alpha = 0 worst e_sum), the paper "
                  "preset's box: pattern search against a 25-point sweep",
                  ("search", "analyses", "best omega_r rad/s", "worst e_sum mrad", "wall s"))
    table.add_row(f"sweep, {SWEEP_POINTS} points {omegas[1] - omegas[0]:g} rad/s apart", len(omegas),
                  f"{omegas[k]:.4g}", f"{1e3 * values[k]:.6f}", f"{sweep_s:.1f}")
    table.add_row(f"design, pattern search ({len(outcome.rows) - 1} evaluations asked)", analyses,
                  f"{best.values['controller.omega_r']:.4g}", f"{1e3 * found:.6f}", f"{design_s:.1f}")
    as_good = found <= values[k]
    near = abs(best.values["controller.omega_r"] - omegas[k]) <= omegas[1] - omegas[0]
    table.notes += [
        f"the design's best is {'at least as good as' if as_good else 'WORSE THAN'} the sweep's "
        f"({found / values[k]:.6f} of it) and {'within' if near else 'NOT within'} one sweep step of its omega_r",
        f"the objective over the sweep: {1e3 * values.min():.4f} to {1e3 * values.max():.4f} mrad",
    ]
    return table


def _example(evaluations):
    settings = tomllib.loads(EXAMPLE.read_text())
    settings["optimiser"]["evaluations"] = evaluations
    return design_description.from_dict(settings, base_dir=EXAMPLE.parent, source=str(EXAMPLE))


def _timed_design(described, executor=None, threads=None):
    with tempfile.TemporaryDirectory(prefix="fivebar-bench-design-") as tmp:
        start = time.perf_counter()
        outcome = design(described, executor, directory=pathlib.Path(tmp) / "design", progress=False,
                         threads_per_case=threads, full_analyses=False)
        return time.perf_counter() - start, outcome


def _example_speed():
    probe = _example(1)
    population = probe.optimiser.population
    described = _example(2 * population)
    base = design_evaluations.prepare(described, {}, 20).scenario
    for kind in ("computed_torque", "pid", "passivity", "sliding_mode"):  # the kernels, before anything is timed
        prepared = design_evaluations.prepare(described, {"controller.kind": kind}, 20)
        analyze(prepared.scenario, progress=False, polish_budget=0)
    start = time.perf_counter()
    analyze(base, progress=False)
    base_s = time.perf_counter() - start
    serial_s, serial = _timed_design(described)
    single_s, single = _timed_design(described, threads=1)
    with ProcessPoolExecutor(N_WORKERS, mp_context=multiprocessing.get_context("spawn")) as pool:
        parallel_s, parallel = _timed_design(described, pool, threads=1)
    same = all([row.values for row in serial.rows] == [row.values for row in other.rows]
               and all(one.criteria == two.criteria for one, two in zip(serial.rows, other.rows))
               for other in (single, parallel))
    n = len(serial.rows) - 1
    analysed = {row.case_id: row.wall_s for row in serial.rows if row.status == "computed"}
    own = sum(analysed.values())
    table = Table(f"The example design (examples/design_pick_and_place.toml, its budget cut to {n} evaluations: "
                  f"two generations of {population}), serial and on {N_WORKERS} local processes",
                  ("run", "wall s", "wall s / evaluation", "/ one analysis of the base", "serial / this",
                   "serial 1 thread / this"))
    table.add_row("one analysis of the base design (alpha = 0; e_sum, tau1, tau2)", f"{base_s:.1f}", "", "1.00", "",
                  "")
    for name, seconds in (("design, serial in this process (default threads)", serial_s),
                          ("design, serial, 1 simulation thread", single_s),
                          (f"design, {N_WORKERS} local processes, 1 thread each", parallel_s)):
        table.add_row(name, f"{seconds:.1f}", f"{seconds / n:.1f}", f"{seconds / n / base_s:.2f}",
                      f"{serial_s / seconds:.2f}", f"{single_s / seconds:.2f}")
    table.notes += [
        f"{n} evaluations asked, {len(analysed)} analyses (the base design's included; "
        f"{serial.counts['repeat']} repeats); the serial run's analyses took {own:.1f} s of its {serial_s:.1f} s: "
        f"the optimiser and the bookkeeping {serial_s - own:.1f} s ({serial_s / own:.3f}x the analyses alone)",
        "the base analysis and the default serial run simulate on every usable CPU (lane threads), so on this "
        f"{N_WORKERS}-core machine the processes can gain over them only what the lane threads leave idle",
        "the designs' analyses cost more or less than the base's as the kind and gains change (pid and sliding "
        "mode cost more than computed torque, examples/controllers.toml)",
        f"numbers: {'the same designs and criteria in all three runs' if same else 'DIFFERENT designs or criteria'}",
        "reproduce: python -m bench design",
    ]
    return table


def run():
    """Both benchmarks; returns their tables.

    Returns
    -------
    list of bench.Table
    """
    return [_sweep_against_design(), _example_speed()]
