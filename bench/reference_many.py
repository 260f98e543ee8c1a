"""``python -m bench.reference_many [NAME ...]``: reference envelopes for many fuzzy parameters (slow).

Three scenarios of the paper preset with more than its four friction
coefficients fuzzy (`SCENARIOS`):

* ``8``: friction v1 v2 d1 d2 and the link masses m1_1 m1_2 m2_1 m2_2, +-5 %;
* ``12``: those and the centre-of-mass distances r1_1 r1_2 r2_1 r2_2, +-5 %;
* ``all``: every parameter of ``PARAMETERS``: friction and masses +-5 %, the
  others +-1 %.  A parameter whose value is 0 (the payload and the gravity
  components, once they exist) has a dispersion of 0 % of 0, i.e. none: it
  stays crisp, as every dispersion of 0 does.

Each reference is the union (running min and max at every instant, output
and alpha-level) of searches that share nothing with ``uncertainty.analyze``
but the simulator and the envelope's bookkeeping (``uncertainty.search.envelope``):
none of its points comes from the analysis.  For the levels alpha = 0 and 0.5
(alpha = 1 is the nominal run):

1. corners: every corner of the box (2^n; up to `MAX_CORNER_VARIABLES`);
2. edges: for n <= `MAX_EDGE_VARIABLES` every one of the n 2^(n-1) edges, with
   `EDGE_POINTS` evenly spaced points (ends included), and every jump between
   neighbouring points bisected `JUMP_BISECTIONS` times (`bisect_jumps`): at the
   joint-velocity reversals the closed loop switches branch, and the extreme of
   an instant after a reversal is the value reached as the parameters tend to
   the switching surface.  Jumps are looked for separately in each window of
   instants between two reversals of the joint references, so that two
   surfaces crossed by one interval are both followed;
3. samples: `N_SAMPLES` uniform random points of each box and, where the
   corners cannot all be enumerated, `N_SAMPLES` random corners;
4. corner climb (for n > `MAX_CORNER_VARIABLES`): from the best sampled corners
   of each bound, the best of the n corners one flip away, until none is
   better; then the n edges of the final corner as in 2;
5. local search: a batched compass search (`compass_search`: +-h along each
   coordinate of the unit box, h halved when no move helps) from the best point
   known for the `N_LOCAL` most disputed bounds per output, side and level
   (where the sources above disagree most) and every `LOCAL_EVERY`-th instant;
   for the minima of e_sum = |e1| + |e2| (kinks, mostly zero inside the box) a
   batched sequential linear programming search with finite differences
   (`kink_search`, scipy ``linprog``) on every instant above `KINK_THRESHOLD`.

For ``all`` (22 parameters today) only the `INSTANTS_ALL_S` instants are kept
and searched (2 and 4 at all of them, 5 with every bound as a start); there the
reference is the best value that sampling and local search find, not an
exhaustive one.

What the build shares with ``bench.reference`` (the boxes and their simulation, the
kink search's linear program, segments and their bisection, the cache file) is in
``bench.reference_common``.

The cache ``bench/reference_many_<name>.npz`` holds the bounds, the scenario's
settings and a numerical fingerprint of the simulator (the outputs of three
plants at a few instants); `load` says when either differs from the code's.
"""

import hashlib
import json
import pathlib
import sys
import time

import numpy as np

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
from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.parameters import INDEX, PARAMETERS
from uncertainty.model.scenario_file import from_dict
from uncertainty.search.envelope import Envelope, output_values
from uncertainty.simulation.simulate import Simulator

COMMAND = "python -m bench.reference_many"
DIRECTORY = pathlib.Path(__file__).parent
FRICTION = ("v1", "v2", "d1", "d2")
MASSES = ("m1_1", "m1_2", "m2_1", "m2_2")
CENTRES_OF_MASS = ("r1_1", "r1_2", "r2_1", "r2_2")
SCENARIOS = ("8", "12", "all")
#: The instants (s) of the ``all`` reference: the early peak, the neighbourhoods of the
#: joint-velocity reversals (about 0.16, 0.84, 1.22 and 1.78 s) and a few in between.
INSTANTS_ALL_S = (0.010, 0.025, 0.040, 0.150, 0.165, 0.180, 0.278, 0.500, 0.840, 0.860,
                  0.948, 1.100, 1.215, 1.230, 1.400, 1.600, 1.780, 1.800, 1.950, 2.000)
MAX_CORNER_VARIABLES = 12
MAX_EDGE_VARIABLES = 12
#: Points per edge (ends included), by number of uncertain parameters.
EDGE_POINTS = {8: 33, 12: 17}
DEFAULT_EDGE_POINTS = 17
#: Neighbours on an edge whose outputs differ by more than this fraction of the peak width (in one
#: window of instants), at least as much as either neighbouring pair and twice as much as one, hold a jump.
JUMP = 0.005
N_SAMPLES = 16384
#: Corner climb: starts per bound, and at most this many moves.
CLIMB_STARTS = 3
MAX_CLIMB_MOVES = 40
#: Compass search: first step, smallest step (unit box), failures in a row that stop a bound.
COMPASS_STEP = 0.25
COMPASS_MIN_STEP = 2.0 ** -30
COMPASS_PATIENCE = 5
COMPASS_MAX_ITERATIONS = 70
N_LOCAL = 40
LOCAL_EVERY = 50
#: Kink search for minima of e_sum: iterations (its trust region, step and threshold are those of
#: ``bench.reference_common``).
KINK_ITERATIONS = 12
#: The kink search stops at an e_sum below this fraction of the peak width.
KINK_ZERO = 1e-8
#: Instants and plants of the simulator's fingerprint.
FINGERPRINT_INSTANTS_S = (0.1, 0.5, 0.9, 1.3, 1.7, 2.0)
#: A fingerprint entry may differ from the stored one by this fraction of the output's peak width.
FINGERPRINT_TOLERANCE = 1e-7


def dispersion(name):
    """The ``[fuzzy.dispersion]`` table (percent) of scenario ``name`` (one of `SCENARIOS`)."""
    if name == "8":
        return {parameter: 5.0 for parameter in FRICTION + MASSES}
    if name == "12":
        return {parameter: 5.0 for parameter in FRICTION + MASSES + CENTRES_OF_MASS}
    if name == "all":
        table = {parameter: 1.0 for parameter in PARAMETERS}
        table.update({parameter: 5.0 for parameter in FRICTION + MASSES})
        return table
    raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")


def scenario(name):
    """The paper preset with the fuzzy parameters of scenario ``name`` (alpha = 0, 0.5, 1; all outputs)."""
    return from_dict({"preset": "paper", "fuzzy": {"dispersion": dispersion(name)}, "integration": {"substeps": 1}})


def instants_of(name, simulation):
    """Indices of the instants a reference keeps: all, or those of `INSTANTS_ALL_S` for ``all``."""
    if name == "all":
        return np.array([round(t / simulation.dt) for t in INSTANTS_ALL_S])
    return np.arange(simulation.n_steps + 1)


def scenario_key(scenario_):
    """SHA-256 of the scenario's plain settings (the cache is stale when it changes)."""
    return hashlib.sha256(json.dumps(scenario_.to_dict(), sort_keys=True).encode()).hexdigest()


def fingerprint(scenario_):
    """The raw outputs e1, e2, xp, yp of the nominal plant and the two extreme corners of the alpha = 0 box.

    Returns
    -------
    numpy.ndarray (3, 4, len(FINGERPRINT_INSTANTS_S))
    """
    simulator = Simulator.from_scenario(scenario_)
    indices = [INDEX[name] for name in scenario_.uncertain]
    box = alpha_cut_box(list(scenario_.fuzzy_numbers().values()), 0.0)
    plants = np.tile(scenario_.robot, (3, 1))
    plants[1, indices], plants[2, indices] = box[:, 0], box[:, 1]
    instants = [round(t / scenario_.simulation.dt) for t in FINGERPRINT_INSTANTS_S]
    _, raw = simulator.outputs(plants)
    return raw[:, instants, 0:4].transpose(0, 2, 1).copy()


def reversal_windows(simulator):
    """Windows of instants between the reversals of the joint references (sign changes of dqd1, dqd2).

    Returns
    -------
    list of numpy.ndarray
        Instant indices of each window, in order, covering every instant.
    """
    dqd = simulator.reference_outputs[2:4]
    changes = set()
    for row in dqd:
        signs = np.sign(row)
        changes |= set((np.flatnonzero(signs[1:] * signs[:-1] < 0) + 1).tolist())
    edges = [0, *sorted(changes), dqd.shape[1]]
    return [np.arange(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


class Search(BoxSearch):
    """The union envelope of everything simulated, one envelope per source, and the simulator.

    Parameters
    ----------
    scenario_ : uncertainty.model.scenario.Scenario
    """

    def __init__(self, scenario_):
        super().__init__(scenario_)
        self.outputs = tuple(scenario_.analysis.outputs)
        self.envelope = self.new_envelope()
        self.sources = {}
        self.windows = reversal_windows(self.simulator)

    def new_envelope(self):
        """An empty envelope over this study's boxes."""
        return Envelope(self.boxes, len(self.outputs), self.n_instants)

    def source(self, name):
        """The envelope of one source (created on first use)."""
        if name not in self.sources:
            self.sources[name] = self.new_envelope()
        return self.sources[name]

    def evaluate(self, points, source, want=None):
        """Simulate points (n, n_vars) in chunks; update the union and the source's envelope.

        Parameters
        ----------
        points : ndarray (n, n_vars)
        source : str
            The source's name (`source`).
        want : None, "all" or ndarray (n,) of int
            What to return: nothing, every value, or each point's outputs at its own instant.

        Returns
        -------
        None, numpy.ndarray (n, n_outputs, n_instants) float32, or numpy.ndarray (n, n_outputs)
        """
        points = np.atleast_2d(points)
        if want is None:
            values = None
        elif isinstance(want, str):
            values = np.empty((len(points), len(self.outputs), self.n_instants), dtype=np.float32)
        else:
            values = np.empty((len(points), len(self.outputs)))
        envelope = self.source(source)
        for part, raw in self.runs(points):
            chunk, chunk_values = points[part], output_values(raw, self.outputs)
            self.envelope.update(chunk, chunk_values)
            envelope.update(chunk, chunk_values)
            if isinstance(want, str):
                values[part] = chunk_values
            elif want is not None:
                values[part] = chunk_values[np.arange(len(chunk)), :, np.asarray(want)[part]]
        return values

    def peaks(self):
        """(n_outputs, n_alpha) peak widths of the union so far (1 where there is none)."""
        width = self.envelope.bounds[..., 1] - self.envelope.bounds[..., 0]
        width = np.where(np.isfinite(width), width, 0.0).max(axis=2)
        return np.where(width > 0, width, 1.0)


def all_corners(box):
    """The 2^n corners of a box (n_vars, 2)."""
    n = box.shape[0]
    codes = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1
    return np.where(codes == 1, box[None, :, 1], box[None, :, 0])


def edge_batches(box, edges_per_batch):
    """Every edge of a box as batches of (starts, ends), each (m, n_vars)."""
    n = box.shape[0]
    for free in range(n):
        others = [j for j in range(n) if j != free]
        for first in range(0, 2 ** (n - 1), edges_per_batch):
            codes = (np.arange(first, min(first + edges_per_batch, 2 ** (n - 1)))[:, None]
                     >> np.arange(n - 1)[None, :]) & 1
            starts = np.empty((len(codes), n))
            starts[:, others] = np.where(codes == 1, box[others, 1], box[others, 0])
            starts[:, free] = box[free, 0]
            ends = starts.copy()
            ends[:, free] = box[free, 1]
            yield starts, ends


def find_jumps(search, points, values, peaks):
    """Jumps between neighbouring points of sampled segments, per window of instants.

    Parameters
    ----------
    points : ndarray (m, p, n_vars)
    values : ndarray (m, p, n_outputs, n_instants)
    peaks : ndarray (n_outputs,)

    Returns
    -------
    list of tuple
        (a_point, b_point, a_values, b_values, window) per jump, values restricted to the window.
    """
    jumps = []
    scale = (1.0 / peaks).astype(np.float32)[None, None, :, None]
    step = np.abs(np.diff(values, axis=1)) * scale  # (m, p - 1, n_out, n_t)
    step = step.max(axis=2)
    for window in search.windows:
        window_step = step[:, :, window].max(axis=2)  # (m, p - 1)
        before = np.pad(window_step[:, :-1], ((0, 0), (1, 0)), constant_values=np.nan)
        after = np.pad(window_step[:, 1:], ((0, 0), (0, 1)), constant_values=np.nan)
        # A jump: a local maximum of the steps, twice the smaller of its neighbours (the lingering side
        # grows steeply towards the surface, so the step on that side can come close to the jump's; an
        # edge's end interval has one neighbour only).
        flagged = (window_step > JUMP) & (window_step >= np.fmax(before, after)) & \
            (window_step > 2 * np.fmin(before, after))
        for segment, i in np.argwhere(flagged):
            jumps.append((points[segment, i], points[segment, i + 1], values[segment, i][:, window],
                          values[segment, i + 1][:, window], window))
    return jumps


def bisect_jumps(search, jumps, peaks, source):
    """Bisect every jump `JUMP_BISECTIONS` times, all jumps in lockstep (one batch per step).

    At each step the half across which the outputs of the jump's window differ
    most (relative to the peak widths) holds the jump.  Returns the simulations run.
    """
    if len(jumps) > CHUNK:
        return sum(bisect_jumps(search, jumps[i:i + CHUNK], peaks, source) for i in range(0, len(jumps), CHUNK))
    if not jumps:
        return 0
    a_points = np.array([jump[0] for jump in jumps])
    b_points = np.array([jump[1] for jump in jumps])
    a_values = [jump[2] for jump in jumps]
    b_values = [jump[3] for jump in jumps]
    windows = [jump[4] for jump in jumps]
    for _ in range(JUMP_BISECTIONS):
        middles = 0.5 * (a_points + b_points)
        values = search.evaluate(middles, source, want="all")
        for j in range(len(jumps)):
            middle_values = values[j][:, windows[j]]
            if jump_is_left(middle_values, a_values[j], b_values[j], peaks):
                b_points[j], b_values[j] = middles[j], middle_values
            else:
                a_points[j], a_values[j] = middles[j], middle_values
    return JUMP_BISECTIONS * len(jumps)


def search_segments(search, starts, ends, n_points, peaks, source, pending):
    """Sample segments at ``n_points`` points; queue their jumps in ``pending`` (bisected by the caller)."""
    points = segment_points(starts, ends, n_points)
    values = search.evaluate(points.reshape(-1, points.shape[2]), source, want="all")
    values = values.reshape(points.shape[:2] + values.shape[1:])
    pending.extend(find_jumps(search, points, values, peaks))


def search_all_edges(search, a, n_points, peaks, say):
    """Every edge of box a at ``n_points`` points, every jump bisected; returns (edges, jumps)."""
    box = search.boxes[a]
    edges_per_batch = max(1, CHUNK // n_points)
    pending, n_edges, n_jumps = [], 0, 0
    total = box.shape[0] * 2 ** (box.shape[0] - 1)
    for starts, ends in edge_batches(box, edges_per_batch):
        search_segments(search, starts, ends, n_points, peaks, "edges", pending)
        n_edges += len(starts)
        if len(pending) >= CHUNK:
            n_jumps += len(pending)
            bisect_jumps(search, pending, peaks, "edges")
            pending = []
        if n_edges % (50 * edges_per_batch) < edges_per_batch:
            say(f"  level {a}: {n_edges} of {total} edges, {n_jumps + len(pending)} jumps")
    n_jumps += len(pending)
    bisect_jumps(search, pending, peaks, "edges")
    return n_edges, n_jumps


def objectives(search, box, u, tasks, source):
    """Simulate unit-box points u (m, n_vars); each task's objective (sign times its output at its instant).

    tasks : ndarray (m, 3) of int, (output, instant, sign) per point.
    """
    values = search.evaluate(from_unit(box, u), source, want=tasks[:, 1])
    return tasks[:, 2] * values[np.arange(len(u)), tasks[:, 0]]


def corner_climb(search, a, tasks, starts, source):
    """Best-improvement climb over corners: from each start, the best of its n one-flip neighbours.

    Parameters
    ----------
    tasks : ndarray (m, 3) of int
        (output, instant, sign) per climb; sign 1 for a maximum, -1 for a minimum.
    starts : ndarray (m, n_vars)
        Corners (unit box, 0 or 1 per coordinate).

    Returns
    -------
    (numpy.ndarray, int)
        The final corners (m, n_vars) in unit coordinates and the simulations run.
    """
    box = search.boxes[a]
    n = box.shape[0]
    current = starts.astype(float).copy()
    value = objectives(search, box, current, tasks, source)
    active = np.ones(len(tasks), dtype=bool)
    n_simulated = len(tasks)
    for _ in range(MAX_CLIMB_MOVES):
        index = np.flatnonzero(active)
        if index.size == 0:
            break
        flips = np.repeat(current[index], n, axis=0)
        rows = np.arange(len(flips))
        flips[rows, np.tile(np.arange(n), len(index))] = 1.0 - flips[rows, np.tile(np.arange(n), len(index))]
        flip_values = objectives(search, box, flips, np.repeat(tasks[index], n, axis=0), source).reshape(
            len(index), n)
        n_simulated += len(flips)
        best = np.argmax(flip_values, axis=1)
        better = flip_values[np.arange(len(index)), best] > value[index]
        moved = index[better]
        current[moved] = flips.reshape(len(index), n, n)[better, best[better]]
        value[moved] = flip_values[better, best[better]]
        active[index[~better]] = False
    return current, n_simulated


def compass_search(search, a, tasks, starts, source):
    """Batched compass search in the unit box, one bound per task, every evaluation updating the envelope.

    Each iteration evaluates, for every active task, its point +-h along each
    coordinate (clipped to the box); a task moves to its best candidate when that
    is better, else halves h; it stops after `COMPASS_PATIENCE` halvings in a row,
    below `COMPASS_MIN_STEP` or after `COMPASS_MAX_ITERATIONS`.

    Returns
    -------
    int
        Simulations run.
    """
    box = search.boxes[a]
    free = np.flatnonzero(box[:, 1] > box[:, 0])
    u = unit(box, starts)
    value = objectives(search, box, u, tasks, source)
    step = np.full(len(tasks), COMPASS_STEP)
    failures = np.zeros(len(tasks), dtype=int)
    n_simulated = len(tasks)
    directions = np.concatenate([np.eye(box.shape[0])[free], -np.eye(box.shape[0])[free]])
    for _ in range(COMPASS_MAX_ITERATIONS):
        index = np.flatnonzero((failures < COMPASS_PATIENCE) & (step >= COMPASS_MIN_STEP))
        if index.size == 0:
            break
        candidates = np.clip(u[index, None, :] + step[index, None, None] * directions[None], 0.0, 1.0)
        flat = candidates.reshape(-1, box.shape[0])
        candidate_values = objectives(search, box, flat, np.repeat(tasks[index], len(directions), axis=0),
                                      source).reshape(len(index), len(directions))
        n_simulated += len(flat)
        best = np.argmax(candidate_values, axis=1)
        better = candidate_values[np.arange(len(index)), best] > value[index]
        moved = index[better]
        u[moved] = candidates[better, best[better]]
        value[moved] = candidate_values[better, best[better]]
        failures[moved] = 0
        stuck = index[~better]
        step[stuck] *= 0.5
        failures[stuck] += 1
    return n_simulated


def kink_search(search, a, instants, source):
    """Sequential linear programming on min |e1| + |e2| at each of ``instants`` over box a, in lockstep.

    Each iteration linearises (e1, e2) of every active instant by forward
    differences (in the unit box) and solves min |e1 + J1 du| + |e2 + J2 du|
    over a trust region inside the box as a linear program (``bench.reference_common.kink_step``),
    which handles the kinks of |.| exactly; a step is taken where the simulated
    e_sum falls, and the region grows or shrinks accordingly.  Starts at the
    best point known for each instant.  Returns the simulations run.
    """
    box = search.boxes[a]
    n = box.shape[0]
    o = search.outputs.index("e_sum")
    rows = [search.outputs.index("e1"), search.outputs.index("e2")]
    peak = search.peaks()[o, a]
    instants = np.asarray(instants)
    u = unit(box, search.envelope.arguments[o, a, instants, 0])
    e = search.evaluate(from_unit(box, u), source, want=instants)[:, rows] / peak
    radius = np.full(len(instants), KINK_INITIAL_RADIUS)
    n_simulated = len(instants)
    for _ in range(KINK_ITERATIONS):
        index = np.flatnonzero((radius > KINK_MIN_RADIUS) & (np.abs(e).sum(axis=1) > KINK_ZERO))
        if index.size == 0:
            break
        steps = forward_steps(u[index])  # (m, n)
        stencil = np.repeat(u[index], n, axis=0)
        stencil[np.arange(len(stencil)), np.tile(np.arange(n), len(index))] += steps.ravel()
        values = search.evaluate(from_unit(box, stencil), source, want=np.repeat(instants[index], n))
        values = values.reshape(len(index), n, len(search.outputs))
        n_simulated += len(stencil)
        trials = u[index].copy()
        for j, i in enumerate(index):
            shifted = values[j][:, rows] / peak  # (n, 2)
            jacobian = ((shifted - e[i]) / steps[j][:, None]).T
            du = kink_step(jacobian, e[i], u[i], radius[i])
            if du is not None:
                trials[j] = np.clip(u[i] + du, 0.0, 1.0)
        trial_e = search.evaluate(from_unit(box, trials), source, want=instants[index])[:, rows] / peak
        n_simulated += len(trials)
        better = np.abs(trial_e).sum(axis=1) < np.abs(e[index]).sum(axis=1)
        grown = better & (np.max(np.abs(trials - u[index]), axis=1) >= 0.99 * radius[index])
        u[index[better]], e[index[better]] = trials[better], trial_e[better]
        radius[index[grown]] *= 2.0
        radius[index[~better]] /= 4.0
    return n_simulated


def best_starts(search, a, o, side, instants, count, sources):
    """Up to ``count`` distinct starting points per instant: the best point of each source, then of the union."""
    starts = []
    for k in instants:
        points = [search.envelope.arguments[o, a, k, side]]
        points += [search.sources[name].arguments[o, a, k, side] for name in sources if name in search.sources]
        distinct = []
        for point in points:
            if np.all(np.isfinite(point)) and not any(np.array_equal(point, other) for other in distinct):
                distinct.append(point)
        starts.append(distinct[:count])
    return starts


def disputed_instants(search, a, o, side, kept):
    """The `N_LOCAL` instants of ``kept`` where the sources disagree most on one bound, and every `LOCAL_EVERY`-th."""
    disagreement = spread(np.stack([source.bounds[o, a, kept, side] for name, source in search.sources.items()
                                    if name != "nominal"]))
    chosen = set(np.asarray(kept)[np.argsort(-disagreement, kind="stable")[:N_LOCAL]].tolist())
    chosen |= set(np.asarray(kept)[::LOCAL_EVERY].tolist())
    return np.array(sorted(chosen))


def build(name, verbose=True, path=None):
    """Run the searches of one scenario and write its reference.

    Parameters
    ----------
    name : str
        One of `SCENARIOS`.
    verbose : bool
        Print each stage's time and statistics.
    path : str or pathlib.Path, optional
        Where the ``.npz`` goes (default `cache_path`).

    Returns
    -------
    dict
        What was written (see `load`).
    """
    started = time.perf_counter()
    say = stage_printer(verbose, prefix=f"{name}: ")

    scenario_ = scenario(name)
    search = Search(scenario_)
    n = len(search.indices)
    kept = instants_of(name, scenario_.simulation)
    rng = np.random.default_rng(int(scenario_key(scenario_)[:8], 16))
    search.evaluate(search.nominal[None], "nominal")
    stats = {"n_parameters": n, "uncertain": list(scenario_.uncertain)}

    for a in search.levels:
        box = search.boxes[a]
        if n <= MAX_CORNER_VARIABLES:
            search.evaluate(all_corners(box), "corners")
        else:
            codes = rng.integers(0, 2, size=(N_SAMPLES, n))
            search.evaluate(np.where(codes == 1, box[:, 1], box[:, 0]), "random corners")
        search.evaluate(box[:, 0] + rng.random((N_SAMPLES, n)) * (box[:, 1] - box[:, 0]), "samples")
    say(f"corners ({'all' if n <= MAX_CORNER_VARIABLES else 'random'}) and {N_SAMPLES} samples per level; "
        f"{search.n_simulations} simulations")

    edge_points = EDGE_POINTS.get(n, DEFAULT_EDGE_POINTS)
    stats["edge_points"] = edge_points
    if n <= MAX_EDGE_VARIABLES:
        stats["edges"], stats["jumps"] = 0, 0
        for a in search.levels:
            peaks = search.peaks()[:, a]
            n_edges, n_jumps = search_all_edges(search, a, edge_points, peaks, say)
            stats["edges"] += n_edges
            stats["jumps"] += n_jumps
        say(f"every edge at {edge_points} points: {stats['edges']} edges, {stats['jumps']} jumps bisected "
            f"{JUMP_BISECTIONS} times; {search.n_simulations} simulations")
    else:
        stats["climbs"], stats["jumps"] = 0, 0
        for a in search.levels:
            box = search.boxes[a]
            tasks, starts = [], []
            for o, output in enumerate(search.outputs):
                for side, sign in ((0, -1), (1, 1)):
                    if output == "e_sum" and side == 0:
                        continue
                    for k in kept:
                        # The best point of the union, of the random corners and of the samples (rounded).
                        points = best_starts(search, a, o, side, [k], CLIMB_STARTS,
                                             ("random corners", "samples"))[0]
                        for point in points:
                            tasks.append((o, k, sign))
                            starts.append(np.round(unit(box, point)))
            tasks = np.array(tasks)
            final, _ = corner_climb(search, a, tasks, np.array(starts), "corner climb")
            stats["climbs"] += len(tasks)
            finals = np.unique(final, axis=0)
            starts_, ends_ = [], []
            for corner in finals:
                for i in range(n):
                    other = corner.copy()
                    other[i] = 1.0 - other[i]
                    starts_.append(np.minimum(corner, other))
                    ends_.append(np.maximum(corner, other))
            starts_, ends_ = np.unique(np.hstack([starts_, ends_]), axis=0).reshape(-1, 2, n).transpose(1, 0, 2)
            peaks = search.peaks()[:, a]
            pending = []
            for first in range(0, len(starts_), max(1, CHUNK // edge_points)):
                part = slice(first, first + max(1, CHUNK // edge_points))
                search_segments(search, from_unit(box, starts_[part]), from_unit(box, ends_[part]), edge_points,
                                peaks, "climbed edges", pending)
            stats["jumps"] += len(pending)
            bisect_jumps(search, pending, peaks, "climbed edges")
            say(f"level {a}: {len(tasks)} corner climbs to {len(finals)} corners, their {len(starts_)} edges at "
                f"{edge_points} points, {len(pending)} jumps bisected; {search.n_simulations} simulations")

    stats["compass_bounds"], stats["compass_simulations"] = 0, 0
    sources = [source for source in search.sources if source != "nominal"]
    for a in search.levels:
        tasks, starts = [], []
        for o, output in enumerate(search.outputs):
            for side, sign in ((0, -1), (1, 1)):
                if output == "e_sum" and side == 0:
                    continue
                chosen = kept if name == "all" else disputed_instants(search, a, o, side, kept)
                for k, points in zip(chosen, best_starts(search, a, o, side, chosen, 2, sources)):
                    for point in points:
                        tasks.append((o, k, sign))
                        starts.append(point)
        simulations = compass_search(search, a, np.array(tasks), np.array(starts), "compass")
        stats["compass_bounds"] += len(tasks)
        stats["compass_simulations"] += simulations
        say(f"level {a}: compass search from {len(tasks)} starts, {simulations} simulations")

    o_sum = search.outputs.index("e_sum")
    stats["kink_instants"], stats["kink_simulations"] = 0, 0
    for a in search.levels:
        peak = search.peaks()[o_sum, a]
        instants = [k for k in kept if search.envelope.bounds[o_sum, a, k, 0] > KINK_THRESHOLD * peak]
        simulations = kink_search(search, a, instants, "kink search") if instants else 0
        stats["kink_instants"] += len(instants)
        stats["kink_simulations"] += simulations
        say(f"level {a}: kink search on {len(instants)} minima of e_sum, {simulations} simulations")

    bounds = search.envelope.bounds[:, :, kept].copy()
    peaks = search.peaks()
    source_errors = {}
    for source_name, source in search.sources.items():
        if source_name == "nominal":
            continue
        error = relative_errors(source.bounds[:, search.levels][:, :, kept], bounds[:, search.levels],
                                peaks[:, search.levels])
        source_errors[source_name] = {"worst": float(error.max()), "above_1e-3": int(np.sum(error > 1e-3)),
                                      "above_1e-4": int(np.sum(error > 1e-4))}
        say(f"  {source_name}: worst bound error {error.max():.2e} of the peak, "
            f"{int(np.sum(error > 1e-3))} bounds off by more than 1e-3, {int(np.sum(error > 1e-4))} by 1e-4")
    settings = {"command": f"{COMMAND} {name}", "scenario": scenario_.to_dict(), "stats": stats,
                "sources": source_errors, "n_simulations": search.n_simulations,
                "jump_threshold_relative_to_peak": JUMP, "jump_bisections": JUMP_BISECTIONS,
                "samples_per_level": N_SAMPLES, "compass": {"step": COMPASS_STEP, "min_step": COMPASS_MIN_STEP,
                                                            "patience": COMPASS_PATIENCE,
                                                            "max_iterations": COMPASS_MAX_ITERATIONS,
                                                            "disputed_per_bound": N_LOCAL, "every": LOCAL_EVERY},
                "kink_search": {"iterations": KINK_ITERATIONS, "initial_radius": KINK_INITIAL_RADIUS,
                                "fd_step": FD_STEP, "threshold": KINK_THRESHOLD},
                "build_s": time.perf_counter() - started, "versions": versions()}
    data = {"bounds": bounds, "instants": kept, "t": search.simulator.times[kept],
            "outputs": np.array(search.outputs), "alpha_levels": search.alpha_levels, "boxes": search.boxes,
            "uncertain": np.array(scenario_.uncertain), "scenario_key": np.array(scenario_key(scenario_)),
            "fingerprint": fingerprint(scenario_), "settings": np.array(json.dumps(settings))}
    path = pathlib.Path(path) if path is not None else cache_path(name)
    np.savez_compressed(path, **data)
    say(f"wrote {path}: {search.n_simulations} simulations in {settings['build_s']:.0f} s")
    return load(name, path)


def cache_path(name):
    """``bench/reference_many_<name>.npz``."""
    return DIRECTORY / f"reference_many_{name}.npz"


def load(name, path=None):
    """A cached reference as a dict, with ``stale``: the reasons it may not fit the code (empty if none).

    Parameters
    ----------
    name : str
        One of `SCENARIOS`.
    path : str or pathlib.Path, optional

    Returns
    -------
    dict
        ``bounds`` (n_outputs, n_alpha, len(instants), 2), ``instants``, ``t``, ``outputs``,
        ``alpha_levels``, ``boxes``, ``uncertain``, ``settings`` (decoded), ``stale`` (list of str).

    Raises
    ------
    FileNotFoundError
        With the command that builds it.
    """
    path = pathlib.Path(path) if path is not None else cache_path(name)
    data = read_npz(path, f"{path} is missing; build it with `{COMMAND} {name}`")
    current = scenario(name)
    stale = []
    if str(data["scenario_key"]) != scenario_key(current):
        stale.append("the scenario's settings changed")
    elif current.uncertain != data["uncertain"]:
        stale.append("the uncertain parameters changed")
    else:
        peaks = np.max(data["bounds"][..., 1] - data["bounds"][..., 0], axis=(1, 2))
        rows = [data["outputs"].index(output) for output in ("e1", "e2", "xp", "yp")]
        difference = fingerprint_offset(fingerprint(current), data["fingerprint"], peaks[rows][None, :, None])
        if difference > FINGERPRINT_TOLERANCE:
            stale.append(f"the simulator's numbers changed (fingerprint off by {difference:.1e} of the peak)")
    data["stale"] = stale
    return data


def main(argv=None):
    """Build the references named in ``argv`` (default: all of `SCENARIOS`)."""
    names = list(sys.argv[1:] if argv is None else argv) or list(SCENARIOS)
    for name in names:
        if name not in SCENARIOS:
            raise SystemExit(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    for name in names:
        build(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())

