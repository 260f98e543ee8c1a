"""``python -m bench.reference``: rebuild the reference envelope ``bench/reference_envelope.npz`` (slow).

The reference is the paper preset's fuzzy envelope found by an exhaustive search
that shares nothing with the analysis but the simulator (and its result as one
source among four).  For alpha = 0 and alpha = 0.5 it is the union (running
min and max) of

1. a dense grid, `GRID_POINTS` points per uncertain variable (9^4 = 6561 per level);
2. `EDGE_POINTS` evenly spaced points on every edge of each box (corners
   included), and on every edge a bisection of each jump between neighbouring
   points (`bisect_jump`): at the joint-velocity reversals the closed loop
   switches branch, and the extremes after a reversal are the values reached
   as the parameters tend to the switching surface, which no fixed lattice
   resolves;
3. the parameter vectors at which ``uncertainty.analyze(preset("paper"))`` puts
   its bounds, simulated again (so the reference is the best value known; the
   analysis' error against it is how much the independent sources beat it);
4. a local refinement: for the `N_REFINED` bounds per output and level on which
   the three sources above disagree most, bounded Nelder-Mead (scipy) on that
   bound's value at its instant, started from the best point known.  A minimum
   of e_sum = |e1| + |e2| sits on a kink (often at e1 = e2 = 0), where
   Nelder-Mead stalls; for those, a sequential linear programming search
   (scipy linprog, finite differences; `kink_search`) runs first, from the best point known;
   after all that, the kink search runs once more on every minimum of e_sum still
   above `KINK_THRESHOLD` of the peak width.

Every simulated trajectory updates every bound, at every instant, of every
level whose box contains it; the bounds are values actually simulated.  At
alpha = 1 the box is a point and the bounds are the nominal run.  The search's
own simulations run in chunks of at most `CHUNK` trajectories (about 50 MB of
outputs each).  The build takes about 21 minutes on two idle cores (880,000
simulations, most of them single Nelder-Mead and kink-search evaluations).
"""

import itertools
import json
import pathlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.optimize import linprog, minimize

import uncertainty
from uncertainty.analysis import fuzzy_parameters
from uncertainty.envelope import Envelope, output_values
from uncertainty.fuzzy import alpha_cut_box
from uncertainty.parameters import INDEX
from uncertainty.result import versions
from uncertainty.scenario import preset

PATH = pathlib.Path(__file__).with_name("reference_envelope.npz")
COMMAND = "python -m bench.reference"
GRID_POINTS = 9
EDGE_POINTS = 257
#: Neighbours on an edge whose outputs differ by more than this fraction of the
#: peak width, and by 4 times more than either neighbouring pair, hold a jump.
JUMP = 0.02
#: Bisections of each jump: 2^-44 of the edge, a few ulps of the parameters.
JUMP_BISECTIONS = 44
N_REFINED = 200
XATOL = 1e-9
#: fatol of Nelder-Mead, relative to the output's peak envelope width (scipy's is absolute).
FATOL_RELATIVE = 1e-10
MAX_EVALUATIONS = 400
INITIAL_STEP = 0.1
#: The kink search for minima of e_sum: evaluations (finite differences included), trust region
#: (unit box) and forward-difference step.
MAX_KINK_EVALUATIONS = 120
KINK_INITIAL_RADIUS = 0.05
KINK_MIN_RADIUS = 1e-10
FD_STEP = 1e-6
KINK_THRESHOLD = 1e-9
CHUNK = 512
N_WORKERS = 2
ANALYSIS_POLISH_BUDGET = 40


class Search:
    """The union envelope of everything simulated, with the simulator and the boxes.

    Parameters
    ----------
    scenario : uncertainty.scenario.Scenario
        The paper preset.
    """

    def __init__(self, scenario):
        self.scenario = scenario
        self.simulator = scenario.simulator()
        self.outputs = tuple(scenario.analysis.outputs)
        self.alpha_levels = np.asarray(scenario.alpha_levels, dtype=float)
        numbers = fuzzy_parameters(scenario)
        self.boxes = np.array([alpha_cut_box(numbers, level) for level in self.alpha_levels])
        self.nominal = np.array([number.nominal for number in numbers])
        self.indices = [INDEX[name] for name in scenario.uncertain]
        self.n_instants = scenario.simulation.n_steps + 1
        self.envelope = self.new_envelope()
        self.lock = threading.Lock()
        self.n_simulations = 0

    def new_envelope(self):
        """An empty envelope over this study's boxes."""
        return Envelope(self.boxes, len(self.outputs), self.n_instants)

    def values(self, points):
        """Outputs (n, n_outputs, n_instants) of the points (n, n_vars), simulated in one call."""
        plants = np.tile(self.scenario.robot, (len(points), 1))
        plants[:, self.indices] = points
        _, raw = self.simulator.outputs(plants)
        with self.lock:
            self.n_simulations += len(points)
        return output_values(raw, self.outputs)

    def record(self, point, values):
        """Update the union envelope with one simulated point: the fast path of ``Envelope.update``.

        Parameters
        ----------
        point : numpy.ndarray, shape (n_vars,)
        values : numpy.ndarray, shape (n_outputs, n_instants)
        """
        envelope = self.envelope
        inside = np.all((point >= self.boxes[:, :, 0]) & (point <= self.boxes[:, :, 1]), axis=1)
        with self.lock:
            for a in np.flatnonzero(inside):
                for side, better in ((0, np.less), (1, np.greater)):
                    bounds = envelope.bounds[:, a, :, side]
                    mask = better(values, bounds)
                    if mask.any():
                        bounds[mask] = values[mask]
                        envelope.arguments[:, a, :, side][mask] = point
            envelope.n_points += 1

    def simulate(self, points, *envelopes):
        """Simulate points in chunks of `CHUNK`; update the union envelope and ``envelopes``."""
        points = np.atleast_2d(points)
        for start in range(0, len(points), CHUNK):
            chunk = points[start:start + CHUNK]
            values = self.values(chunk)
            with self.lock:
                for envelope in (self.envelope, *envelopes):
                    envelope.update(chunk, values)


def grid(box, points_per_variable):
    """The full factorial grid of ``points_per_variable`` evenly spaced values per side of a box."""
    fractions = np.linspace(0.0, 1.0, points_per_variable)
    unit = np.array(list(itertools.product(fractions, repeat=box.shape[0])))
    return box[:, 0] + unit * (box[:, 1] - box[:, 0])


def edges(box):
    """Every edge of a box as (start, end) pairs of corners differing in one coordinate."""
    n = box.shape[0]
    pairs = []
    for free in range(n):
        for code in itertools.product((0, 1), repeat=n - 1):
            corner = list(code[:free]) + [0] + list(code[free:])
            start = np.array([box[j, c] for j, c in enumerate(corner)])
            end = start.copy()
            end[free] = box[free, 1]
            pairs.append((start, end))
    return pairs


def bisect_jump(search, source, a_point, b_point, a_values, b_values, peaks):
    """Bisect a jump between two close points; every evaluation updates the envelope and ``source``.

    At each step the half across which the outputs differ most (relative to
    the peak widths) holds the jump.  Returns the number of simulations.
    """
    for _ in range(JUMP_BISECTIONS):
        middle = 0.5 * (a_point + b_point)
        values = search.values(middle[None])[0]
        search.record(middle, values)
        with search.lock:
            source.update(middle[None], values[None])
        left = np.max(np.abs(values - a_values) / peaks[:, None])
        right = np.max(np.abs(b_values - values) / peaks[:, None])
        if left >= right:
            b_point, b_values = middle, values
        else:
            a_point, a_values = middle, values
    return JUMP_BISECTIONS


def search_edges(search, a, source, peaks):
    """`EDGE_POINTS` points on every edge of box a, then `bisect_jump` on its jumps; returns jumps found."""
    fractions = np.linspace(0.0, 1.0, EDGE_POINTS)
    jumps = []
    for start, end in edges(search.boxes[a]):
        points = start + fractions[:, None] * (end - start)
        values = np.concatenate([search.values(points[i:i + CHUNK]) for i in range(0, len(points), CHUNK)])
        with search.lock:
            for envelope in (search.envelope, source):
                envelope.update(points, values)
        step = np.max(np.abs(np.diff(values, axis=0)) / peaks[None, :, None], axis=(1, 2))
        neighbours = np.maximum(np.r_[0.0, step[:-1]], np.r_[step[1:], 0.0])
        for i in np.flatnonzero((step > JUMP) & (step > 4 * neighbours)):
            jumps.append((points[i], points[i + 1], values[i], values[i + 1]))
    with ThreadPoolExecutor(N_WORKERS) as pool:
        list(pool.map(lambda jump: bisect_jump(search, source, *jump, peaks), jumps))
    return len(jumps)


def disagreement(sources, levels):
    """Spread of the sources' bounds, per output, level, instant and side (n_out, n_alpha, n_t, 2).

    Only the levels in ``levels`` are filled; elsewhere the spread is 0.
    """
    stacked = np.stack([source.bounds for source in sources])
    spread = np.zeros(stacked.shape[1:])
    finite = np.where(np.isfinite(stacked), stacked, np.nan)
    spread[:, levels] = (np.nanmax(finite, axis=0) - np.nanmin(finite, axis=0))[:, levels]
    return np.nan_to_num(spread)


def kink_search(search, a, k, peak):
    """Sequential linear programming on min |e1| + |e2| at instant k over box a, from the best known minimum.

    Each iteration linearises (e1, e2) by forward differences (in the unit box)
    and solves min |e1 + J1 du| + |e2 + J2 du| over a trust region inside the box
    as a linear program (``scipy.optimize.linprog``), which handles the kinks of
    |.| exactly; a step is taken when the simulated e_sum falls, and the region
    grows or shrinks accordingly.  Every evaluation updates the envelope; at
    most `MAX_KINK_EVALUATIONS`.  Returns the number of evaluations.
    """
    box = search.boxes[a]
    width = box[:, 1] - box[:, 0]
    n = len(width)
    o = search.outputs.index("e_sum")
    rows = [search.outputs.index("e1"), search.outputs.index("e2")]
    with search.lock:
        start = search.envelope.arguments[o, a, k, 0].copy()
    count = [0]

    def errors(u):
        count[0] += 1
        point = box[:, 0] + np.clip(u, 0.0, 1.0) * width
        values = search.values(point[None])
        search.record(point, values[0])
        return values[0, rows, k] / peak

    u = np.clip((start - box[:, 0]) / width, 0.0, 1.0)
    e = errors(u)
    radius = KINK_INITIAL_RADIUS
    cost = np.c_[np.zeros((1, n)), np.ones((1, 2))].ravel()
    while count[0] + n + 1 <= MAX_KINK_EVALUATIONS and radius > KINK_MIN_RADIUS and np.abs(e).sum() > 0:
        jacobian = np.empty((2, n))
        for i in range(n):
            step = np.zeros(n)
            step[i] = FD_STEP if u[i] + FD_STEP <= 1.0 else -FD_STEP
            jacobian[:, i] = (errors(u + step) - e) / step[i]
        lower, upper = np.maximum(-radius, -u), np.minimum(radius, 1.0 - u)
        inequalities = np.block([[jacobian, -np.eye(2)], [-jacobian, -np.eye(2)]])
        found = linprog(cost, A_ub=inequalities, b_ub=np.concatenate([-e, e]),
                        bounds=[*zip(lower, upper), (0, None), (0, None)], method="highs")
        if not found.success:
            break
        du = found.x[:n]
        trial = errors(u + du)
        if np.abs(trial).sum() < np.abs(e).sum():
            u, e = np.clip(u + du, 0.0, 1.0), trial
            if np.max(np.abs(du)) >= 0.99 * radius:
                radius *= 2.0
        else:
            radius /= 4.0
    return count[0]


def refine_bound(search, o, a, k, side, peak):
    """Bounded Nelder-Mead on one bound from its best known point; every evaluation updates the envelope.

    For a minimum of e_sum, `kink_search` runs first.

    Parameters
    ----------
    search : Search
    o, a, k, side : int
        Output, level, instant and side (0 lower, 1 upper) of the bound.
    peak : float
        Peak envelope width of the output at this level (scales ``fatol``).

    Returns
    -------
    (int, int, bool)
        Nelder-Mead's evaluations, the kink search's, and whether the bound improved.
    """
    box = search.boxes[a]
    width = box[:, 1] - box[:, 0]
    with search.lock:
        before = search.envelope.bounds[o, a, k, side]
    kink_evaluations = kink_search(search, a, k, peak) if search.outputs[o] == "e_sum" and side == 0 else 0
    with search.lock:
        start = search.envelope.arguments[o, a, k, side].copy()
    sign = 1.0 if side == 1 else -1.0
    u0 = np.clip((start - box[:, 0]) / width, 0.0, 1.0)
    simplex = np.tile(u0, (len(u0) + 1, 1))
    for i in range(len(u0)):
        simplex[i + 1, i] += INITIAL_STEP if u0[i] + INITIAL_STEP <= 1.0 else -INITIAL_STEP

    def objective(u):
        point = box[:, 0] + np.clip(u, 0.0, 1.0) * width
        values = search.values(point[None])
        search.record(point, values[0])
        return -sign * values[0, o, k]

    found = minimize(objective, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(u0),
                     options={"xatol": XATOL, "fatol": FATOL_RELATIVE * peak, "maxfev": MAX_EVALUATIONS,
                              "initial_simplex": simplex})
    with search.lock:
        after = search.envelope.bounds[o, a, k, side]
    return int(found.nfev), kink_evaluations, bool(after > before if side == 1 else after < before)


def build(path=PATH, verbose=True):
    """Run the exhaustive search and write the reference envelope.

    Parameters
    ----------
    path : str or pathlib.Path
        Where the ``.npz`` goes (default ``bench/reference_envelope.npz``).
    verbose : bool
        Print each stage's time and statistics.

    Returns
    -------
    dict
        What was written: ``bounds`` (n_outputs, n_alpha, n_instants, 2), ``arguments``,
        ``outputs``, ``alpha_levels``, ``t``, ``boxes``, ``uncertain`` and ``settings`` (JSON).
    """
    started = time.perf_counter()

    def say(message):
        if verbose:
            print(f"[{time.perf_counter() - started:7.1f} s] {message}", flush=True)

    scenario = preset("paper")
    search = Search(scenario)
    levels = [a for a in range(len(search.alpha_levels)) if np.any(search.boxes[a][:, 1] > search.boxes[a][:, 0])]
    search.simulate(search.nominal[None])
    grid_envelope, edge_envelope, analysis_envelope = (search.new_envelope() for _ in range(3))
    for a in levels:
        search.simulate(grid(search.boxes[a], GRID_POINTS), grid_envelope)
    say(f"dense grid: {GRID_POINTS}^{len(search.indices)} points per level, {len(levels)} levels")
    peaks = np.max(grid_envelope.bounds[..., 1] - grid_envelope.bounds[..., 0], axis=(1, 2))
    n_jumps = sum(search_edges(search, a, edge_envelope, peaks) for a in levels)
    say(f"edges: {EDGE_POINTS} points per edge, {n_jumps} jumps bisected {JUMP_BISECTIONS} times; "
        f"{search.n_simulations} simulations so far")

    result = uncertainty.analyze(scenario, progress=False, polish_budget=ANALYSIS_POLISH_BUDGET)
    arguments = result.arguments[:, levels].reshape(-1, len(search.indices))
    arguments = np.unique(arguments[np.all(np.isfinite(arguments), axis=1)], axis=0)
    search.simulate(arguments, analysis_envelope)
    say(f"uncertainty.analyze: {result.wall_s:.1f} s, {result.n_simulations} simulations; "
        f"{len(arguments)} distinct bound arguments simulated again")
    before_refinement = search.envelope.bounds.copy()

    spread = disagreement([grid_envelope, edge_envelope, analysis_envelope], levels)
    widths = search.envelope.bounds[..., 1] - search.envelope.bounds[..., 0]
    peaks = widths.max(axis=2)
    tasks = []
    for o in range(len(search.outputs)):
        for a in levels:
            flat = spread[o, a].ravel()
            for index in np.argsort(-flat, kind="stable")[:N_REFINED]:
                k, side = np.unravel_index(index, spread[o, a].shape)
                tasks.append((o, a, int(k), int(side), float(peaks[o, a])))
    outcomes = []
    with ThreadPoolExecutor(N_WORKERS) as pool:
        for outcome in pool.map(lambda task: refine_bound(search, *task), tasks):
            outcomes.append(outcome)
            if len(outcomes) % 250 == 0:
                say(f"  refined {len(outcomes)} of {len(tasks)} bounds")
    n_evaluations = sum(n for n, _, _ in outcomes)
    n_kink_evaluations = sum(n for _, n, _ in outcomes)
    n_improved = sum(improved for _, _, improved in outcomes)
    n_capped = sum(n >= MAX_EVALUATIONS for n, _, _ in outcomes)
    say(f"Nelder-Mead: {len(tasks)} bounds, {n_evaluations} evaluations ({n_capped} runs stopped at "
        f"{MAX_EVALUATIONS}), after {n_kink_evaluations} evaluations of the kink search for e_sum minima; "
        f"{n_improved} bounds improved")

    o_sum = search.outputs.index("e_sum")
    kink_tasks = [(a, int(k)) for a in levels
                  for k in np.flatnonzero(search.envelope.bounds[o_sum, a, :, 0] > KINK_THRESHOLD * peaks[o_sum, a])]
    before_kinks = search.envelope.bounds[o_sum, :, :, 0].copy()
    with ThreadPoolExecutor(N_WORKERS) as pool:
        n_final_kink_evaluations = sum(pool.map(lambda task: kink_search(search, task[0], task[1],
                                                                         peaks[o_sum, task[0]]), kink_tasks))
    n_kink_improved = int(np.sum(search.envelope.bounds[o_sum, :, :, 0] < before_kinks))
    say(f"kink search on the {len(kink_tasks)} minima of e_sum above {KINK_THRESHOLD:g} of the peak: "
        f"{n_final_kink_evaluations} evaluations, {n_kink_improved} improved")

    bounds = search.envelope.bounds.copy()
    for name, source in (("dense grid", grid_envelope), ("edges and their jumps", edge_envelope),
                         ("analyze arguments", analysis_envelope), ("union before Nelder-Mead", None)):
        source_bounds = before_refinement if source is None else source.bounds
        error = np.abs(source_bounds[:, levels] - bounds[:, levels]) / peaks[:, levels, None, None]
        say(f"  {name}: worst bound error {error.max():.2e} of the peak width, "
            f"bounds off by more than 1e-4: {int(np.sum(error > 1e-4))}")
    settings = {
        "command": COMMAND, "scenario": scenario.to_dict(), "grid_points_per_variable": GRID_POINTS,
        "edge_points": EDGE_POINTS, "jump_threshold_relative_to_peak": JUMP, "jump_bisections": JUMP_BISECTIONS,
        "jumps_bisected": n_jumps, "refined_per_output_and_level": N_REFINED,
        "kink_search": {"method": "sequential linear programming (scipy linprog) on |e1| + |e2|, unit box",
                        "max_evaluations": MAX_KINK_EVALUATIONS, "initial_radius": KINK_INITIAL_RADIUS,
                        "min_radius": KINK_MIN_RADIUS, "fd_step": FD_STEP},
        "nelder_mead": {"xatol": XATOL, "fatol_relative_to_peak": FATOL_RELATIVE, "maxfev": MAX_EVALUATIONS,
                        "initial_step": INITIAL_STEP, "coordinates": "unit box (0 = lower, 1 = upper end of each cut)"},
        "analysis_polish_budget": ANALYSIS_POLISH_BUDGET, "chunk": CHUNK, "n_simulations": search.n_simulations,
        "nelder_mead_evaluations": n_evaluations,
        "kink_search_evaluations": n_kink_evaluations + n_final_kink_evaluations,
        "final_kink_search": {"threshold_relative_to_peak": KINK_THRESHOLD, "bounds": len(kink_tasks),
                              "improved": n_kink_improved}, "nelder_mead_improved": n_improved,
        "build_s": time.perf_counter() - started, "versions": versions(),
    }
    data = {"bounds": bounds, "arguments": search.envelope.arguments.copy(),
            "outputs": np.array(search.outputs), "alpha_levels": search.alpha_levels,
            "t": search.simulator.times, "boxes": search.boxes, "uncertain": np.array(scenario.uncertain),
            "settings": np.array(json.dumps(settings))}
    np.savez_compressed(path, **data)
    say(f"wrote {path}: {search.n_simulations} simulations in {settings['build_s']:.1f} s "
        f"({settings['build_s'] / 60:.1f} min)")
    return data


def load(path=PATH):
    """The reference envelope as a dict (``settings`` decoded from JSON).

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    dict

    Raises
    ------
    FileNotFoundError
        With the command that rebuilds it.
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing; rebuild it with `{COMMAND}` (about 21 minutes)")
    with np.load(path, allow_pickle=False) as stored:
        data = {key: stored[key] for key in stored.files}
    data["settings"] = json.loads(str(data["settings"]))
    data["outputs"] = tuple(str(name) for name in data["outputs"])
    data["uncertain"] = tuple(str(name) for name in data["uncertain"])
    return data


if __name__ == "__main__":
    build()
