"""Benchmark: the discretisation error of runs and analyses and what controlling it costs (``bench integration``).

Two tables.

Runs: the runs of ``tests.continuous_reference.runs`` (the paper circle with the
plant at a corner of the preset's box, the pick-and-place example, its line in a
vertical plane with feed-forward, the vertical example twice), each by
``Simulator.run`` with ``[integration] substeps = 1`` and ``"auto"``, against the
independent continuous-time reference of the tests (Lagrange-multiplier
dynamics, ``solve_ivp`` Radau, rtol 1e-10): the worst |e| error over the run as
a fraction of its peak |e|, against the tolerance 2e-4.

Analyses: the paper preset, ``examples/pick_and_place.toml`` and
``examples/vertical_via_points.toml``, analysed with
``substeps`` = 1, ``"auto"`` and 16 (every interval): the largest difference of
a bound from the 16-substep analysis' as a fraction of the output's peak width,
the error each analysis reports (``meta.json`` ``integration``), the mean
substeps and the wall time, with the ratio of ``"auto"``'s to one substep's.
The analyses run one after the other in this process; every library the timed
ones (1 and ``"auto"``) need is built (when the cache lacks it) by a first
analysis of each that is not timed.
"""

import dataclasses
import pathlib
import time

import numpy as np

import uncertainty
from bench import Table
from tests import continuous_reference

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
TOLERANCE = 2e-4
#: The fixed fine schedule the analyses are compared with.
FINE = 16


def with_substeps(scenario, substeps):
    """The scenario with ``[integration] substeps``."""
    return dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps=substeps))


def runs_table():
    """Single runs at one substep and with "auto" against the continuous reference."""
    table = Table("Single runs against the continuous-time reference: worst |e| error / peak |e| (tolerance "
                  f"{TOLERANCE:g})", ("run", "plant", "1 substep", "auto", "auto substeps mean/max",
                                      "auto s", "met"))
    for name, scenario, plant, note in continuous_reference.runs():
        reference = continuous_reference.reference_run(scenario, plant)
        peak = np.abs(reference.e).max()
        one = uncertainty.Simulator.from_scenario(with_substeps(scenario, 1)).run(plant)
        start = time.perf_counter()
        auto = uncertainty.Simulator.from_scenario(with_substeps(scenario, "auto")).run(plant)
        seconds = time.perf_counter() - start
        error = np.abs(auto.e - reference.e).max() / peak
        counts = auto.integration.substeps
        table.add_row(name, note, f"{np.abs(one.e - reference.e).max() / peak:.2e}", f"{error:.2e}",
                      f"{counts.mean():.2f}/{counts.max()}", f"{seconds:.2f}", "yes" if error <= TOLERANCE else "NO")
    table.notes += ["auto s: the run with choosing its schedule (a probe of each interval's local error, "
                    "the run again with every step halved).",
                    "Reproduce: .venv/bin/python -m bench integration"]
    return table


def analyses_table(names=None):
    """The examples analysed at one substep, "auto" and ``FINE``; bounds against ``FINE``'s.

    Parameters
    ----------
    names : sequence of str, optional
        Keys of the examples (default all: the preset, pick-and-place, vertical).
    """
    table = Table(f"Analyses: each bound against the same analysis at {FINE} substeps, as a fraction of the "
                  f"output's peak width (target {TOLERANCE:g})",
                  ("scenario", "substeps", "largest difference", "reported estimate", "mean substeps", "wall s",
                   "x one substep"))
    scenarios = {"paper preset": lambda: uncertainty.preset("paper"),
                 "pick_and_place": lambda: uncertainty.load_scenario(EXAMPLES / "pick_and_place.toml"),
                 "vertical_via_points": lambda: uncertainty.load_scenario(EXAMPLES / "vertical_via_points.toml")}
    for label, make in scenarios.items():
        if names is not None and label not in names:
            continue
        scenario = make()
        results = {}
        for substeps in (1, "auto", FINE):
            case = with_substeps(scenario, substeps)
            if substeps != FINE:  # the two timed: libraries built and loaded first, not timed
                uncertainty.analyze(case, progress=False)
            start = time.perf_counter()
            results[substeps] = (uncertainty.analyze(case, progress=False), time.perf_counter() - start)
        fine = results[FINE][0].bounds
        widths = np.max(fine[:, 0, :, 1] - fine[:, 0, :, 0], axis=1)
        for substeps, (result, seconds) in results.items():
            difference = np.max(np.abs(result.bounds - fine), axis=(1, 2, 3)) / widths
            table.add_row(label, str(substeps), f"{difference.max():.1e}",
                          f"{max(result.integration['error_estimate'].values()):.1e}",
                          f"{result.integration['substeps_mean']:.2f}", f"{seconds:.1f}",
                          f"{seconds / results[1][1]:.2f}")
    table.notes += [
        "largest difference: over every output, alpha-level, instant and side, |bound - bound at "
        f"{FINE} substeps| / the output's peak width at alpha = 0;",
        "reported estimate: what the analysis reports (meta.json integration.error_estimate, its largest): the "
        "change of the bounds' extremes over their witnesses run with every step halved;",
        f"{FINE} substeps is no exact reference where the Coulomb compensation's mismatch is stiffest (docs/"
        "performance.md, Integration error).",
        "Reproduce: .venv/bin/python -m bench integration"]
    return table


def run():
    """Both tables: the runs', then the analyses'.

    Returns
    -------
    list of bench.Table
    """
    return [runs_table(), analyses_table()]
