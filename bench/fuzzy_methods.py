"""Benchmark of fuzzy envelope methods on the paper preset, against an exhaustive-search reference.

Every method runs in this process on the same closed loop (the paper preset:
v1, v2, d1, d2 triangular +-5 %, alpha = 0, 0.5, 1, 2001 instants, five outputs)
and is compared with ``bench/reference_envelope.npz`` (``python -m bench.reference``,
rebuilt first when it is missing or stale: ``bench.reference.load_or_build``):

a) the paper's protocol: Differential Evolution (DE/rand/1/bin, population 40,
   100 generations, CR = F = 0.8; ``uncertainty.search.de``, one batched simulation per
   generation) per instant, per bound and per alpha-level, the objective being
   one output at one instant; timed on a sample of instants and extrapolated;
b) the obvious Python approach: ``scipy.optimize.differential_evolution`` with the
   same settings, each evaluation a ``scipy.integrate.solve_ivp`` run of the numpy
   closed loop of ``bench.simulation``; timed on its first evaluations, extrapolated;
c) Monte Carlo: 10,000 uniform samples per alpha-cut box;
d) the vertex method: the 2^n corners of each box;
e) Hanss's transformation method, reduced form (and, as an extra row, its general form);
f) pyfuzzy-toolbox's ``FuzzyODESolver`` on the same closed loop, when it is installed;
g) ours: ``uncertainty.analyze``.

The reference shares nothing with the analysis but the simulator (none of the
analysis' points is among its sources).  Ours (g) is rated against it: its
error is how far the reference beats it (how much it missed), relative to the
reference envelope's peak width for that output and level, the largest over
outputs, the non-degenerate alpha-levels (0 and 0.5) and instants.  Every other
method is rated against the best known value: elementwise the better of the
reference and this run's analysis (both values actually simulated, so both
attained); its error is the largest |bound - best known|.  Bounds are "inner"
when they all lie inside the envelope they are rated against, "outer" when they
all contain it, "mixed" otherwise.
"""

import contextlib
import importlib.metadata
import io
import itertools
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import differential_evolution as scipy_differential_evolution

import uncertainty
from bench import Table
from bench.reference import COMMAND as REFERENCE_COMMAND
from bench.reference import load_or_build as load_reference
from bench.simulation import IVP_OPTIONS, NumpyClosedLoop, solve_ivp_errors
from tests.fixed_step import one_substep
from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.search import de
from uncertainty.search.analysis import fuzzy_parameters
from uncertainty.search.envelope import output_values
from uncertainty.search.seeds import corners
from uncertainty.simulation.simulate import Simulator

SEED = 20261213
#: Instants (s) at which the paper's protocol (a) is run for e_sum: the early peak
#: and the first velocity reversals of joints 2 and 1 (docs/model.md).
PAPER_INSTANTS_S = (0.025, 0.160, 0.840)
PAPER_OUTPUT = "e_sum"
#: scipy's DE (b) is timed on this many evaluations, at this instant, alpha = 0, maximum of e_sum.
SCIPY_EVALUATIONS = 3
SCIPY_INSTANT_S = 0.840
MONTE_CARLO_SAMPLES = 10_000
CHUNK = 500
#: A bound within this fraction of the peak width of the reference counts as equal to it.
INSIDE_TOLERANCE = 1e-9
#: An instant's e_sum maximum is "off the corners" when it exceeds every corner by more than this
#: fraction of the peak width.
OFF_CORNER = 1e-3
#: pyfuzzy-toolbox: points per uncertain variable of its grid (2 = the corners, its smallest),
#: and the default of ``FuzzyODESolver.solve`` (for the extrapolation).
PYFUZZY_GRID_POINTS = 2
PYFUZZY_DEFAULT_GRID_POINTS = 20


class Problem:
    """The paper preset, its simulator and boxes, and the reference envelope to compare with.

    Parameters
    ----------
    reference : dict
        As returned by ``bench.reference.load``.
    """

    def __init__(self, reference):
        self.scenario = one_substep(preset("paper"))  # the reference's model: one RK4 step of 1 ms
        self.simulator = Simulator.from_scenario(self.scenario)
        self.outputs = tuple(self.scenario.analysis.outputs)
        self.alpha_levels = np.asarray(self.scenario.alpha_levels, dtype=float)
        self.numbers = fuzzy_parameters(self.scenario)
        self.boxes = np.array([alpha_cut_box(self.numbers, level) for level in self.alpha_levels])
        self.levels = [a for a in range(len(self.boxes)) if np.any(self.boxes[a][:, 1] > self.boxes[a][:, 0])]
        self.nominal = np.array([number.nominal for number in self.numbers])
        self.indices = [INDEX[name] for name in self.scenario.uncertain]
        self.n_instants = self.scenario.simulation.n_steps + 1
        self.reference = reference["bounds"]
        self.peaks = np.max(self.reference[..., 1] - self.reference[..., 0], axis=2)
        self.stale = []
        if reference["outputs"] != self.outputs:
            self.stale.append(f"outputs {reference['outputs']} != {self.outputs}")
        if not np.allclose(reference["boxes"], self.boxes, rtol=1e-14, atol=0):
            self.stale.append("the alpha-cut boxes differ")

    def plants(self, points):
        """Parameter vectors (n, n_parameters) of points (n, n_vars) of the uncertain parameters."""
        plants = np.tile(self.scenario.robot, (len(points), 1))
        plants[:, self.indices] = points
        return plants

    def raw(self, points):
        """Raw roll-out outputs (n, n_instants, 6) of points (n, n_vars), one batched call."""
        return self.simulator.outputs(self.plants(np.atleast_2d(points)))[1]

    def level_bounds(self, points, membership):
        """Bounds (n_outputs, n_alpha, n_instants, 2) over the points each level owns, simulated in chunks.

        Parameters
        ----------
        points : numpy.ndarray, shape (n, n_vars)
            Every point is simulated once.
        membership : numpy.ndarray of bool, shape (n, n_alpha)
            Which levels' bounds each point's trajectory enters.

        Returns
        -------
        numpy.ndarray
            NaN at levels that own no point.
        """
        bounds = np.empty((len(self.outputs), len(self.boxes), self.n_instants, 2))
        bounds[..., 0], bounds[..., 1] = np.inf, -np.inf
        for start in range(0, len(points), CHUNK):
            values = output_values(self.raw(points[start:start + CHUNK]), self.outputs)
            for a in range(len(self.boxes)):
                mine = membership[start:start + CHUNK, a]
                if np.any(mine):
                    bounds[:, a, :, 0] = np.minimum(bounds[:, a, :, 0], values[mine].min(axis=0))
                    bounds[:, a, :, 1] = np.maximum(bounds[:, a, :, 1], values[mine].max(axis=0))
        return np.where(np.isfinite(bounds), bounds, np.nan)

    def best_known(self, analysis_bounds):
        """Elementwise the better of the reference and ``analysis_bounds`` (both simulated values)."""
        return np.stack([np.minimum(self.reference[..., 0], analysis_bounds[..., 0]),
                         np.maximum(self.reference[..., 1], analysis_bounds[..., 1])], axis=-1)

    def compare(self, bounds, against=None, outputs=None, missed_only=False):
        """Errors relative to the reference's peak width, and whether the bounds are inner or outer.

        Parameters
        ----------
        bounds : numpy.ndarray, shape (n_outputs, n_alpha, n_instants, 2)
            NaN where the method gives no bound (those are skipped).
        against : numpy.ndarray, optional
            The envelope to rate against (default: the reference).
        outputs : sequence of str, optional
            Compare only these outputs (default: all).
        missed_only : bool
            The error is how far ``against`` beats ``bounds`` (what they missed), not
            |bounds - against|.

        Returns
        -------
        Comparison
        """
        against = self.reference if against is None else against
        rows = [self.outputs.index(name) for name in (outputs or self.outputs)]
        mine = bounds[rows][:, self.levels]
        target = against[rows][:, self.levels]
        scale = self.peaks[rows][:, self.levels][:, :, None, None]
        known = np.isfinite(mine)
        difference = np.where(known, (mine - target) / scale, 0.0)
        # Per bound: how far it lies outside the envelope rated against, and how far inside.
        beyond = np.maximum(np.stack([-difference[..., 0], difference[..., 1]], axis=-1), 0.0)
        short = np.maximum(np.stack([difference[..., 0], -difference[..., 1]], axis=-1), 0.0)
        error = short if missed_only else np.abs(difference)
        tolerance = INSIDE_TOLERANCE
        inside, outside = beyond.max() <= tolerance, short.max() <= tolerance
        kind = "equal" if inside and outside else "inner" if inside else "outer" if outside else "mixed"
        o, a, k, side = np.unravel_index(int(np.argmax(error)), error.shape)
        location = (self.outputs[rows[o]], float(self.alpha_levels[self.levels[a]]), float(self.simulator.times[k]),
                    ("lower", "upper")[side])
        return Comparison(float(error.max()), kind, float(beyond.max()), int(np.sum(error > 1e-3)),
                          int(np.sum(error > 1e-4)), int(np.sum(beyond > tolerance)), int(known.sum()), location)


@dataclass(frozen=True)
class Comparison:
    """A method's bounds against an envelope (errors relative to the reference's peak width).

    Attributes
    ----------
    worst : float
        Largest error: |bound - envelope|, or how far the envelope beats the bound.
    kind : str
        "equal", "inner", "outer" or "mixed".
    beyond : float
        Largest amount by which a bound lies outside the envelope.
    n_above_1e3, n_above_1e4 : int
        Bounds whose error exceeds 1e-3 and 1e-4.
    n_beyond : int
        Bounds outside the envelope.
    n_bounds : int
        Bounds compared.
    location : tuple
        (output, alpha-level, t, side) of the worst error.
    """

    worst: float
    kind: str
    beyond: float
    n_above_1e3: int
    n_above_1e4: int
    n_beyond: int
    n_bounds: int
    location: tuple

    def cells(self, where=""):
        """The table's two cells: the worst error (with ``where``) and the kind."""
        kind = self.kind if self.kind in ("equal", "inner") else f"{self.kind} (out {self.beyond:.0e})"
        return f"{self.worst:.1e}{where}", kind


def ours(problem):
    """g) ``uncertainty.analyze`` on the preset: (result, measured seconds)."""
    start = time.perf_counter()
    result = uncertainty.analyze(problem.scenario, progress=False)
    return result, time.perf_counter() - start


def paper_protocol(problem):
    """a) The paper's DE per instant, bound and level for `PAPER_OUTPUT` at `PAPER_INSTANTS_S`.

    Returns
    -------
    dict
        ``bounds`` (NaN but at the sampled instants), ``seconds`` and ``simulations`` measured,
        ``runs`` (DE runs) and ``instants`` (indices).
    """
    settings = problem.scenario.analysis
    o = problem.outputs.index(PAPER_OUTPUT)
    instants = [round(t / problem.scenario.simulation.dt) for t in PAPER_INSTANTS_S]
    bounds = np.full(problem.reference.shape, np.nan)
    rng = de.make_rng(SEED)
    simulations = runs = 0
    start = time.perf_counter()
    for k in instants:
        for a in problem.levels:
            for side, sign in ((0, 1.0), (1, -1.0)):
                def objective(points, k=k, sign=sign):
                    return sign * output_values(problem.raw(points)[:, k:k + 1], (PAPER_OUTPUT,))[:, 0, 0]

                found = de.differential_evolution(
                    objective, problem.boxes[a], population_per_variable=settings.population_per_variable,
                    generations=settings.generations, crossover=settings.crossover, mutation=settings.mutation,
                    seed=rng)
                bounds[o, a, k, side] = sign * found.fun
                simulations += found.n_evaluations
                runs += 1
    return {"bounds": bounds, "seconds": time.perf_counter() - start, "simulations": simulations, "runs": runs,
            "instants": instants}


class _BudgetSpent(Exception):
    """Raised by the objective of `scipy_protocol` to stop scipy's DE after the timed evaluations."""


def scipy_protocol(problem):
    """b) ``scipy.optimize.differential_evolution`` + ``solve_ivp``, timed on its first evaluations.

    Returns
    -------
    dict
        ``seconds`` and ``evaluations`` measured, the mean right-hand-side evaluations per
        solve_ivp run (``nfev``), the points evaluated and their values (``points``, ``values``),
        and ``per_run`` (evaluations of one DE run with these settings).
    """
    settings = problem.scenario.analysis
    k = round(SCIPY_INSTANT_S / problem.scenario.simulation.dt)
    box = problem.boxes[problem.levels[0]]
    evaluated = []

    def objective(x):
        if len(evaluated) >= SCIPY_EVALUATIONS:
            raise _BudgetSpent
        errors, nfev = solve_ivp_errors(problem.simulator, problem.plants(x[None])[0])
        value = abs(errors[k, 0]) + abs(errors[k, 1])
        evaluated.append((np.array(x), value, nfev))
        return -value

    start = time.perf_counter()
    with contextlib.suppress(_BudgetSpent):
        scipy_differential_evolution(objective, box, strategy="rand1bin", popsize=settings.population_per_variable,
                                     maxiter=settings.generations, mutation=settings.mutation,
                                     recombination=settings.crossover, polish=False, tol=0.0, atol=0.0, rng=SEED)
    seconds = time.perf_counter() - start
    per_run = settings.population_per_variable * len(problem.indices) * (settings.generations + 1)
    return {"seconds": seconds, "evaluations": len(evaluated), "nfev": float(np.mean([e[2] for e in evaluated])),
            "points": np.array([e[0] for e in evaluated]), "values": np.array([e[1] for e in evaluated]),
            "instant": k, "per_run": per_run}


def monte_carlo(problem):
    """c) `MONTE_CARLO_SAMPLES` uniform samples per non-degenerate box (seeded), plus the nominal run.

    Each level's bounds come from its own samples.  Returns (bounds, simulations, seconds).
    """
    rng = np.random.default_rng(SEED)
    points = [problem.nominal[None]]
    membership = [[a not in problem.levels for a in range(len(problem.boxes))]]
    for a in problem.levels:
        box = problem.boxes[a]
        points.append(box[:, 0] + rng.random((MONTE_CARLO_SAMPLES, len(box))) * (box[:, 1] - box[:, 0]))
        membership += [[b == a for b in range(len(problem.boxes))]] * MONTE_CARLO_SAMPLES
    points, membership = np.vstack(points), np.array(membership)
    start = time.perf_counter()
    bounds = problem.level_bounds(points, membership)
    return bounds, len(points), time.perf_counter() - start


def level_points(problem):
    """The corners of every box (the nominal point for a degenerate one), with the level each comes from."""
    points, origin = [], []
    for a, box in enumerate(problem.boxes):
        vertices = corners(box)
        points.append(vertices)
        origin += [a] * len(vertices)
    return np.vstack(points), np.array(origin)


def vertex_method(problem):
    """d) The 2^n corners of each level's box, each level bounded by its own corners.

    Returns (bounds, simulations, seconds).
    """
    points, origin = level_points(problem)
    membership = origin[:, None] == np.arange(len(problem.boxes))[None, :]
    start = time.perf_counter()
    bounds = problem.level_bounds(points, membership)
    return bounds, len(points), time.perf_counter() - start


def transformation_reduced(problem):
    """e) Hanss's transformation method, reduced form (Hanss 2002).

    At level j each variable takes the two endpoints of its alpha-cut, combined
    in the full factorial (2^n points, the box's corners; one point at alpha = 1),
    and the points of all higher levels are re-used at the lower ones: a level's
    bounds are the min and max over its own points and those of every higher level.

    Returns (bounds, simulations, seconds).
    """
    points, origin = level_points(problem)
    order = np.argsort(problem.alpha_levels)
    rank = np.empty(len(order), dtype=int)
    rank[order] = np.arange(len(order))
    membership = rank[origin][:, None] >= rank[None, :]
    start = time.perf_counter()
    bounds = problem.level_bounds(points, membership)
    return bounds, len(points), time.perf_counter() - start


def transformation_general(problem):
    """e') Hanss's transformation method, general form (Hanss 2002).

    At level j of levels mu_0 < ... < mu_m each variable takes the 2 (m - j) + 1
    values a_j, ..., a_m = b_m, ..., b_j (its cut's endpoints at level j and at
    every higher level), combined in the full factorial; a level's bounds are the
    min and max over its own combinations (which contain those of higher levels).

    Returns (bounds, simulations, seconds).
    """
    order = np.argsort(problem.alpha_levels)
    arrays = []
    for j in range(len(order)):
        higher = problem.boxes[order[j:]]  # (m - j + 1, n_vars, 2)
        arrays.append([np.unique(higher[:, i, :]) for i in range(higher.shape[1])])
    points = np.array(list(itertools.product(*arrays[0])))
    membership = np.zeros((len(points), len(problem.boxes)), dtype=bool)
    for j, level_arrays in enumerate(arrays):
        membership[:, order[j]] = np.all([np.isin(points[:, i], values) for i, values in enumerate(level_arrays)],
                                         axis=0)
    start = time.perf_counter()
    bounds = problem.level_bounds(points, membership)
    return bounds, len(points), time.perf_counter() - start


def import_pyfuzzy():
    """``(FuzzyODESolver, FuzzyNumber)`` of pyfuzzy-toolbox, or None when it is not installed.

    Its import prints a line about joblib; that is kept out of the table.
    """
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            from fuzzy_systems.dynamics import FuzzyNumber, FuzzyODESolver
    except ImportError:
        return None
    return FuzzyODESolver, FuzzyNumber


def pyfuzzy(problem):
    """f) pyfuzzy-toolbox's ``FuzzyODESolver`` on the closed loop of ``bench.simulation``.

    Fuzzy parameters v1, v2, d1, d2 as its triangular numbers, crisp initial
    state, ``n_alpha_cuts = 3`` (alpha = 0, 0.5, 1), ``t_eval`` the 2001 instants,
    its defaults otherwise (RK45, rtol 1e-6, atol 1e-9), serial (``n_jobs = 1``;
    joblib is not installed), its standard method with `PYFUZZY_GRID_POINTS`
    points per variable.  It returns per-state envelopes, from which only e1 and
    e2 (= reference - joint angle) follow.

    Returns
    -------
    dict or None
        None when pyfuzzy-toolbox is not installed; else ``bounds`` (e1, e2 only),
        ``seconds``, ``simulations``, ``per_run`` and ``cuts`` (its alpha = 0.5 cuts).
    """
    imported = import_pyfuzzy()
    if imported is None:
        return None
    fuzzy_ode_solver, fuzzy_number = imported
    names = problem.scenario.uncertain
    simulator = problem.simulator
    current = {"key": None, "loop": None, "runs": 0}

    def closed_loop(t, y, **values):
        # One NumpyClosedLoop per parameter vector: a new vector starts a new solve_ivp run.
        key = tuple(float(values[name]) for name in names)
        if key != current["key"]:
            plant = problem.plants(np.array(key)[None])[0]
            current.update(key=key, loop=NumpyClosedLoop(plant, simulator.model_parameters, simulator.trajectory),
                           runs=current["runs"] + 1)
        return current["loop"](t, y)

    params = {name: fuzzy_number.triangular(center=number.nominal, spread=number.nominal - number.alpha_cut(0.0)[0])
              for name, number in zip(names, problem.numbers, strict=True)}
    solver = fuzzy_ode_solver(closed_loop, (float(simulator.times[0]), float(simulator.times[-1])),
                              list(map(float, simulator.initial_state)), params=params, n_alpha_cuts=3,
                              t_eval=simulator.times, n_jobs=1)
    start = time.perf_counter()
    solution = solver.solve(method="standard", n_grid_points=PYFUZZY_GRID_POINTS)
    seconds = time.perf_counter() - start
    qd = simulator.reference_outputs[0:2]  # (2, n_instants)
    bounds = np.full(problem.reference.shape, np.nan)
    for row, alpha in enumerate(solution.alphas):
        a = int(np.argmin(np.abs(problem.alpha_levels - alpha)))
        for joint, name in enumerate(("e1", "e2")):
            o = problem.outputs.index(name)
            bounds[o, a, :, 0] = qd[joint] - solution.y_max[row, joint]
            bounds[o, a, :, 1] = qd[joint] - solution.y_min[row, joint]
    cuts = {name: tuple(float(v) for v in number.alpha_cut(0.5)) for name, number in params.items()}
    return {"bounds": bounds, "seconds": seconds, "simulations": current["runs"],
            "version": importlib.metadata.version("pyfuzzy-toolbox"),
            "per_run": seconds / current["runs"],
            "cuts": cuts, "alphas": tuple(float(a) for a in solution.alphas)}


def _count(n, extrapolated=False):
    return f"{n:,}{'*' if extrapolated else ''}"


def _seconds(s, extrapolated=False):
    text = f"{s:.3g}" if s >= 1e4 else f"{s:.1f}" if s >= 10 else f"{s:.2f}"
    return text + ("*" if extrapolated else "")


def _ratio(ratio):
    if ratio >= 1e5:
        return f"{ratio:.2e}"
    return f"{ratio:,.0f}" if ratio >= 10 else f"{ratio:.2f}" if ratio >= 0.01 else f"{ratio:.1e}"


def _duration(seconds):
    """Seconds in the largest fitting unit (s, h, days, years)."""
    for unit, size in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def run():
    """Measure every method in this process and return the table.

    Returns
    -------
    bench.Table
    """
    started = time.perf_counter()
    reference, rebuilt_because = load_reference()
    problem = Problem(reference)
    problem.raw(problem.nominal)  # load the compiled roll-out before anything is timed
    n_outputs, n_instants = len(problem.outputs), problem.n_instants
    n_levels = len(problem.levels)
    table = Table(f"fuzzy envelope methods, paper preset ({', '.join(problem.scenario.uncertain)} triangular "
                  f"+-5 %, alpha = {', '.join(f'{a:g}' for a in problem.alpha_levels)}, {n_instants} instants, "
                  f"outputs {', '.join(problem.outputs)})",
                  ("method", "simulations", "wall s", "ratio to ours", "worst error / peak", "bounds"))

    result, ours_s = ours(problem)
    ours_error = problem.compare(result.bounds, missed_only=True)
    best = problem.best_known(result.bounds)

    def add(method, simulations, seconds, error, extrapolated=False):
        table.add_row(method, simulations, _seconds(seconds, extrapolated), _ratio(seconds / ours_s), *error)

    paper = paper_protocol(problem)
    per_instant = paper["seconds"] / len(paper["instants"])
    paper_s = per_instant * n_instants * n_outputs
    paper_runs = 2 * n_levels * n_instants * n_outputs
    paper_simulations = paper["simulations"] // paper["runs"] * paper_runs
    add("a) paper protocol: DE 40 x 100 per instant, bound, level", _count(paper_simulations, True), paper_s,
        problem.compare(paper["bounds"], best, (PAPER_OUTPUT,)).cells(f" ({len(paper['instants'])} t)"), True)

    ivp = scipy_protocol(problem)
    per_evaluation = ivp["seconds"] / ivp["evaluations"]
    ivp_evaluations = ivp["per_run"] * paper_runs
    ivp_s = per_evaluation * ivp_evaluations
    add("b) scipy differential_evolution + solve_ivp, per instant", _count(ivp_evaluations, True), ivp_s,
        ("n/a", "n/a"), True)

    mc_bounds, mc_simulations, mc_s = monte_carlo(problem)
    add(f"c) Monte Carlo, {MONTE_CARLO_SAMPLES:,} uniform samples per box", _count(mc_simulations), mc_s,
        problem.compare(mc_bounds, best).cells())
    vertex_bounds, vertex_simulations, vertex_s = vertex_method(problem)
    add("d) vertex method: 2^n corners per level", _count(vertex_simulations), vertex_s,
        problem.compare(vertex_bounds, best).cells())
    reduced_bounds, reduced_simulations, reduced_s = transformation_reduced(problem)
    add("e) transformation method (Hanss), reduced form", _count(reduced_simulations), reduced_s,
        problem.compare(reduced_bounds, best).cells())
    general_bounds, general_simulations, general_s = transformation_general(problem)
    add("e') transformation method (Hanss), general form", _count(general_simulations), general_s,
        problem.compare(general_bounds, best).cells())

    fuzzy_ode = pyfuzzy(problem)
    if fuzzy_ode is None:
        table.add_row("f) pyfuzzy-toolbox FuzzyODESolver", "-", "-", "-", "not run", "not installed")
    else:
        add(f"f) pyfuzzy-toolbox FuzzyODESolver, {PYFUZZY_GRID_POINTS} grid points", _count(fuzzy_ode["simulations"]),
            fuzzy_ode["seconds"], problem.compare(fuzzy_ode["bounds"], best, ("e1", "e2")).cells(" (e1, e2)"))
    add("g) ours: uncertainty.analyze", _count(result.n_simulations), ours_s, ours_error.cells())

    ivp_ours = output_values(problem.raw(ivp["points"])[:, ivp["instant"]:ivp["instant"] + 1],
                             (PAPER_OUTPUT,))[:, 0, 0]
    o_paper = problem.outputs.index(PAPER_OUTPUT)
    ivp_difference = np.abs(ivp["values"] - ivp_ours).max() / problem.peaks[o_paper, problem.levels[0]]
    settings = reference["settings"]
    build_s = settings.get("build_s", float("nan"))
    reference_bounds_refined = settings.get("bounds_searched_locally", 0)
    o_sum, a_outer = problem.outputs.index("e_sum"), problem.levels[0]
    corner_excess = (best[o_sum, a_outer, :, 1] - vertex_bounds[o_sum, a_outer, :, 1]) / problem.peaks[o_sum, a_outer]
    off_corner = int(np.sum(corner_excess > OFF_CORNER))
    generations = problem.scenario.analysis.generations
    population = problem.scenario.analysis.population_per_variable * len(problem.indices)
    notes = [
        "* extrapolated from a sample, as follows.",
        f"a) {paper['runs']} DE runs ({PAPER_OUTPUT} at t = {', '.join(f'{t:g}' for t in PAPER_INSTANTS_S)} s; min "
        f"and max; alpha = {', '.join(f'{problem.alpha_levels[a]:g}' for a in problem.levels)}; "
        f"{paper['simulations'] // paper['runs']} simulations each) took {paper['seconds']:.1f} s = "
        f"{per_instant:.2f} s per instant and output; x {n_instants} instants x {n_outputs} outputs = "
        f"{paper_s:.3g} s ({_duration(paper_s)}); {paper_runs:,} DE runs. Its error is over those "
        f"{len(paper['instants'])} instants of {PAPER_OUTPUT} only.",
        f"b) the first {ivp['evaluations']} evaluations of scipy's differential_evolution(strategy='rand1bin', "
        f"popsize=10, maxiter=100, mutation=0.8, recombination=0.8, polish=False, tol=0, rng={SEED}) on "
        f"max {PAPER_OUTPUT} at t = {SCIPY_INSTANT_S:g} s, alpha = 0, each a solve_ivp run "
        f"({IVP_OPTIONS['method']}, rtol {IVP_OPTIONS['rtol']:g}, "
        f"{ivp['nfev']:.0f} right-hand sides on average) over the 2 s: {ivp['seconds']:.1f} s = "
        f"{per_evaluation:.2f} s per evaluation; one DE run = {population} x ({generations} + 1) = "
        f"{ivp['per_run']:,} evaluations; "
        f"x {paper_runs:,} runs (2 bounds x {n_levels} levels x {n_instants} instants x {n_outputs} outputs) = "
        f"{ivp_evaluations:,} evaluations x {per_evaluation:.2f} s = {ivp_s:.3g} s ({_duration(ivp_s)}). Not run "
        f"to the end, so no error; its search is that of a) and its solve_ivp values differ from our RK4 by at "
        f"most {ivp_difference:.1e} of the peak at the points it evaluated.",
        f"c) seed {SEED}; each level's bounds from its own samples. d), e), e') alpha = 1 is the nominal run; "
        f"e) reuses the corners of alpha = 0.5 and the nominal at alpha = 0; e') at alpha = 0 combines 5 values per "
        f"variable (both cuts' endpoints and the nominal), 5^{len(problem.indices)} points.",
        "error, relative to the reference's peak width for the output and level, max over outputs, alpha = 0 "
        "and 0.5 and instants: for g) (ours) how far the independent reference beats it (what it missed); for "
        "every other method |bound - best known|, the best known value being elementwise the better of the "
        "reference and this run's g) (both simulated values, so both attained). inner = every bound inside the "
        f"envelope rated against, outer = every bound containing it, mixed = some of each, equal = all within "
        f"{INSIDE_TOLERANCE:g}.",
        "reference: bench/reference_envelope.npz, "
        + (f"REBUILT in this run ({'; '.join(rebuilt_because)}): " if rebuilt_because else
           "stored (the scenario and the simulator fingerprint match): ")
        + f"{settings.get('n_simulations', 0):,} simulations in {build_s:.0f} s by `{REFERENCE_COMMAND}`; "
        f"union of a {settings.get('grid_points_per_variable')}^{len(problem.indices)} grid, "
        f"{settings.get('sobol_points_per_level', 0):,} Sobol points per level, {settings.get('edge_points')} "
        f"points on every edge with {settings.get('jumps_bisected', 0)} jumps between them bisected "
        f"{settings.get('jump_bisections', 0)} times, and local searches (Nelder-Mead; a kink search for the e_sum "
        f"minima) on {reference_bounds_refined:,} bounds. None of the analysis' points is among its sources.",
        f"g) result.wall_s = {result.wall_s:.1f} s, measured {ours_s:.1f} s (the ratio column uses the measured); "
        f"{result.n_simulations:,} simulations, {result.counts.get('sensitivity_runs', 0):,} of them with forward "
        f"sensitivities; {result.counts.get('certified')} of {result.counts.get('bounds')} bounds certified. "
        f"Against the reference: {ours_error.n_above_1e3} of {ours_error.n_bounds} bounds missed by more than 1e-3 "
        f"of the peak, {ours_error.n_above_1e4} by more than 1e-4; worst: {ours_error.location[0]} alpha = "
        f"{ours_error.location[1]:g} t = {ours_error.location[2]:.3f} s {ours_error.location[3]}"
        + (f"; {ours_error.n_beyond} bounds beat the reference (by up to {ours_error.beyond:.1e}), where "
           f"the reference is not exhaustive." if ours_error.n_beyond else "."),
        f"off the corners: at {off_corner} of the {n_instants} instants the best known e_sum maximum at alpha = "
        f"{problem.alpha_levels[problem.levels[0]]:g} exceeds every corner of the box by more than {OFF_CORNER:g} of "
        f"the peak, by up to {corner_excess.max():.3f} of it.",
    ]
    if fuzzy_ode is None:
        notes.append("f) pyfuzzy-toolbox is not installed (`pip install -e '.[bench]'`, which `make bench` does, "
                     "includes it; it is not a dependency of the toolkit).")
    else:
        default_runs = n_levels * PYFUZZY_DEFAULT_GRID_POINTS ** len(problem.indices) + 1
        cut = next(iter(fuzzy_ode["cuts"].items()))
        notes.append(
            f"f) pyfuzzy-toolbox {fuzzy_ode['version']}: FuzzyODESolver(n_alpha_cuts=3, t_eval = the {n_instants} "
            f"instants, RK45 rtol 1e-6 (its default), "
            f"n_jobs=1).solve('standard', n_grid_points={PYFUZZY_GRID_POINTS}): {fuzzy_ode['simulations']} solve_ivp "
            f"runs, {fuzzy_ode['per_run']:.2f} s each; it bounds each state separately, so only e1 and e2 "
            f"(= reference - joint angle) follow, not e_sum, xp, yp. Its alpha-cuts come from a 100-point grid of "
            f"the support: the 0.5-cut of {cut[0]} is [{cut[1][0]:.4f}, {cut[1][1]:.4f}]. With its default "
            f"n_grid_points = {PYFUZZY_DEFAULT_GRID_POINTS}: {default_runs:,} runs, about "
            f"{_duration(default_runs * fuzzy_ode['per_run'])}. Where its bounds lie outside the best known, the "
            f"difference is the integrator (its adaptive RK45 against the preset's fixed-step RK4, dt = 1 ms, "
            f"near the joint-velocity reversals), not its search.")
    if problem.stale:
        notes.append(f"WARNING: the reference may be stale ({'; '.join(problem.stale)}); rebuild it with "
                     f"`{REFERENCE_COMMAND}`.")
    notes.append(f"whole benchmark: {time.perf_counter() - started:.1f} s.")
    table.notes.extend(notes)
    return table


if __name__ == "__main__":
    print(run().render())
