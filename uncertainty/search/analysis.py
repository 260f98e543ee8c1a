"""Fuzzy dynamic analysis by alpha-level optimisation (Sec. III, Eq. 22).

For every alpha-level, output and instant the analysis bounds the output over
the alpha-cut box of the uncertain parameters:

1. seeds: the nominal vector and a lattice on the edges of every box
   (``uncertainty.search.lines.box_edges``);
2. segment bisection: the edges are sampled adaptively where the outputs are
   not linear along them, down to the switching surfaces of the branch
   switches at joint-velocity reversals (``uncertainty.search.lines``);
3. zero-error search: the minima of e_sum = |e1| + |e2|, mostly zero inside
   the box, by a chord-Newton iteration per instant, then Newton where that
   stalls (``uncertainty.search.zero_error``);
4. global search: per alpha-level, Differential Evolution (DE/rand/1/bin, the
   paper's settings by default, stopped once it stalls) whose objective is how
   far a trajectory pushes past the envelope found so far, summed over
   outputs, instants and both bounds;
5. certification: each bound's incumbent is checked against the first-order
   optimality conditions of its box problem with exact forward sensitivities
   (``uncertainty.search.certify``);
6. face grids: the two-dimensional faces of the box that many uncertified
   incumbents' gradients point along, sampled on a grid
   (``uncertainty.search.faces``);
7. refinement: uncertified bounds by batched trust-region steps;
8. polish: the uncertified bounds of largest predicted gain by IPOPT
   (``uncertainty.search.polish``); a polished point, simulated again, replaces an
   incumbent only where it is better;
9. torques at velocity reversals: bounds of tau1, tau2 whose incumbent has
   not reversed its joint while a neighbouring instant's has are polished
   among the plants that have not reversed, and the polish is continued in
   time along the reversal (``uncertainty.search.reversals``); only under a
   law that compensates friction at the measured velocity, whose torque
   switches there (``ControllerSettings.compensates_measured_friction``);
10. every bound polished: SLSQP from the incumbent of every bound of e1, e2,
   x_P, y_P still uncertified, all in lockstep, continued in time where it
   gains (``uncertainty.search.every_bound``); by default (``[analysis]
   polish_every_bound = "auto"``) only where the refinement used all its
   rounds without settling.

Around them: with ``[integration] substeps = "auto"`` the RK4 steps of every
output interval are chosen first (``uncertainty.search.integration_check.plan``),
and after the search the bounds' witnesses run again with every step halved,
which gives the reported discretisation error
(``uncertainty.search.integration_check.witness_estimate``).

Every trajectory simulated in any stage updates every bound at every instant
of every level whose box contains it.  Bounds are values actually simulated,
so none is narrower than an evaluated point; they are nested across
alpha-levels because every point updates every box that contains it.
"""

import contextlib
import functools
import time

import numpy as np

from uncertainty.model import validity
from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import ScenarioError
from uncertainty.model.settings import POLISH_BUDGET
from uncertainty.progress import Progress
from uncertainty.report.result import FuzzyResult
from uncertainty.search import de, integration_check
from uncertainty.search.certify import CERTIFY_TOLERANCE, BoundCertifier
from uncertainty.search.contributions import first_order_contributions, incumbent_gradients
from uncertainty.search.edge_ranking import edge_hops, search_corners_and_edges
from uncertainty.search.envelope import Envelope, output_values
from uncertainty.search.every_bound import polish_every_bound
from uncertainty.search.every_bound import stage_runs as every_bound_stage_runs
from uncertainty.search.faces import search_faces
from uncertainty.search.kernel_warmup import warm, warm_kernels
from uncertainty.search.lines import box_edges, refine_segments, segment_lattice
from uncertainty.search.polish import TORQUE_ROWS, BoundPolisher
from uncertainty.search.refine import refine
from uncertainty.search.reversals import continue_across_reversals
from uncertainty.search.state import CHUNK, AnalysisState
from uncertainty.search.zero_error import refine_zero_errors
from uncertainty.simulation import step_control
from uncertainty.simulation.simulate import Simulator

#: The polish stops after this many polished bounds in a row that it did not improve:
#: candidates come largest predicted gain first, and after the segment search and
#: the local refinement the remaining large "gains" are mostly those of incumbents
#: next to the switching surfaces of velocity reversals, where the linear model is
#: steep but the incumbent is already the supremum on its side.
MAX_FAILED_POLISHES = 1
#: Bounds whose first-order gain exceeds this fraction of the output's peak are not
#: polished: no box move can gain the whole envelope width, so their linear model
#: describes a near-discontinuity (an incumbent at a switching surface), not a slope.
MAX_POLISH_GAIN = 1.0
#: A DE generation that moves no bound by more than this fraction of its output's
#: peak width counts towards the stall rule (``AnalysisSettings.stall_generations``).
STALL_TOLERANCE = 1e-4
#: Every edge is searched up to this many uncertain parameters (n 2^(n-1) edges per box); beyond,
#: the edges the gradients at the best corners rank (``uncertainty.search.edge_ranking``).
MAX_EDGE_VARIABLES = 6
#: Points of the first lattice on every edge, ends included.
POINTS_PER_EDGE = 9
#: The stages after the seeds, in their order; ``analyze(stages=...)`` runs a subset (ablation studies).
#: "segments" is the edge search: every edge's segment bisection, or corners and ranked edges.
STAGES = ("segments", "zero_error", "differential_evolution", "certification")


def fuzzy_parameters(scenario):
    """The fuzzy numbers of the scenario's uncertain parameters (``Scenario.fuzzy_numbers``), as a list.

    Their order is that of ``scenario.uncertain``: triangular numbers (Eq. 23) for
    dispersions, the numbers of ``scenario.fuzzy_parameters`` as given.
    """
    return list(scenario.fuzzy_numbers().values())


class StageTimer:
    """Wall seconds per named stage: ``with timer("name"): ...``."""

    def __init__(self):
        self.seconds = {}

    @contextlib.contextmanager
    def __call__(self, name):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def _edge_lattice(analysis, boxes, base):
    """Simulate ``POINTS_PER_EDGE`` points on every edge of every box.

    Returns the lattice (n_edges, POINTS_PER_EDGE, n_vars) and its outputs as
    deviations from ``base`` (n_outputs, n_t), in single precision
    (n_edges, POINTS_PER_EDGE, n_outputs, n_t), or (None, None) when there are
    too many uncertain parameters for edges.  Deviations, not the outputs
    themselves: single precision of an output far from 0 (x_P about 0.05 m)
    would not resolve an envelope of micrometres.
    """
    if len(analysis.indices) > MAX_EDGE_VARIABLES:
        return None, None
    segments = [box_edges(box) for box in boxes if np.any(box[:, 1] > box[:, 0])]
    if not segments:
        return None, None
    starts = np.vstack([start for start, _ in segments])
    ends = np.vstack([end for _, end in segments])
    lattice = segment_lattice(starts, ends, POINTS_PER_EDGE)
    unique, inverse = np.unique(lattice.reshape(-1, lattice.shape[2]), axis=0, return_inverse=True)
    values = np.empty((len(unique), len(analysis.outputs), analysis.envelope.bounds.shape[2]), dtype=np.float32)
    starts = range(0, len(unique), CHUNK)
    for start, (_, chunk_values, _) in zip(starts, analysis.simulate_batches(unique[s:s + CHUNK] for s in starts)):
        values[start:start + len(chunk_values)] = chunk_values - base
    return lattice, values[inverse.ravel()].reshape(lattice.shape[:2] + values.shape[1:])


def _global_search(analysis, boxes, alpha_levels, settings, rng, progress):
    """One DE per non-degenerate alpha-level; returns the number of DE runs and of generations.

    A level's DE stops early once ``settings.stall_generations`` generations in
    a row have moved no bound of that level by more than ``STALL_TOLERANCE`` of
    its output's peak width (never, when that setting is 0).
    """
    n_runs = n_generations = 0
    envelope = analysis.envelope
    for a in np.argsort(alpha_levels):
        box = boxes[a]
        if np.all(box[:, 1] == box[:, 0]):
            continue
        reference = envelope.bounds[:, a].copy()
        scale = np.max(reference[..., 1] - reference[..., 0], axis=1)
        scale = np.where(scale > 0, scale, 1.0)
        total = settings.generations
        stall = {"last": envelope.bounds[:, a].copy(), "quiet": 0, "generations": 0}

        def objective(points, reference=reference, scale=scale):
            values, _ = analysis.simulate(points)
            return -envelope.improvement(values, reference, scale)

        def callback(generation, best_x, best_f, a=a, total=total, stall=stall, scale=scale):
            progress(f"DE, alpha = {alpha_levels[a]:g}", generation, total)
            stall["generations"] = generation
            moved = np.max(np.abs(envelope.bounds[:, a] - stall["last"]) / scale[:, None, None])
            stall["last"] = envelope.bounds[:, a].copy()
            stall["quiet"] = stall["quiet"] + 1 if moved <= STALL_TOLERANCE else 0
            return 0 < settings.stall_generations <= stall["quiet"]

        de.differential_evolution(objective, box, population_per_variable=settings.population_per_variable,
                                  generations=settings.generations, crossover=settings.crossover,
                                  mutation=settings.mutation, seed=rng, callback=callback)
        progress(f"DE, alpha = {alpha_levels[a]:g}", stall["generations"], stall["generations"])  # done
        n_runs += 1
        n_generations += stall["generations"]
    return n_runs, n_generations


def _polisher_of(analysis, progress):
    """A function returning the analysis' ``BoundPolisher``, built (and its library compiled) on first call."""
    return functools.cache(lambda: warm(lambda: BoundPolisher(analysis.simulator, analysis.scenario.robot,
                                                              analysis.indices, analysis.outputs),
                                        "the IPOPT polish", progress))


def _polish(analysis, certifier, boxes, budget, progress, polisher):
    """IPOPT on the uncertified bounds of largest gain, greedily; returns (polished, improved).

    At most ``budget`` polishes, stopping after ``MAX_FAILED_POLISHES`` in a row
    that improve nothing; bounds at switching surfaces (gain above
    ``MAX_POLISH_GAIN``) are left out.  Each polished point is simulated, and the
    bounds it betters are certified again at their new incumbent.  ``polisher``
    returns the ``BoundPolisher`` (``_polisher_of``).
    """
    envelope = analysis.envelope
    tried = np.zeros(certifier.gains.shape, dtype=bool)
    n_polished = n_improved = failures_in_a_row = 0
    while n_polished < budget and failures_in_a_row < MAX_FAILED_POLISHES:
        open_gains = np.where(tried | (certifier.gains > MAX_POLISH_GAIN), -np.inf, certifier.gains)
        o, a, side, k = np.unravel_index(int(np.argmax(open_gains)), open_gains.shape)
        if not open_gains[o, a, side, k] > CERTIFY_TOLERANCE:
            break
        tried[o, a, side, k] = True
        start = envelope.arguments[o, a, k, side].copy()
        errors_at_start = certifier.errors[o, a, side, k].copy()
        before_bounds = envelope.bounds.copy()
        before = before_bounds[o, a, k, side]
        x, _status = polisher().polish(analysis.outputs[o], 1 if side == 1 else -1, k, boxes[a], start, errors_at_start,
                                     certifier.scale[o], start_value=before)
        n_polished += 1
        improved = False
        if x is not None:  # None: IPOPT stalled below the incumbent, nothing to simulate
            analysis.simulate(x[None])
            after = envelope.bounds[o, a, k, side]
            improved = bool((side == 1 and after > before) or (side == 0 and after < before))
            certifier.refresh((envelope.bounds != before_bounds).transpose(0, 1, 3, 2))
        n_improved += int(improved)
        failures_in_a_row = 0 if improved else failures_in_a_row + 1
        progress("IPOPT polish", n_polished, budget)
    return n_polished, n_improved


def _certify_and_polish(analysis, boxes, levels, budget, progress, timer, known=None, edge_search=None):
    """Certify every bound's incumbent, grid the faces they point along, refine them, polish the worst.

    ``known``: sensitivities at incumbents computed before
    (``BoundCertifier.refresh``).  ``edge_search``: (base, lower_outputs,
    searched edges) of the ranked edges, for ``edge_hops`` after the
    certification (None: no hops).  Returns the certifier (with every bound's
    gradient at its incumbent) and the counts of ``meta.json``; each stage's
    time goes to ``timer``.
    """
    envelope = analysis.envelope
    certifier = BoundCertifier(analysis, boxes, levels)
    with timer("certification"):
        certifier.refresh(known=known)
    progress("certification", 1, 1)
    n_bounds = len(analysis.outputs) * len(levels) * 2 * envelope.bounds.shape[2]
    uncertified_at_start = int(np.sum(certifier.gains[:, levels] > CERTIFY_TOLERANCE))
    hops = {}
    if edge_search is not None:
        with timer("edge_hops"):
            base, lower_outputs, searched = edge_search
            hops = edge_hops(analysis, certifier, boxes, levels, base, lower_outputs, CERTIFY_TOLERANCE,
                             searched=searched, progress=progress)
    with timer("faces"):
        faces = search_faces(analysis, certifier, boxes, levels, CERTIFY_TOLERANCE, progress=progress)
    with timer("refinement"):
        refinement = refine(analysis, certifier, boxes, CERTIFY_TOLERANCE, progress=progress,
                            smooth_gain=MAX_POLISH_GAIN)
    uncertified_after_refinement = int(np.sum(certifier.gains[:, levels] > CERTIFY_TOLERANCE))
    polisher = _polisher_of(analysis, progress)
    with timer("polish"):
        n_polished, n_improved = _polish(analysis, certifier, boxes, budget, progress, polisher)
    reversals = {}
    if set(analysis.outputs) & set(TORQUE_ROWS) and analysis.scenario.controller.compensates_measured_friction:
        with timer("reversals"):
            reversals = continue_across_reversals(analysis, polisher, boxes, levels,
                                                  certifier.gains > CERTIFY_TOLERANCE, progress=progress)
            certifier.refresh(reversals.pop("changed").transpose(0, 1, 3, 2))
    every_bound = {}
    if every_bound_stage_runs(analysis.scenario.analysis.polish_every_bound, refinement):
        with timer("every_bound"):
            every_bound = polish_every_bound(analysis, boxes, levels, certifier.gains > CERTIFY_TOLERANCE,
                                             progress=progress)
            certifier.refresh(every_bound.pop("changed").transpose(0, 1, 3, 2))
    remaining = int(np.sum(certifier.gains[:, levels] > CERTIFY_TOLERANCE))
    at_switching_surfaces = int(np.sum(certifier.gains[:, levels] > MAX_POLISH_GAIN))
    return certifier, {"bounds": n_bounds, "certified": n_bounds - remaining,
                       "uncertified_after_search": uncertified_at_start,
            "refinement_rounds": refinement["rounds"], "refinement_simulations": refinement["simulations"],
            "refinement_settled": refinement["settled"],
            "uncertified_after_refinement": uncertified_after_refinement,
            "polished": n_polished, "improved_by_polish": n_improved, "uncertified_left": remaining,
            "uncertified_at_switching_surfaces": at_switching_surfaces,
            "certify_tolerance": CERTIFY_TOLERANCE, **reversals, **every_bound, **hops, **faces}


def analyze(scenario, progress=None, polish_budget=POLISH_BUDGET, stages=STAGES):
    """Fuzzy response of a scenario: bounds of every output at every alpha-level and instant.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
    progress : bool or None
        Show a progress line on stderr (default: only when stderr is a terminal).
    polish_budget : int
        At most this many uncertified bounds are polished by IPOPT (largest
        predicted gain first, stopping after ``MAX_FAILED_POLISHES`` failures
        in a row); the others are reported in ``counts``.
    stages : collection of str
        Internal, for ablation studies (``python -m bench ablations``): the stages
        of `STAGES` to run after the seeds; default all of them.
        "certification" stands for certification, face grids, refinement and polish, which
        also need ``[analysis] polish``.

    Returns
    -------
    uncertainty.report.result.FuzzyResult

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        Before any simulation, when the box of the uncertain parameters holds
        a plant that is not physically admissible (``uncertainty.model.validity.check_box``),
        naming the parameter, the end of its interval and the instant.
    uncertainty.model.validity.NonFiniteError
        When a simulation produces a NaN or an infinite number (the plant's
        loop closure failed on the way, say), naming the plant and the instant.
    """
    start_time = time.perf_counter()
    report = progress if callable(progress) else Progress(progress)
    uncertain = scenario.require_uncertain()
    numbers = list(uncertain.values())
    simulator = Simulator.from_scenario(scenario)
    alpha_levels = np.asarray(scenario.alpha_levels, dtype=float)
    boxes = np.array([alpha_cut_box(numbers, level) for level in alpha_levels])
    # Before any simulation: the widest box (alpha = 0's) holds every plant the analysis simulates.
    keys = {name: f"fuzzy.parameters.{name}" if name in scenario.fuzzy_parameters else f"fuzzy.dispersion.{name}"
            for name in uncertain}
    try:
        validity.check_box(tuple(uncertain), boxes[:, :, 0].min(axis=0), boxes[:, :, 1].max(axis=0), scenario.robot,
                           simulator.reference[0:2], simulator.stage_times, scenario.simulation.singularity_margin,
                           key=keys)
    except validity.BoxError as error:
        raise ScenarioError(str(error)) from None
    unknown_stages = sorted(set(stages) - set(STAGES))
    if unknown_stages:
        raise ValueError(f"stages: unknown {', '.join(map(repr, unknown_stages))}; known: {', '.join(STAGES)}")
    indices = [INDEX[name] for name in uncertain]
    timer = StageTimer()
    settings = scenario.simulation
    widest = np.column_stack([boxes[:, :, 0].min(axis=0), boxes[:, :, 1].max(axis=0)])
    nominal = np.asarray(scenario.robot, dtype=float)[indices]

    def plants_of(points):
        plants = np.tile(scenario.robot, (len(points), 1))
        plants[:, indices] = points
        return plants

    plan = None
    if settings.substeps == "auto":
        with timer("integration"):
            report("choosing the RK4 substeps", 0, 1)
            representative = plants_of(integration_check.representative_points(widest, nominal,
                                                                                scenario.analysis.seed))
            substeps, plan = integration_check.plan(simulator, representative, settings.integration_tolerance)
            simulator = simulator.with_substeps(substeps)
        report("choosing the RK4 substeps", 1, 1)
    envelope, analysis, counts, width_contributions = _search(
        scenario, simulator, boxes, alpha_levels, indices, nominal, report, polish_budget, stages, timer)
    with timer("integration"):
        report("discretisation error of the bounds", 0, 1)
        estimate, scales = integration_check.witness_estimate(simulator, envelope, plants_of,
                                                              scenario.analysis.outputs, boxes)
    report("discretisation error of the bounds", 1, 1)
    met = max(estimate.values()) <= settings.integration_tolerance
    integration = step_control.IntegrationReport(
        "auto" if settings.substeps == "auto" else "fixed", simulator.substeps, settings.integration_tolerance,
        estimate, scales, met, "" if met else integration_check.NOT_MET if settings.substeps == "auto"
        else integration_check.NOT_MET_FIXED, simulator.step_method)
    counts["stage_seconds"] = {name: round(value, 3) for name, value in timer.seconds.items()}
    nominal_raw = simulator.outputs(analysis.plants(nominal[None]))[1][0]
    return FuzzyResult(
        t=simulator.times, outputs=tuple(scenario.analysis.outputs), alpha_levels=tuple(alpha_levels.tolist()),
        bounds=envelope.bounds.copy(), arguments=envelope.arguments.copy(), uncertain=scenario.uncertain,
        boxes=boxes, nominal=output_values(nominal_raw, scenario.analysis.outputs),
        xy_reference=simulator.xy_reference, qd=simulator.reference_outputs[0:2].T,
        robot=np.asarray(scenario.robot), n_simulations=analysis.n_simulations, counts=counts,
        settings=scenario.to_dict(), seed=scenario.analysis.seed,
        wall_s=time.perf_counter() - start_time, width_contributions=width_contributions,
        integration={**integration.to_dict(), "search_tolerance": CERTIFY_TOLERANCE,
                     "plan": plan},
        substeps=np.asarray(simulator.substeps))


def _search(scenario, simulator, boxes, alpha_levels, indices, nominal, report, polish_budget, stages, timer):
    """Every stage of the search with ``simulator``'s schedule: (envelope, analysis state, counts, contributions)."""
    envelope = Envelope(boxes, len(scenario.analysis.outputs), scenario.simulation.n_steps + 1)
    analysis = AnalysisState(scenario, simulator, envelope, indices)
    rng = de.make_rng(scenario.analysis.seed)
    levels = [a for a in range(len(alpha_levels)) if np.any(boxes[a][:, 1] > boxes[a][:, 0])]
    with timer("compilation"):
        warm_kernels(simulator, scenario.robot, indices, report, polish=scenario.analysis.polish and bool(levels),
                     outputs=scenario.analysis.outputs)
    # The nominal point is the model's (robot's) value, which may lie anywhere in a number's support.
    lower_outputs = np.array([name != "e_sum" for name in scenario.analysis.outputs])
    with timer("seeds"):
        nominal_values, _ = analysis.simulate(nominal[None])
        lattice, values = _edge_lattice(analysis, boxes, nominal_values[0])
    report("seeds (nominal, box edges)", 1, 1)
    segments = {"simulations": 0, "at_floor": 0}
    ranked = {}
    starts = start_values = ranking = None
    if lattice is None and levels and "segments" in stages:
        # Too many parameters for every edge: corners and the edges the gradients rank.
        with timer("ranked_edges"):
            ranked, starts, start_values, ranking = search_corners_and_edges(
                analysis, boxes, levels, nominal_values[0], lower_outputs, progress=report)
    elif lattice is not None:
        if "segments" in stages:
            with timer("segments"):
                segments = refine_segments(analysis, lattice, values, nominal_values[0], lower_outputs=lower_outputs,
                                           progress=report)
        # The lattice and its e_sum at every instant: starting points of the zero-error search.
        starts, first = np.unique(lattice.reshape(-1, lattice.shape[2]), axis=0, return_index=True)
        if "e_sum" in scenario.analysis.outputs:
            e_sum = scenario.analysis.outputs.index("e_sum")
            start_values = values.reshape((-1,) + values.shape[2:])[first, e_sum] + nominal_values[0, e_sum]
        del values

    zero_errors, n_de_runs, n_de_generations = {"simulations": 0}, 0, 0
    if "zero_error" in stages:
        with timer("zero_error"):
            zero_errors = refine_zero_errors(analysis, boxes, levels, starts=starts, start_values=start_values,
                                             alpha_levels=alpha_levels, progress=report)
    if "differential_evolution" in stages:
        with timer("differential_evolution"):
            n_de_runs, n_de_generations = _global_search(analysis, boxes, alpha_levels, scenario.analysis, rng, report)
    counts = {"bounds": 0, "certified": 0, "polished": 0, "improved_by_polish": 0, "uncertified_left": None}
    gradients = None
    if scenario.analysis.polish and "certification" in stages:
        known = ranking.sensitivities_at if ranking is not None else None
        edge_search = (nominal_values[0], lower_outputs, ranking.searched_edges) if ranking is not None else None
        certifier, counts = _certify_and_polish(analysis, boxes, levels, polish_budget, report, timer, known,
                                                edge_search)
        gradients = certifier.gradients.transpose(0, 1, 3, 2, 4)
    with timer("contributions"):
        if gradients is None:
            gradients = incumbent_gradients(analysis, levels)
        width_contributions = first_order_contributions(envelope.bounds, envelope.arguments, gradients, boxes,
                                                        scenario.analysis.outputs)
    counts["zero_error_simulations"] = zero_errors["simulations"]
    counts["sensitivity_runs"] = analysis.n_sensitivity_runs
    counts["de_runs"] = n_de_runs
    counts["de_generations"] = n_de_generations
    counts["segment_simulations"] = segments["simulations"]
    counts["segment_intervals_at_floor"] = segments["at_floor"]
    counts.update(ranked)
    return envelope, analysis, counts, width_contributions
