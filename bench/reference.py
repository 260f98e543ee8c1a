"""``python -m bench.reference``: rebuild the reference envelope ``bench/reference_envelope.npz`` (slow).

The reference is the paper preset's fuzzy envelope found by a search that shares
nothing with the analysis (``uncertainty.analyze`` and the modules of its stages)
but the simulator and the alpha-cut boxes; none of the analysis' points is among
its sources, so it rates the analysis from outside, and no change of the analysis
code makes it stale.  For alpha = 0 and alpha = 0.5 it is the union (running min
and max) of

1. a dense grid, `GRID_POINTS` points per uncertain variable (9^4 = 6561 per level);
2. a scrambled Sobol sample of 2^`SOBOL_LOG2` points per level (seeded);
3. `EDGE_POINTS` evenly spaced points on every edge of each box (corners
   included), and on every edge a bisection of each jump between neighbouring
   points (`bisect_jump`): at the joint-velocity reversals the closed loop
   switches branch, and the extremes after a reversal are the values reached
   as the parameters tend to the switching surface, which no fixed lattice
   resolves;
4. local searches, each from the best point known when its pass starts:
   bounded Nelder-Mead (scipy) on one bound's value at its instant, for every
   bound at every `STRIDE`-th instant and for the `N_DISPUTED` bounds per output
   and level on which the three sources above disagree most (pass 1); then for
   every bound within `STRIDE` instants of a pass-1 bound that its search moved by
   more than `MOVED` of the peak width (pass 2), and so on, pass after pass, until
   a pass moves no bound next to one not yet searched.  A minimum of e_sum = |e1| + |e2|
   sits on a kink (often at e1 = e2 = 0), where Nelder-Mead stalls; for those, a
   sequential linear programming search (scipy linprog, finite differences;
   `kink_search`, which stops below `KINK_THRESHOLD` of the peak width) runs first,
   and Nelder-Mead only when it stops above; after the passes the kink search
   runs once more on every minimum of e_sum still above `KINK_THRESHOLD` of the
   peak width, and then (kink search and Nelder-Mead), for those still above it,
   from the points of the minima at the `NEIGHBOURS` instants on either side; and
   again, at most `NEIGHBOUR_ROUNDS` rounds in all, for those next to a minimum the
   round before moved by more than `MOVED`.

Every simulated trajectory updates every bound, at every instant, of every level
whose box contains it; the bounds are values actually simulated.  At alpha = 1
the box is a point and the bounds are the nominal run.

The local searches run concurrently, `N_WORKERS` at a time, and their simulations
are batched (`Batcher`): a search that needs a simulation waits until every running
search waits too, then all of them are simulated in one call of the lane roll-out
(one simulation alone would cost a whole block of 8 lanes).  Each search's result
depends only on its start, which is fixed when its pass starts, so the build is
deterministic.

What the build shares with ``bench.reference_many`` (the boxes and their simulation,
the kink search's linear program, segments and their bisection, the cache file) is in
``bench.reference_common``.

The cache is keyed on the scenario (`problem_key`) and on a numerical fingerprint
of the simulator (`fingerprint`: the outputs of a few fixed plants): `stale_reasons`
reports it stale when either differs (the fingerprint by more than
`FINGERPRINT_TOLERANCE` of its outputs' peaks), so a change of the code that keeps
the numbers keeps the cache and one that changes them invalidates it;
`load_or_build` (used by the benchmarks) rebuilds it then.  A build takes about a
million simulations (17 minutes on this project's 2-core machine while it was
shared with other work; the settings stored with it give its counts and time).
"""

import contextlib
import itertools
import json
import pathlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from bench.reference_common import (
    CHUNK,
    FD_STEP,
    JUMP_BISECTIONS,
    KINK_INITIAL_RADIUS,
    KINK_MIN_RADIUS,
    KINK_THRESHOLD,
    BoxSearch,
    fingerprint_offset,
    forward_steps,
    from_unit,
    jump_is_left,
    kink_step,
    read_npz,
    relative_errors,
    segment_points,
    spread,
    stage_printer,
    unit,
    versions,
)
from generated.fivebar import PAPER
from tests.fixed_step import one_substep
from uncertainty.model.fuzzy import FuzzyNumber
from uncertainty.model.parameters import INDEX, PARAMETERS
from uncertainty.model.scenario import describe_fuzzy_number, preset
from uncertainty.simulation.simulate import Simulator

PATH = pathlib.Path(__file__).with_name("reference_envelope.npz")
COMMAND = "python -m bench.reference"
OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
GRID_POINTS = 9
SOBOL_LOG2 = 13
SEED = 20261213
EDGE_POINTS = 257
#: Neighbours on an edge whose outputs differ by more than this fraction of the
#: peak width, and by 4 times more than either neighbouring pair, hold a jump.
JUMP = 0.02
#: Pass 1 refines every bound at every STRIDE-th instant (and the last), and the
#: N_DISPUTED bounds per output and level where the sources disagree most.
STRIDE = 8
N_DISPUTED = 200
#: Pass n + 1 refines the bounds within STRIDE instants of a pass-n bound whose local
#: search moved it by more than this fraction of the peak width.
MOVED = 1e-7
XATOL = 1e-9
#: fatol of Nelder-Mead, relative to the output's peak envelope width (scipy's is absolute).
FATOL_RELATIVE = 1e-10
MAX_EVALUATIONS = 400
INITIAL_STEP = 0.1
#: The kink search for minima of e_sum: evaluations (finite differences included); its trust
#: region, step and threshold are those of ``bench.reference_common``.
MAX_KINK_EVALUATIONS = 120
#: The minima of e_sum still above KINK_THRESHOLD at the end are searched again from the points of
#: the minima at the NEIGHBOURS instants on either side, at most NEIGHBOUR_ROUNDS times.
NEIGHBOURS = 2
NEIGHBOUR_ROUNDS = 3
#: Local searches run at a time; their simulations are batched (`Batcher`).
N_WORKERS = 64
#: The fingerprint: outputs at every FINGERPRINT_STRIDE-th instant of `fingerprint_plants`;
#: a stored one that differs by more than FINGERPRINT_TOLERANCE of an output's peak is stale.
FINGERPRINT_STRIDE = 25
FINGERPRINT_TOLERANCE = 1e-9


def output_values(raw):
    """The five outputs (n, 5, n_instants) from raw roll-out outputs (n, n_instants, 6): e1 e2 e_sum xp yp."""
    e1, e2 = raw[..., 0], raw[..., 1]
    return np.stack([e1, e2, np.abs(e1) + np.abs(e2), raw[..., 2], raw[..., 3]], axis=-2)


class Union:
    """Running min and max over simulated points, per output, level, instant, with their arguments.

    Parameters
    ----------
    boxes : numpy.ndarray, shape (n_alpha, n_vars, 2)
    n_instants : int
    """

    def __init__(self, boxes, n_instants):
        self.boxes = boxes
        self.bounds = np.empty((len(OUTPUTS), len(boxes), n_instants, 2))
        self.bounds[..., 0], self.bounds[..., 1] = np.inf, -np.inf
        self.arguments = np.full(self.bounds.shape + (boxes.shape[1],), np.nan)

    def update(self, points, values):
        """Take points (n, n_vars) and their outputs (n, n_outputs, n_instants)."""
        inside = np.all((points[:, None] >= self.boxes[None, :, :, 0]) & (points[:, None] <= self.boxes[None, :, :, 1]),
                        axis=2)
        for a in range(len(self.boxes)):
            mine = np.flatnonzero(inside[:, a])
            if mine.size == 0:
                continue
            for side, pick in ((0, np.argmin), (1, np.argmax)):
                best = pick(values[mine], axis=0)  # (n_outputs, n_instants)
                candidate = np.take_along_axis(values[mine], best[None], axis=0)[0]
                bounds = self.bounds[:, a, :, side]
                better = candidate < bounds if side == 0 else candidate > bounds
                bounds[better] = candidate[better]
                self.arguments[:, a, :, side][better] = points[mine][best[better]]


class Search(BoxSearch):
    """The union envelope of everything simulated, with the simulator, the boxes and the count.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
        The paper preset.
    """

    def __init__(self, scenario):
        super().__init__(scenario)
        self.envelope = self.new_union()

    def new_union(self):
        """An empty union over this study's boxes."""
        return Union(self.boxes, self.n_instants)

    def simulate(self, points, *unions, keep=True):
        """Simulate points (n, n_vars) in chunks of `CHUNK`; update the envelope and ``unions``.

        Not thread-safe: concurrent searches go through a `Batcher`.

        Returns
        -------
        numpy.ndarray, shape (n, n_outputs, n_instants), or None when not ``keep``
        """
        points = np.atleast_2d(points)
        kept = []
        for part, raw in self.runs(points):
            values = output_values(raw)
            for union in (self.envelope, *unions):
                union.update(points[part], values)
            if keep:
                kept.append(values)
        return np.concatenate(kept) if keep else None


class Batcher:
    """Simulations of concurrent local searches, run together in one batch.

    A search asks for the outputs of a few points (`values`) and waits; once every
    search running in a `worker` context waits, the thread asking last simulates
    all their points in one ``Search.simulate`` call and wakes them.

    Parameters
    ----------
    search : Search
    """

    def __init__(self, search):
        self.search = search
        self.condition = threading.Condition()
        self.pending = []
        self.running = 0
        self.n_batches = 0
        #: Wall seconds spent in the batched simulations (the rest of a pass is the searches' own work).
        self.simulation_seconds = 0.0

    @contextlib.contextmanager
    def worker(self):
        """The context of one running search."""
        with self.condition:
            self.running += 1
        try:
            yield
        finally:
            with self.condition:
                self.running -= 1
                self._flush_when_all_wait()

    def values(self, points, *unions):
        """Outputs (n, n_outputs, n_instants) of points (n, n_vars); they update the envelope and ``unions``."""
        slot = {}
        with self.condition:
            self.pending.append((np.atleast_2d(points), unions, slot))
            self._flush_when_all_wait()
            while not slot:
                self.condition.wait()
        if "error" in slot:
            raise RuntimeError("a batched simulation failed") from slot["error"]
        return slot["values"]

    def _flush_when_all_wait(self):
        if not self.pending or len(self.pending) < self.running:
            return
        requests, self.pending = self.pending, []
        try:
            started = time.perf_counter()
            values = self.search.simulate(np.vstack([points for points, _, _ in requests]))
            self.simulation_seconds += time.perf_counter() - started
        except Exception as error:  # every waiting search must wake, and fail
            for _, _, slot in requests:
                slot["error"] = error
            self.condition.notify_all()
            raise
        start = 0
        for points, unions, slot in requests:
            slot["values"] = values[start:start + len(points)]
            for union in unions:
                union.update(points, slot["values"])
            start += len(points)
        self.n_batches += 1
        self.condition.notify_all()

    def map(self, function, tasks):
        """``function(task)`` for every task, `N_WORKERS` at a time, each in a `worker` context; results in order."""
        def run(task):
            with self.worker():
                return function(task)

        with ThreadPoolExecutor(N_WORKERS) as pool:
            return list(pool.map(run, tasks))


def grid(box, points_per_variable):
    """The full factorial grid of ``points_per_variable`` evenly spaced values per side of a box."""
    fractions = np.linspace(0.0, 1.0, points_per_variable)
    unit = np.array(list(itertools.product(fractions, repeat=box.shape[0])))
    return box[:, 0] + unit * (box[:, 1] - box[:, 0])


def sobol(box, log2_points, seed=SEED):
    """2^``log2_points`` points of a scrambled Sobol sequence in a box."""
    unit = qmc.Sobol(d=box.shape[0], scramble=True, rng=seed).random_base2(log2_points)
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


def bisect_jump(batcher, source, jump, peaks):
    """Bisect a jump between two close points; every evaluation updates the envelope and ``source``.

    At each step the half across which the outputs differ most (relative to
    the peak widths) holds the jump.  Returns the number of simulations.
    """
    a_point, b_point, a_values, b_values = jump
    for _ in range(JUMP_BISECTIONS):
        middle = 0.5 * (a_point + b_point)
        values = batcher.values(middle[None], source)[0]
        if jump_is_left(values, a_values, b_values, peaks):
            b_point, b_values = middle, values
        else:
            a_point, a_values = middle, values
    return JUMP_BISECTIONS


def search_edges(search, batcher, levels, source, peaks):
    """`EDGE_POINTS` points on every edge of the boxes, then `bisect_jump` on their jumps; returns jumps found."""
    jumps = []
    for a in levels:
        for start, end in edges(search.boxes[a]):
            points = segment_points(start[None], end[None], EDGE_POINTS)[0]
            values = search.simulate(points, source)
            step = np.max(np.abs(np.diff(values, axis=0)) / peaks[None, :, None], axis=(1, 2))
            neighbours = np.maximum(np.r_[0.0, step[:-1]], np.r_[step[1:], 0.0])
            for i in np.flatnonzero((step > JUMP) & (step > 4 * neighbours)):
                jumps.append((points[i], points[i + 1], values[i], values[i + 1]))
    batcher.map(lambda jump: bisect_jump(batcher, source, jump, peaks), jumps)
    return len(jumps)


def disagreement(sources, levels):
    """Spread of the sources' bounds, per output, level, instant and side (n_out, n_alpha, n_t, 2).

    Only the levels in ``levels`` are filled; elsewhere the spread is 0.
    """
    stacked = np.stack([source.bounds for source in sources])
    result = np.zeros(stacked.shape[1:])
    result[:, levels] = spread(stacked)[:, levels]
    return result


def kink_search(batcher, box, k, start, peak):
    """Sequential linear programming on min |e1| + |e2| at instant k over a box, from ``start``.

    Each iteration linearises (e1, e2) by forward differences (in the unit box,
    the n differences simulated as one batch) and solves min |e1 + J1 du| + |e2 + J2 du|
    over a trust region inside the box as a linear program (``scipy.optimize.linprog``),
    which handles the kinks of |.| exactly (``bench.reference_common.kink_step``); a step
    is taken when the simulated e_sum falls, and the region grows or shrinks accordingly.
    At most `MAX_KINK_EVALUATIONS`.

    Returns
    -------
    (numpy.ndarray, int, float)
        The best point, the number of evaluations and e_sum there.
    """
    n = box.shape[0]
    rows = [OUTPUTS.index("e1"), OUTPUTS.index("e2")]
    count = [0]

    def errors(us):
        count[0] += len(us)
        return batcher.values(from_unit(box, us))[:, rows, k] / peak

    u = np.clip(unit(box, start), 0.0, 1.0)
    e = errors(u[None])[0]
    radius = KINK_INITIAL_RADIUS
    while count[0] + n + 1 <= MAX_KINK_EVALUATIONS and radius > KINK_MIN_RADIUS and np.abs(e).sum() > KINK_THRESHOLD:
        steps = forward_steps(u)
        jacobian = ((errors(u + np.diag(steps)) - e) / steps[:, None]).T
        du = kink_step(jacobian, e, u, radius)
        if du is None:
            break
        trial = errors((u + du)[None])[0]
        if np.abs(trial).sum() < np.abs(e).sum():
            u, e = np.clip(u + du, 0.0, 1.0), trial
            if np.max(np.abs(du)) >= 0.99 * radius:
                radius *= 2.0
        else:
            radius /= 4.0
    return from_unit(box, u), count[0], float(np.abs(e).sum() * peak)


def refine_bound(batcher, task):
    """Bounded Nelder-Mead on one bound from its start point (for a minimum of e_sum, `kink_search` first).

    Parameters
    ----------
    batcher : Batcher
    task : tuple
        (o, a, k, side, peak, start, start_value): output, level, instant, side (0 lower,
        1 upper) of the bound, the peak envelope width of the output at this level (scales
        ``fatol``), the start point and its value.

    Returns
    -------
    (int, int, float)
        Nelder-Mead's evaluations, the kink search's, and how far the search moved the
        bound beyond its start value, relative to the peak.
    """
    o, a, k, side, peak, start, start_value = task
    box = batcher.search.boxes[a]
    sign = 1.0 if side == 1 else -1.0
    kink_evaluations = 0
    best = sign * start_value
    if OUTPUTS[o] == "e_sum" and side == 0:
        start, kink_evaluations, value = kink_search(batcher, box, k, start, peak)
        if value <= KINK_THRESHOLD * peak:
            # Nothing is below 0; the neighbours' minima get the final kink search anyway.
            return 0, kink_evaluations, 0.0
        best = max(best, -value)
    u0 = np.clip(unit(box, start), 0.0, 1.0)
    simplex = np.tile(u0, (len(u0) + 1, 1))
    for i in range(len(u0)):
        simplex[i + 1, i] += INITIAL_STEP if u0[i] + INITIAL_STEP <= 1.0 else -INITIAL_STEP
    seen = [best]

    def objective(u):
        value = sign * batcher.values(from_unit(box, u)[None])[0, o, k]
        seen.append(value)
        return -value

    found = minimize(objective, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(u0),
                     options={"xatol": XATOL, "fatol": FATOL_RELATIVE * peak, "maxfev": MAX_EVALUATIONS,
                              "initial_simplex": simplex})
    return int(found.nfev), kink_evaluations, float((max(seen) - best) / peak)


def local_tasks(search, keys, peaks):
    """(o, a, k, side, peak, start, start value) for bound keys (o, a, k, side), from the envelope now."""
    envelope = search.envelope
    return [(o, a, k, side, float(peaks[o, a]), envelope.arguments[o, a, k, side].copy(),
             float(envelope.bounds[o, a, k, side])) for o, a, k, side in keys]


def fingerprint_plants(scenario):
    """The fixed plants of the fingerprint (3, n_parameters): the nominal robot; its friction at mixed ends
    of the alpha = 0 box (friction-only roll-out); and masses, inertias and lengths off by 1 % (the general
    roll-out)."""
    robot = np.asarray(scenario.robot, dtype=float)
    friction = robot.copy()
    for sign, name in zip((1, -1, -1, 1), ("v1", "v2", "d1", "d2")):
        friction[INDEX[name]] *= 1 + 0.05 * sign
    general = robot.copy()
    for i, name in enumerate(INDEX):
        if name[:2] in ("m1", "m2", "I1", "I2", "l1", "l2"):
            general[INDEX[name]] *= 1 + 0.01 * (-1) ** i
    return np.array([robot, friction, general])


def fingerprint(scenario):
    """Raw outputs (3, n, 6) of `fingerprint_plants` at every `FINGERPRINT_STRIDE`-th instant."""
    _, raw = Simulator.from_scenario(scenario).outputs(fingerprint_plants(scenario))
    return raw[:, ::FINGERPRINT_STRIDE]


def problem_key(settings):
    """The problem a scenario's settings (``Scenario.to_dict()``) pose, in one canonical form.

    All but the analysis' own settings (seed, DE, polish), of which only the
    outputs matter.  The robot is every parameter of ``PARAMETERS`` by name,
    a name the settings lack taking its paper value (settings written before
    that parameter existed describe the model without it, which is the model
    at its paper value: a payload and gravity of 0); the fuzzy part is the
    alpha-levels and every uncertain parameter's fuzzy number, whether the
    settings gave it as a dispersion or as a number of any shape.
    """
    key = {name: value for name, value in settings.items() if name not in ("analysis", "robot", "fuzzy")}
    given = settings.get("robot", {})
    robot = {name: float(given.get(name, PAPER[name])) for name in PARAMETERS}
    fuzzy = settings.get("fuzzy", {})
    numbers = fuzzy.get("numbers")
    if numbers is None:  # settings from before fuzzy numbers of any shape: dispersions only
        numbers = {name: describe_fuzzy_number(FuzzyNumber.from_dispersion(robot[name], percent))
                   for name, percent in fuzzy.get("dispersion", {}).items() if percent > 0 and robot[name] != 0}
    key["robot"] = robot
    key["fuzzy"] = {"alpha_levels": list(fuzzy.get("alpha_levels", ())), "numbers": numbers}
    key["outputs"] = list(settings.get("analysis", {}).get("outputs", ()))
    return key


def stale_reasons(data, scenario):
    """Why a stored reference does not belong to this scenario and simulator (empty when it does).

    Parameters
    ----------
    data : dict
        As returned by `load`.
    scenario : uncertainty.model.scenario.Scenario

    Returns
    -------
    list of str
    """
    reasons = []
    if problem_key(data["settings"].get("scenario", {})) != problem_key(scenario.to_dict()):
        reasons.append("the scenario (robot, trajectory, controller, simulation, fuzzy numbers or outputs) "
                       "differs from the one it was built for")
    stored = data.get("fingerprint")
    if stored is None:
        reasons.append("it has no simulator fingerprint")
        return reasons
    current = fingerprint(scenario)
    if stored.shape != current.shape:
        reasons.append(f"the simulator fingerprint has shape {current.shape}, the stored one {stored.shape}")
        return reasons
    scale = np.maximum(np.abs(stored).max(axis=1, keepdims=True), np.finfo(float).tiny)
    difference = fingerprint_offset(current, stored, scale)
    if not difference <= FINGERPRINT_TOLERANCE:
        reasons.append(f"the simulator's outputs moved by {difference:.1e} of their peak since it was built "
                       f"(tolerance {FINGERPRINT_TOLERANCE:g})")
    return reasons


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
        What was written, as `load` returns it: ``bounds`` (n_outputs, n_alpha, n_instants, 2),
        ``arguments``, ``outputs``, ``alpha_levels``, ``t``, ``boxes``, ``uncertain``,
        ``fingerprint`` and ``settings``.
    """
    started = time.perf_counter()
    say = stage_printer(verbose)

    scenario = one_substep(preset("paper"))
    if tuple(scenario.analysis.outputs) != OUTPUTS:
        raise ValueError(f"the reference covers the outputs {OUTPUTS}, the preset has {scenario.analysis.outputs}")
    search = Search(scenario)
    batcher = Batcher(search)
    levels = [a for a in range(len(search.alpha_levels)) if np.any(search.boxes[a][:, 1] > search.boxes[a][:, 0])]
    search.simulate(search.nominal[None])
    grid_union, sobol_union, edge_union = (search.new_union() for _ in range(3))
    for a in levels:
        search.simulate(grid(search.boxes[a], GRID_POINTS), grid_union, keep=False)
        search.simulate(sobol(search.boxes[a], SOBOL_LOG2), sobol_union, keep=False)
    say(f"dense grid: {GRID_POINTS}^{len(search.indices)} points per level; Sobol: 2^{SOBOL_LOG2} per level; "
        f"{len(levels)} levels")
    peaks = np.max(grid_union.bounds[..., 1] - grid_union.bounds[..., 0], axis=2)
    n_jumps = search_edges(search, batcher, levels, edge_union, peaks.max(axis=1))
    say(f"edges: {EDGE_POINTS} points per edge, {n_jumps} jumps bisected {JUMP_BISECTIONS} times; "
        f"{search.n_simulations} simulations so far")
    before_refinement = search.envelope.bounds.copy()

    spread = disagreement([grid_union, sobol_union, edge_union], levels)
    widths = search.envelope.bounds[..., 1] - search.envelope.bounds[..., 0]
    peaks = widths.max(axis=2)
    n_outputs = len(OUTPUTS)
    strided = sorted(set(range(0, search.n_instants, STRIDE)) | {search.n_instants - 1})
    first = {(o, a, k, side) for o in range(n_outputs) for a in levels for k in strided for side in (0, 1)}
    for o in range(n_outputs):
        for a in levels:
            for index in np.argsort(-spread[o, a].ravel(), kind="stable")[:N_DISPUTED]:
                k, side = np.unravel_index(index, spread[o, a].shape)
                first.add((o, a, int(k), int(side)))
    first = sorted(first)
    statistics = {}

    def refine(name, keys):
        tasks = local_tasks(search, keys, peaks)
        before, batches, simulation_s = search.n_simulations, batcher.n_batches, batcher.simulation_seconds
        pass_started = time.perf_counter()
        outcomes = batcher.map(lambda task: refine_bound(batcher, task), tasks)
        statistics[name] = {"bounds": len(tasks), "simulations": search.n_simulations - before,
                            "batches": batcher.n_batches - batches, "wall_s": time.perf_counter() - pass_started,
                            "simulation_s": batcher.simulation_seconds - simulation_s,
                            "nelder_mead_evaluations": sum(n for n, _, _ in outcomes),
                            "kink_search_evaluations": sum(n for _, n, _ in outcomes),
                            "runs_at_max_evaluations": sum(n >= MAX_EVALUATIONS for n, _, _ in outcomes),
                            "moved_more_than_threshold": sum(moved > MOVED for _, _, moved in outcomes)}
        stats = statistics[name]
        say(f"{name}: {len(tasks)} bounds, {stats['simulations']} simulations in {stats['batches']} batches "
            f"({stats['simulation_s']:.1f} s simulating; {stats['nelder_mead_evaluations']} Nelder-Mead, "
            f"{stats['kink_search_evaluations']} kink search; {stats['runs_at_max_evaluations']} runs stopped at "
            f"{MAX_EVALUATIONS}); {stats['moved_more_than_threshold']} moved by more than {MOVED:g} of the peak")
        return outcomes

    keys = first
    outcomes = refine("pass 1 (every bound at every STRIDE-th instant, the most disputed)", keys)
    done = set(keys)
    for number in itertools.count(2):
        keys = sorted({(o, a, j, side) for (o, a, k, side), (_, _, moved) in zip(keys, outcomes) if moved > MOVED
                       for j in range(max(0, k - STRIDE + 1), min(search.n_instants, k + STRIDE))} - done)
        if not keys:
            break
        outcomes = refine(f"pass {number} (next to the bounds pass {number - 1} moved)", keys)
        done |= set(keys)

    o_sum = OUTPUTS.index("e_sum")
    kink_keys = [(o_sum, a, int(k), 0) for a in levels
                 for k in np.flatnonzero(search.envelope.bounds[o_sum, a, :, 0] > KINK_THRESHOLD * peaks[o_sum, a])]
    before_kinks = search.envelope.bounds[o_sum, :, :, 0].copy()
    kink_tasks = local_tasks(search, kink_keys, peaks)
    kink_started, simulation_s = time.perf_counter(), batcher.simulation_seconds
    counts = batcher.map(lambda task: kink_search(batcher, search.boxes[task[1]], task[2], task[5], task[4])[1],
                         kink_tasks)
    n_kink_improved = int(np.sum(search.envelope.bounds[o_sum, :, :, 0] < before_kinks))
    statistics["final kink search"] = {"bounds": len(kink_tasks), "threshold_relative_to_peak": KINK_THRESHOLD,
                                       "evaluations": int(sum(counts)), "improved": n_kink_improved,
                                       "wall_s": time.perf_counter() - kink_started,
                                       "simulation_s": batcher.simulation_seconds - simulation_s}
    say(f"kink search on the {len(kink_tasks)} minima of e_sum above {KINK_THRESHOLD:g} of the peak: "
        f"{sum(counts)} evaluations ({statistics['final kink search']['simulation_s']:.1f} s simulating), "
        f"{n_kink_improved} improved")

    searched = done | set(kink_keys)
    moved_last = None  # round 1 searches every minimum above the threshold, later ones those next to a move
    for number in range(1, NEIGHBOUR_ROUNDS + 1):
        bounds_now = search.envelope.bounds[o_sum, :, :, 0]
        keys = [(o_sum, a, int(k), 0) for a in levels
                for k in np.flatnonzero(bounds_now[a] > KINK_THRESHOLD * peaks[o_sum, a])
                if moved_last is None or np.any(moved_last[levels.index(a), max(0, k - NEIGHBOURS):k + NEIGHBOURS + 1])]
        if not keys:
            break
        tasks = [(o, a, k, side, float(peaks[o, a]), search.envelope.arguments[o, a, j, 0].copy(),
                  float(bounds_now[a, k])) for o, a, k, side in keys
                 for j in range(max(0, k - NEIGHBOURS), min(search.n_instants, k + NEIGHBOURS + 1)) if j != k]
        before = bounds_now.copy()
        simulations = search.n_simulations
        batcher.map(lambda task: refine_bound(batcher, task), tasks)
        gained = (before - search.envelope.bounds[o_sum, :, :, 0])[levels] / peaks[o_sum, levels][:, None]
        name = f"neighbour starts, round {number}"
        statistics[name] = {"bounds": len(keys), "starts": len(tasks),
                            "simulations": search.n_simulations - simulations, "improved": int(np.sum(gained > 0)),
                            "moved_more_than_threshold": int(np.sum(gained > MOVED))}
        searched |= set(keys)
        say(f"{name}: {len(keys)} minima of e_sum above {KINK_THRESHOLD:g} of the peak"
            + ("" if number == 1 else " next to one the round before moved") + ", kink search and "
            f"Nelder-Mead from the points of the minima of the {2 * NEIGHBOURS} instants around each: "
            f"{statistics[name]['simulations']} simulations, {statistics[name]['improved']} improved, "
            f"{statistics[name]['moved_more_than_threshold']} by more than {MOVED:g} of the peak")
        moved_last = gained > MOVED

    bounds = search.envelope.bounds.copy()
    source_errors = {}
    for name, source_bounds in (("dense grid", grid_union.bounds), ("Sobol sample", sobol_union.bounds),
                                ("edges and their jumps", edge_union.bounds),
                                ("union before the local searches", before_refinement)):
        error = relative_errors(source_bounds[:, levels], bounds[:, levels], peaks[:, levels])
        source_errors[name] = float(error.max())
        say(f"  {name}: worst bound error {error.max():.2e} of the peak width, "
            f"bounds off by more than 1e-4: {int(np.sum(error > 1e-4))}")
    settings = {
        "command": COMMAND, "scenario": scenario.to_dict(), "grid_points_per_variable": GRID_POINTS,
        "sobol_points_per_level": 2 ** SOBOL_LOG2, "seed": SEED,
        "edge_points": EDGE_POINTS, "jump_threshold_relative_to_peak": JUMP, "jump_bisections": JUMP_BISECTIONS,
        "jumps_bisected": n_jumps, "stride": STRIDE, "disputed_per_output_and_level": N_DISPUTED,
        "moved_threshold_relative_to_peak": MOVED,
        "kink_search": {"method": "sequential linear programming (scipy linprog) on |e1| + |e2|, unit box",
                        "max_evaluations": MAX_KINK_EVALUATIONS, "initial_radius": KINK_INITIAL_RADIUS,
                        "min_radius": KINK_MIN_RADIUS, "fd_step": FD_STEP},
        "nelder_mead": {"xatol": XATOL, "fatol_relative_to_peak": FATOL_RELATIVE, "maxfev": MAX_EVALUATIONS,
                        "initial_step": INITIAL_STEP, "coordinates": "unit box (0 = lower, 1 = upper end of each cut)"},
        "local_searches_at_a_time": N_WORKERS, "batches": batcher.n_batches,
        "passes": statistics, "bounds_searched_locally": len(searched), "source_worst_errors": source_errors,
        "chunk": CHUNK, "n_simulations": search.n_simulations,
        "fingerprint": {"plants": fingerprint_plants(scenario).tolist(), "instant_stride": FINGERPRINT_STRIDE,
                        "tolerance_relative_to_peak": FINGERPRINT_TOLERANCE},
        "build_s": time.perf_counter() - started, "versions": versions(),
    }
    data = {"bounds": bounds, "arguments": search.envelope.arguments.copy(), "outputs": np.array(OUTPUTS),
            "alpha_levels": search.alpha_levels, "t": search.simulator.times, "boxes": search.boxes,
            "uncertain": np.array(scenario.uncertain), "fingerprint": fingerprint(scenario),
            "settings": np.array(json.dumps(settings))}
    np.savez_compressed(path, **data)
    say(f"wrote {path}: {search.n_simulations} simulations in {settings['build_s']:.1f} s "
        f"({settings['build_s'] / 60:.1f} min)")
    return load(path)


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
    return read_npz(path, f"{path} is missing; rebuild it with `{COMMAND}`")


def load_or_build(path=PATH, verbose=True):
    """The reference envelope of the paper preset, rebuilt first when it is missing or stale.

    Parameters
    ----------
    path : str or pathlib.Path
    verbose : bool
        Say why it is rebuilt, and print the build's progress.

    Returns
    -------
    (dict, list of str)
        The reference (as `load` returns it) and the reasons it was rebuilt (empty when
        the stored one was used).
    """
    path = pathlib.Path(path)
    scenario = one_substep(preset("paper"))  # the search's exactness is measured at one RK4 step of 1 ms
    reasons = [f"{path.name} is missing"] if not path.exists() else stale_reasons(load(path), scenario)
    if not reasons:
        return load(path), []
    if verbose:
        print(f"rebuilding the reference envelope: {'; '.join(reasons)}", flush=True)
    return build(path, verbose), reasons


if __name__ == "__main__":
    build()
