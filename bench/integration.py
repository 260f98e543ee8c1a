"""Benchmark: the discretisation error of runs and analyses and what controlling it costs (``bench integration``).

Four tables.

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

Separatrix: why pick-and-place's bounds at about 0.14 s are no test of the
integration.  From the witness of the 16-substep analysis' e1 lower bound at
t = 0.144 s, v1 alone is bisected to the surface beyond which the run's e1
jumps up (the plants on its near side linger at an unstable sticking motion,
the longer the closer): e1 at 0.139, 0.144 and 0.145 s against the distance to
that surface and over the last doubles next to it, at 16 and 64 substeps, next
to the analyses' bounds.
Shared witnesses: pick-and-place's bounds recomputed over one set of points (the
witnesses of its three analyses) at each analysis' schedule, which takes the
search's scatter out of the comparison.

The analyses run one after the other in this process; every library the timed
ones (1 and ``"auto"``) need is built (when the cache lacks it) by a first
analysis of each that is not timed, and then they run ``TIMED_REPEATS`` times
each, interleaved; the ratio is of the fastest (the medians beside it).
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
#: Timed analyses of one substep and of "auto" per scenario, interleaved (1, auto, 1, auto, ...) so that a slow
#: spell of the machine falls on both alike; the ratio is of the fastest of each (as ``timeit`` reports).
TIMED_REPEATS = 3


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


def analyses_table(names=None, keep=None):
    """The examples analysed at one substep, "auto" and ``FINE``; bounds against ``FINE``'s.

    Parameters
    ----------
    names : sequence of str, optional
        Keys of the examples (default all: the preset, pick-and-place, vertical).
    keep : dict, optional
        Receives pick-and-place's results, ``{substeps: FuzzyResult}`` (for ``separatrix_table``).
    """
    table = Table(f"Analyses: each bound against the same analysis at {FINE} substeps, as a fraction of the "
                  f"output's peak width (target {TOLERANCE:g})",
                  ("scenario", "substeps", "largest difference", "reported estimate", "mean substeps", "wall s",
                   "x one substep", "median wall s", "median x"))
    scenarios = {"paper preset": lambda: uncertainty.preset("paper"),
                 "pick_and_place": lambda: uncertainty.load_scenario(EXAMPLES / "pick_and_place.toml"),
                 "vertical_via_points": lambda: uncertainty.load_scenario(EXAMPLES / "vertical_via_points.toml")}
    for label, make in scenarios.items():
        if names is not None and label not in names:
            continue
        scenario = make()
        results, times = {}, {1: [], "auto": []}
        for substeps in times:  # libraries built and loaded first, not timed
            uncertainty.analyze(with_substeps(scenario, substeps), progress=False)
        for _ in range(TIMED_REPEATS):
            for substeps in times:
                start = time.perf_counter()
                result = uncertainty.analyze(with_substeps(scenario, substeps), progress=False)
                times[substeps].append(time.perf_counter() - start)
                if substeps in results and not np.array_equal(result.bounds, results[substeps][0].bounds):
                    raise AssertionError(f"{label}, substeps {substeps}: a repeat gave other bounds")
                results[substeps] = (result, min(times[substeps]))
        start = time.perf_counter()
        fine_result = uncertainty.analyze(with_substeps(scenario, FINE), progress=False)
        times[FINE] = [time.perf_counter() - start]
        results[FINE] = (fine_result, times[FINE][0])
        if keep is not None and label == "pick_and_place":
            keep.update({substeps: result for substeps, (result, _) in results.items()})
        fine = results[FINE][0].bounds
        widths = np.max(fine[:, 0, :, 1] - fine[:, 0, :, 0], axis=1)
        for substeps, (result, seconds) in results.items():
            difference = np.max(np.abs(result.bounds - fine), axis=(1, 2, 3)) / widths
            table.add_row(label, str(substeps), f"{difference.max():.1e}",
                          f"{max(result.integration['error_estimate'].values()):.1e}",
                          f"{result.integration['substeps_mean']:.2f}", f"{seconds:.1f}",
                          f"{seconds / results[1][1]:.2f}", f"{np.median(times[substeps]):.1f}",
                          f"{np.median(times[substeps]) / np.median(times[1]):.2f}")
    table.notes += [
        f"wall s: the fastest of {TIMED_REPEATS} analyses of one substep and of auto, interleaved, after one of "
        f"each that built and loaded the libraries (repeats give the same bounds bit for bit, or the benchmark "
        f"fails); {FINE} substeps once; median: of the same repeats;",
        "largest difference: over every output, alpha-level, instant and side, |bound - bound at "
        f"{FINE} substeps| / the output's peak width at alpha = 0;",
        "reported estimate: what the analysis reports (meta.json integration.error_estimate, its largest): the "
        "change of the bounds' extremes over their witnesses run with every step halved;",
        f"{FINE} substeps is no exact reference where the Coulomb compensation's mismatch is stiffest (docs/"
        "performance.md, Integration error).",
        "Reproduce: .venv/bin/python -m bench integration"]
    return table


#: The instants (output index) the separatrix table reports: before, at and after the analyses' largest difference.
SEPARATRIX_INSTANTS = (139, 144, 145)
#: Bisection steps to the surface from a bracket of 1e-8 of v1: then the last bits of v1.
BISECTIONS = 40
#: Relative distances from the surface the table reports, and how many doubles of v1 next to it it runs.
DISTANCES = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)
LAST_DOUBLES = 64


class _AlongV1:
    """e1 of pick-and-place runs at a point with v1 replaced, at a fixed number of substeps."""

    def __init__(self, scenario, point, substeps, horizon):
        from uncertainty.model.parameters import INDEX
        names = list(scenario.require_uncertain())
        self.v1 = names.index("v1")
        self.point, self.horizon = np.asarray(point, dtype=float), horizon
        self.indices = [INDEX[name] for name in names]
        self.robot = np.asarray(scenario.robot, dtype=float)
        self.simulator = uncertainty.Simulator.from_scenario(
            scenario, substeps=np.full(scenario.simulation.n_steps, substeps))

    def __call__(self, v1_values):
        """e1 (n, horizon + 1) with v1 = each of ``v1_values``."""
        from uncertainty.search.envelope import output_values
        points = np.tile(self.point, (len(v1_values), 1))
        points[:, self.v1] = v1_values
        plants = np.tile(self.robot, (len(points), 1))
        plants[:, self.indices] = points
        raw = self.simulator.outputs(plants, horizons=np.full(len(points), self.horizon))[1]
        return output_values(raw, ["e1"])[:, 0, :self.horizon + 1]


def separatrix_table(analyses):
    """e1 along v1 near the surface where a pick-and-place run's e1 jumps (see the module).

    Parameters
    ----------
    analyses : dict
        ``{substeps: FuzzyResult}`` of the pick-and-place analyses (``analyses_table(keep=...)``); the
        other parameters are those of ``FINE``'s witness of e1's lower bound at alpha = 0 and instant
        ``SEPARATRIX_INSTANTS[1]``.
    """
    fine = analyses[FINE]
    scenario = uncertainty.load_scenario(EXAMPLES / "pick_and_place.toml")
    width = np.max(fine.bounds[0, 0, :, 1] - fine.bounds[0, 0, :, 0])
    k_mid = SEPARATRIX_INSTANTS[1]
    witness = fine.arguments[0, 0, k_mid, 0]
    horizon = max(SEPARATRIX_INSTANTS) + 1
    table = Table(f"Pick-and-place: e1 / its peak width near the sticking separatrix in v1 (the other parameters at "
                  f"the {FINE}-substep analysis' witness of e1's lower bound at t = {k_mid} ms)",
                  ("substeps", "v1 from the surface (relative)", *(f"e1 at {k} ms" for k in SEPARATRIX_INSTANTS)))

    def cells(rows):
        return [f"{rows[:, k].min() / width:+.4f}" if len(rows) == 1 else
                f"{rows[:, k].min() / width:+.4f} .. {rows[:, k].max() / width:+.4f}" for k in SEPARATRIX_INSTANTS]

    for substeps in (FINE, 64):
        along = _AlongV1(scenario, witness, substeps, horizon)
        v1 = witness[along.v1]
        # The surface moves with the step: bracket it by the largest jump of a scan around the witness.
        scan = v1 * (1 + np.linspace(-1e-6, 1e-6, 201))
        values = along(scan)[:, k_mid]
        j = int(np.argmax(np.abs(np.diff(values))))
        near, far = (scan[j], scan[j + 1]) if values[j] < values[j + 1] else (scan[j + 1], scan[j])
        for _ in range(BISECTIONS):  # keep the side whose value is the lower: the near side of the jump
            middle = 0.5 * (near + far)
            pair = along(np.array([middle, near]))[:, k_mid]
            near, far = (middle, far) if pair[0] <= pair[1] else (near, middle)
        inward = np.sign(near - far)
        for distance in DISTANCES:
            table.add_row(str(substeps), f"{distance:.0e}", *cells(along(np.array([near * (1 + inward * distance)]))))
        last = [near]
        for _ in range(LAST_DOUBLES - 1):
            last.append(np.nextafter(last[-1], near + inward))
        table.add_row(str(substeps), f"its last {LAST_DOUBLES} doubles", *cells(along(np.array(last))))
    for substeps, result in analyses.items():
        table.add_row(f"analysis, {substeps}", "(its bound)",
                      *(f"{result.bounds[0, 0, k, 0] / width:+.4f}" for k in SEPARATRIX_INSTANTS))
    table.notes += [
        "Nearer the surface a run lingers longer at an unstable sticking motion and e1 keeps falling toward a "
        "limit, by smaller steps per factor 100 in the distance, down to the last doubles of v1, where the bits "
        "decide (the range over them); 16 and 64 substeps agree to the digits shown down to 1e-10 from the "
        "surface, and the analyses' witnesses lie among those last doubles.  The bounds at these instants are "
        "infima over the surface, below what a double reaches: analyses differ there by the lottery of the last bits "
        "(about 2e-3 of the width), whatever their integration.",
        "Reproduce: .venv/bin/python -m bench integration"]
    return table


#: Instants (output index) of pick-and-place's bounds on the sticking separatrix (``separatrix_table``).
SEPARATRIX_WINDOW = (105, 155)


def shared_witnesses_table(analyses):
    """Pick-and-place's analyses with the search's scatter taken out: every analysis' bounds recomputed as
    the extremes over one shared set of points (the witnesses of all of them) run at each one's schedule.

    Parameters
    ----------
    analyses : dict
        ``{substeps: FuzzyResult}`` as ``separatrix_table``'s.
    """
    from uncertainty.model.parameters import INDEX
    from uncertainty.search.envelope import output_values
    scenario = uncertainty.load_scenario(EXAMPLES / "pick_and_place.toml")
    names = list(scenario.require_uncertain())
    points = np.concatenate([result.arguments.reshape(-1, len(names)) for result in analyses.values()])
    points = np.unique(points[np.all(np.isfinite(points), axis=1)], axis=0)
    plants = np.tile(scenario.robot, (len(points), 1))
    plants[:, [INDEX[name] for name in names]] = points
    fine = analyses[FINE]
    boxes = fine.boxes
    inside = [np.all((points >= box[:, 0]) & (points <= box[:, 1]), axis=1) for box in boxes]
    shared = {}
    for substeps, result in analyses.items():
        simulator = uncertainty.Simulator.from_scenario(scenario, substeps=result.substeps)
        values = output_values(simulator.outputs(plants)[1], result.outputs)
        shared[substeps] = np.stack([np.stack([values[held].min(axis=0), values[held].max(axis=0)], axis=-1)
                                     for held in inside], axis=1)  # (n_out, n_alpha, n_t, 2)
    widths = np.max(fine.bounds[:, 0, :, 1] - fine.bounds[:, 0, :, 0], axis=1)[:, None, None, None]
    outside = np.ones(fine.bounds.shape[2], dtype=bool)
    outside[slice(*SEPARATRIX_WINDOW)] = False
    table = Table(f"Pick-and-place: bounds over the {len(points)} witnesses of its analyses together, run at each "
                  f"analysis' schedule, against {FINE} substeps' (a fraction of the peak width; target {TOLERANCE:g})",
                  ("substeps", "largest difference", f"outside t = {SEPARATRIX_WINDOW[0]}-{SEPARATRIX_WINDOW[1]} ms",
                   "the analysis' own bounds, largest difference"))
    for substeps, result in analyses.items():
        difference = np.abs(shared[substeps] - shared[FINE]) / widths
        own = np.abs(result.bounds - fine.bounds) / widths
        table.add_row(str(substeps), f"{difference.max():.1e}", f"{difference[:, :, outside].max():.1e}",
                      f"{own.max():.1e}")
    table.notes += [
        "Over one set of points the search's scatter is gone (the analyses find different witnesses where the "
        "landscape is flat or rugged); what is left is the integration's, and inside the window the last bits' "
        "lottery of the separatrix (the previous table).  The points are the analyses' own: this measures the "
        "integration, not the search.",
        "Reproduce: .venv/bin/python -m bench integration"]
    return table


def run():
    """The four tables: the runs', the analyses', pick-and-place's separatrix and shared witnesses.

    Returns
    -------
    list of bench.Table
    """
    analyses = {}
    return [runs_table(), analyses_table(keep=analyses), separatrix_table(analyses),
            shared_witnesses_table(analyses)]
