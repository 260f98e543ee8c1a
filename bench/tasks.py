"""Benchmark of the analysis on the task examples against the paper preset (``python -m bench tasks``).

Analyses, in one process and one after the other, the paper preset and every
scenario file of ``examples/`` (but the ``study_*`` files, which are studies,
not scenarios), each by ``uncertainty.analyze`` with the settings of the file
(the command line's defaults otherwise), and prints per scenario its wall
time, its simulations and the ratio of its wall time to the preset's (the
pick-and-place example's is reported in a note of its own: the former target
of twice the preset's time is withdrawn, its hold's limit cycle being physical).

The compiled roll-outs, sensitivity kernels and IPOPT polish every scenario needs are loaded
(built once, if the cache lacks them) before anything is timed.  The machine's
load average is printed before and after: the analyses use every usable CPU,
so a busy machine stretches every time, and the ratios less than the times.

Every scenario is analysed ``REPEATS`` times, in rounds that take each scenario
once in turn, so a slow spell of the machine falls on all of them alike.  The
ratios are those of the fastest analyses (the least disturbed, as ``timeit``
reports), and the notes give those of the medians as well; the repeats of a
scenario must give the same bounds bit for bit, or the benchmark fails.
"""

import os
import pathlib
import time

import numpy as np

import uncertainty
from bench import Table
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.model.scenario_file import load
from uncertainty.search.polish import BoundPolisher
from uncertainty.simulation.sensitivity import output_sensitivities
from uncertainty.simulation.simulate import Simulator

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
#: The scenario whose ratio to the preset a note reports.
REPORTED = "pick_and_place"
#: Analyses of every scenario, in interleaved rounds; the ratios are those of the fastest.
REPEATS = 3
STAGES = ("seeds", "segments", "zero_error", "differential_evolution", "certification", "faces", "refinement",
          "polish")
STAGE_SIMULATIONS = (("segments", "segment_simulations"), ("zero_error", "zero_error_simulations"),
                     ("faces", "face_simulations"), ("refinement", "refinement_simulations"),
                     ("sensitivity runs", "sensitivity_runs"))


def scenarios():
    """[(name, scenario)]: the paper preset, then every scenario file of ``examples/`` by name."""
    files = sorted(path for path in EXAMPLES.glob("*.toml") if not path.name.startswith("study"))
    return [("paper preset", preset("paper"))] + [(path.stem, load(path)) for path in files]


def warm_up(scenario):
    """Load (or build) the kernels and the IPOPT polish an analysis of ``scenario`` runs, so that no timing
    includes a build."""
    simulator = Simulator.from_scenario(scenario)
    names = scenario.uncertain
    indices = [INDEX[name] for name in names]
    plants = np.tile(scenario.robot, (len(names) + 1, 1))
    for row, (name, number) in enumerate(scenario.fuzzy_numbers().items(), start=1):
        plants[row, INDEX[name]] = number.support[1]  # one plant off the model in each uncertain parameter
    simulator.outputs(plants)
    output_sensitivities(simulator, plants, indices)
    BoundPolisher(simulator, scenario.robot, indices)


def _load():
    return "/".join(f"{value:.1f}" for value in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"


def timed_rounds(cases, repeats):
    """Analyse every scenario ``repeats`` times, one round of all of them after another.

    Parameters
    ----------
    cases : list of (str, uncertainty.model.scenario.Scenario)
    repeats : int

    Returns
    -------
    list of (str, uncertainty.report.result.FuzzyResult, list of float)
        Per scenario, in the order of ``cases``: its name, the result of its
        first analysis and the wall seconds of every analysis.

    Raises
    ------
    RuntimeError
        When an analysis of a scenario gives other bounds than its first one.
    """
    results, seconds = [None] * len(cases), [[] for _ in cases]
    for _ in range(repeats):
        for i, (name, scenario) in enumerate(cases):
            start = time.perf_counter()
            result = uncertainty.analyze(scenario, progress=False)
            seconds[i].append(time.perf_counter() - start)
            if results[i] is None:
                results[i] = result
            elif not np.array_equal(result.bounds, results[i].bounds):
                raise RuntimeError(f"{name}: analysis {len(seconds[i])} gave other bounds than the first")
    return [(name, result, times) for (name, _), result, times in zip(cases, results, seconds)]


def run(repeats=REPEATS):
    """Analyse every scenario ``repeats`` times in this process and return the table.

    Returns
    -------
    bench.Table
    """
    started = time.perf_counter()
    cases = scenarios()
    for _, scenario in cases:
        warm_up(scenario)
    load_before = _load()
    table = Table(f"the analysis on the task examples against the paper preset (uncertainty.analyze, {repeats} "
                  f"interleaved runs each; the fastest)",
                  ("scenario", "fuzzy parameters", "alpha-levels", "instants", "simulations", "sensitivity runs",
                   "wall s", "ratio to the preset", "median wall s", "median ratio"))
    measured = timed_rounds(cases, repeats)
    paper_s = min(measured[0][2])
    paper_median = float(np.median(measured[0][2]))
    for name, result, times in measured:
        median = float(np.median(times))
        table.add_row(name, f"{len(result.uncertain)}: {', '.join(result.uncertain)}", len(result.alpha_levels),
                      len(result.t), f"{result.n_simulations:,}", f"{result.counts.get('sensitivity_runs', 0):,}",
                      f"{min(times):.1f}", f"{min(times) / paper_s:.2f}", f"{median:.1f}",
                      f"{median / paper_median:.2f}")
    notes = []
    for name, result, _ in measured:
        stages = result.counts.get("stage_seconds", {})
        counted = ", ".join(f"{stage} {result.counts[key]:,}" for stage, key in STAGE_SIMULATIONS
                            if key in result.counts)
        de = f"DE {result.counts.get('de_runs', 0)} runs, {result.counts.get('de_generations', 0)} generations"
        notes.append(f"{name}: stage seconds " + ", ".join(f"{stage} {stages[stage]:.1f}" for stage in STAGES
                                                          if stage in stages)
                     + f"; simulations: {counted}; {de}; {result.counts.get('certified', 0):,} of "
                       f"{result.counts.get('bounds', 0):,} bounds certified.")
    notes.append(f"load average (1/5/15 min) before the analyses {load_before}, after {_load()}; "
                 f"usable CPUs {len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()}.")
    notes.append("wall seconds of every analysis, in the order run: "
                 + "; ".join(f"{name} " + ", ".join(f"{t:.1f}" for t in times) for name, _, times in measured) + ".")
    ratios = {name: min(times) / paper_s for name, _, times in measured}
    medians = {name: float(np.median(times)) / paper_median for name, _, times in measured}
    if REPORTED in ratios:
        notes.append(f"{REPORTED} analyses in {ratios[REPORTED]:.2f}x the preset's time (fastest against fastest; "
                     f"medians {medians[REPORTED]:.2f}x).")
    notes.append(f"whole benchmark: {time.perf_counter() - started:.1f} s.")
    table.notes.extend(notes)
    return table


if __name__ == "__main__":
    print(run().render())
