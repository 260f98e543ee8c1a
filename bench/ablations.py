"""What each stage of the analysis buys, on the paper preset, against the independent reference.

Each row is one ``uncertainty.analyze`` run of the paper preset with one change:
stages switched off (the internal ``stages`` keyword of ``analyze``) or the
Differential Evolution run for 1 or for all 100 generations (``[analysis]
generations``, ``stall_generations``).  Its bounds are rated against the reference
envelope of ``bench.reference`` (which shares nothing with the analysis but the
simulator): a bound's error is how far the reference beats it, relative to the
reference's peak width for that output and level, over alpha = 0 and 0.5.  The
minima of e_sum get a column of their own (the segment bisection does not search
them; the zero-error search does).

The notes add what the rows alone do not show: how the two DE variants compare
bound by bound, the peak memory of a process that runs only the analysis, and
two checks of the switching surface that shapes the e_sum maximum at t = 0.948 s
(how far tiny perturbations of the point found there get, and where the switch
lies along v1 when the RK4 step is halved and quartered).
"""

import subprocess
import sys
import time

import numpy as np

import uncertainty
from bench import Table
from bench.reference import load_or_build as load_reference
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario_file import from_dict
from uncertainty.search.analysis import STAGES
from uncertainty.simulation.simulate import Simulator

#: (label, [analysis] changes, stages) of every row, the default analysis first.
VARIANTS = (
    ("ours, every stage (the default)", {}, STAGES),
    ("seeds + segment bisection only", {}, ("segments",)),
    ("seeds + segment bisection + zero-error search", {}, ("segments", "zero_error")),
    ("every stage but the zero-error search", {}, tuple(s for s in STAGES if s != "zero_error")),
    ("DE for 1 generation", {"generations": 1}, STAGES),
    ("DE for all 100 generations (no stall rule)", {"stall_generations": 0}, STAGES),
)
#: A bound of one DE variant "beats" the other's when it is better by more than this fraction of the peak.
BEATS = 1e-9
#: The switching surface of the README: e_sum maximum at this instant (s), alpha = 0.
SWITCH_INSTANT_S = 0.948
N_PERTURBATIONS = 400
PERTURBATION_RANGE = (1e-14, 1e-11)
SEED = 20261213
#: Along v1 (v2, d1, d2 at the lower ends of their alpha = 0 cuts): points of the scan, bisections
#: of its largest jump, and the RK4 steps compared (s).
SWITCH_SCAN_POINTS = 257
SWITCH_BISECTIONS = 48
SWITCH_STEPS = (1e-3, 5e-4, 2.5e-4)
#: A process that only runs the analysis, and one that only loads it and simulates once (the baseline).
#: It prints VmHWM, the peak resident set of its own address space (ru_maxrss would count the memory of
#: the benchmark process it was forked from).
MEMORY_SCRIPT = """
import pathlib, re, sys
import numpy as np
import uncertainty
from uncertainty.model.scenario import preset
from uncertainty.simulation.simulate import Simulator
scenario = preset("paper")
if sys.argv[1] == "analyze":
    uncertainty.analyze(scenario, progress=False)
else:
    Simulator.from_scenario(scenario).outputs(np.asarray(scenario.robot, dtype=float)[None])
print(re.search(r"VmHWM:\\s*(\\d+) kB", pathlib.Path("/proc/self/status").read_text()).group(1))
"""


def scenario_with(changes=None, trajectory=None):
    """The paper preset with ``[analysis]`` and ``[trajectory]`` changes."""
    settings = {"preset": "paper"}
    if changes:
        settings["analysis"] = dict(changes)
    if trajectory:
        settings["trajectory"] = dict(trajectory)
    settings["integration"] = {"substeps": 1}  # the ablations are of the search and of dt at one RK4 step
    return from_dict(settings)


def missed(bounds, reference, levels):
    """How far the reference beats each bound (n_outputs, n_levels, n_instants, 2), relative to its peak width.

    Negative where the bound beats the reference.
    """
    bounds, reference = bounds[:, levels], reference[:, levels]
    peaks = np.max(reference[..., 1] - reference[..., 0], axis=2)[:, :, None]
    return np.stack([(bounds[..., 0] - reference[..., 0]) / peaks, (reference[..., 1] - bounds[..., 1]) / peaks],
                    axis=-1)


def peak_memory_mib(mode):
    """Peak resident memory (MiB) of a fresh process running `MEMORY_SCRIPT` in ``mode`` ("analyze" or "baseline").

    Linux only (``/proc/self/status``).
    """
    done = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, mode], capture_output=True, text=True, check=True)
    return int(done.stdout.strip().splitlines()[-1]) / 1024


def e_sum_at(simulator, robot, names, points, k):
    """e_sum at instant k of points (n, n_vars) of the uncertain parameters."""
    plants = np.tile(robot, (len(points), 1))
    plants[:, [INDEX[name] for name in names]] = points
    raw = simulator.outputs(plants)[1]
    return np.abs(raw[:, k, 0]) + np.abs(raw[:, k, 1])


def perturbations(result):
    """The e_sum maximum at `SWITCH_INSTANT_S`, alpha = 0, against `N_PERTURBATIONS` tiny perturbations of its point.

    Each coordinate of the point is multiplied by 1 + s r, s a random sign, r log-uniform
    in `PERTURBATION_RANGE` (one r per perturbation), and clipped to the box.

    Returns
    -------
    dict
        ``point``, ``excess`` (largest value above the bound, relative to the peak; negative
        when none is above) and ``n_above`` (perturbations above the bound).
    """
    scenario = scenario_with()
    o, a = result.outputs.index("e_sum"), result.alpha_levels.index(0.0)
    k = round(SWITCH_INSTANT_S / scenario.simulation.dt)
    point = result.arguments[o, a, k, 1]
    rng = np.random.default_rng(SEED)
    low, high = np.log10(PERTURBATION_RANGE)
    sizes = 10.0 ** rng.uniform(low, high, N_PERTURBATIONS)
    signs = rng.choice([-1.0, 1.0], (N_PERTURBATIONS, len(point)))
    box = result.boxes[a]
    points = np.clip(point * (1 + signs * sizes[:, None]), box[:, 0], box[:, 1])
    values = e_sum_at(Simulator.from_scenario(scenario), scenario.robot, result.uncertain, points, k)
    bounds = result.bound("e_sum", 0.0)
    peak = np.max(bounds[:, 1] - bounds[:, 0])
    excess = (values - bounds[k, 1]) / peak
    return {"point": point, "excess": float(excess.max()), "n_above": int(np.sum(excess > 0))}


def switch_along_v1(dt):
    """v1 of the largest jump of e_sum at `SWITCH_INSTANT_S` along v1, the others at their lower ends.

    The scan's largest jump between neighbours is bisected `SWITCH_BISECTIONS` times
    (keeping the half across which e_sum differs most).

    Parameters
    ----------
    dt : float
        RK4 step (s).

    Returns
    -------
    (float, float)
        The v1 of the switch and the size of the jump there, relative to e_sum's range on the scan.
    """
    scenario = scenario_with(trajectory={"dt": dt})
    simulator = Simulator.from_scenario(scenario)
    names = scenario.uncertain
    k = round(SWITCH_INSTANT_S / dt)
    lower = np.array([scenario.robot[INDEX[name]] * (1 - scenario.dispersion[name] / 100) for name in names])
    upper_v1 = scenario.robot[INDEX["v1"]] * (1 + scenario.dispersion["v1"] / 100)
    column = list(names).index("v1")
    scan = np.tile(lower, (SWITCH_SCAN_POINTS, 1))
    scan[:, column] = np.linspace(lower[column], upper_v1, SWITCH_SCAN_POINTS)
    values = e_sum_at(simulator, scenario.robot, names, scan, k)
    i = int(np.argmax(np.abs(np.diff(values))))
    a, b, value_a, value_b = scan[i].copy(), scan[i + 1].copy(), values[i], values[i + 1]
    for _ in range(SWITCH_BISECTIONS):
        middle = 0.5 * (a + b)
        value = e_sum_at(simulator, scenario.robot, names, middle[None], k)[0]
        if abs(value - value_a) >= abs(value_b - value):
            b, value_b = middle, value
        else:
            a, value_a = middle, value
    return float(0.5 * (a[column] + b[column])), float(abs(value_b - value_a) / np.ptp(values))


def run():
    """Run every variant and the checks in this process; return the table.

    Returns
    -------
    bench.Table
    """
    started = time.perf_counter()
    reference_data, rebuilt_because = load_reference()
    reference = reference_data["bounds"]
    outputs = reference_data["outputs"]
    table = Table("ablations of uncertainty.analyze, paper preset, against the independent reference "
                  "(error = how far the reference beats a bound / the reference's peak width)",
                  ("variant", "simulations", "wall s", "worst error, all but e_sum minima", "e_sum minima",
                   "bounds off > 1e-3", "> 1e-4"))
    results = {}
    for label, changes, stages in VARIANTS:
        scenario = scenario_with(changes)
        if tuple(scenario.analysis.outputs) != outputs:
            raise RuntimeError(f"the preset's outputs {scenario.analysis.outputs} are not the reference's {outputs}")
        start = time.perf_counter()
        result = uncertainty.analyze(scenario, progress=False, stages=stages)
        seconds = time.perf_counter() - start
        levels = [a for a, box in enumerate(result.boxes) if np.any(box[:, 1] > box[:, 0])]
        error = missed(result.bounds, reference, levels)
        o_sum = outputs.index("e_sum")
        e_sum_minima = error[o_sum, ..., 0]
        others = np.delete(error.reshape(len(outputs), -1), o_sum, axis=0)
        others = np.concatenate([others.ravel(), error[o_sum, ..., 1].ravel()])
        results[label] = {"result": result, "error": error, "levels": levels, "seconds": seconds}
        table.add_row(label, f"{result.n_simulations:,}", f"{seconds:.1f}", f"{max(others.max(), 0.0):.1e}",
                      f"{max(e_sum_minima.max(), 0.0):.1e}", int(np.sum(error > 1e-3)), int(np.sum(error > 1e-4)))

    default = results[VARIANTS[0][0]]
    one, hundred = (results[label]["result"] for label, *_ in VARIANTS[4:6])
    hundred_beats = -missed(hundred.bounds, one.bounds, default["levels"])  # relative to the 1-generation peaks
    counts = default["result"].counts
    memory, baseline = peak_memory_mib("analyze"), peak_memory_mib("baseline")
    perturbed = perturbations(default["result"])
    switches = [(dt, *switch_along_v1(dt)) for dt in SWITCH_STEPS]
    beaten = {label: int(np.sum(entry["error"] < -1e-9)) for label, entry in results.items()}
    names = default["result"].uncertain
    table.notes.extend([
        "reference: bench/reference_envelope.npz"
        + (f", REBUILT in this run ({'; '.join(rebuilt_because)})" if rebuilt_because else "")
        + f"; bounds compared per row: {default['error'].size:,} (5 outputs x alpha = 0, 0.5 x "
        f"{reference.shape[2]} instants x 2). Bounds that beat the reference by more than 1e-9 of the peak "
        f"(where it is not exhaustive): {', '.join(f'{n}' for n in beaten.values())} in the order of the rows.",
        f"stages: {', '.join(STAGES)} after the seeds (nominal and 9 points per box edge); 'certification' "
        f"includes the face grids, the refinement and the polish. The default's counts: segment bisection "
        f"{counts.get('segment_simulations', 0):,} simulations, zero-error search "
        f"{counts.get('zero_error_simulations', 0):,}, face grids {counts.get('face_simulations', 0):,} "
        f"({counts.get('face_grids', 0)} faces), DE {counts.get('de_generations', 0)} generations over "
        f"{counts.get('de_runs', 0)} levels (stall rule), {counts.get('sensitivity_runs', 0):,} sensitivity runs.",
        f"DE, 100 generations against 1 (every other stage the same): bounds where 100 beat 1 by more than "
        f"{BEATS:g} of the peak: {int(np.sum(hundred_beats > BEATS))}, where 1 beat 100: "
        f"{int(np.sum(hundred_beats < -BEATS))}; largest gain of 100 over 1: {max(hundred_beats.max(), 0.0):.1e} of "
        f"the peak.",
        f"peak memory (VmHWM) of a fresh process running only the analysis: {memory:.0f} MiB; of one that "
        f"only loads the toolkit and simulates once: {baseline:.0f} MiB.",
        f"switching surface at t = {SWITCH_INSTANT_S:g} s: the default's e_sum maximum at alpha = 0 lies at "
        f"{', '.join(f'{name} = {value:.8g}' for name, value in zip(names, perturbed['point']))}; "
        f"{N_PERTURBATIONS} perturbations of it by {PERTURBATION_RANGE[0]:g} to {PERTURBATION_RANGE[1]:g} (relative): "
        f"{perturbed['n_above']} exceed the bound, by at most {max(perturbed['excess'], 0.0):.1e} of the peak.",
        "the switch along v1 (v2, d1, d2 at the lower ends of their alpha = 0 cuts), bisected to "
        f"2^-{SWITCH_BISECTIONS} of the scan step: "
        + ", ".join(f"dt = {1e3 * dt:g} ms: v1 = {v1:.6f} (jump {jump:.2f} of the scan's range)"
                    for dt, v1, jump in switches)
        + f"; largest shift from dt = {1e3 * SWITCH_STEPS[0]:g} ms: "
        f"{max(abs(v1 - switches[0][1]) for _, v1, _ in switches):.2e}.",
        f"whole benchmark: {time.perf_counter() - started:.1f} s.",
    ])
    return table


if __name__ == "__main__":
    print(run().render())
