"""Fuzzy dynamic analysis by alpha-level optimisation (Sec. III, Eq. 22).

For every alpha-level, output and instant the analysis bounds the output over
the alpha-cut box of the uncertain parameters:

1. seeds: the nominal vector and a lattice on the edges of every box
   (``uncertainty.seeds``);
2. global search: per alpha-level, Differential Evolution (DE/rand/1/bin, the
   paper's settings by default) whose objective is how far a trajectory pushes
   past the seed envelope, summed over outputs, instants and both bounds; every
   trajectory DE simulates updates the bounds at all instants;
3. certification: each bound's incumbent is checked against the first-order
   optimality conditions of its box problem with exact forward sensitivities
   (``uncertainty.certify``);
4. refinement: minima of e_sum towards e1 = e2 = 0, other uncertified bounds by
   batched trust-region steps (``uncertainty.refine``);
5. polish: the uncertified bounds of largest predicted gain by IPOPT
   (``uncertainty.polish``); a polished point, simulated again, replaces an
   incumbent only where it is better.

Bounds are values actually simulated, so none is narrower than an evaluated
point; they are nested across alpha-levels because every point updates every
box that contains it.
"""

import time

import numpy as np

from uncertainty import de
from uncertainty.certify import CERTIFY_TOLERANCE, BoundCertifier
from uncertainty.envelope import Envelope, output_values
from uncertainty.fuzzy import FuzzyNumber, alpha_cut_box
from uncertainty.parameters import INDEX
from uncertainty.polish import BoundPolisher
from uncertainty.progress import Progress
from uncertainty.refine import refine, refine_zero_errors
from uncertainty.result import FuzzyResult
from uncertainty.seeds import corners, edge_lattice

MAX_CORNER_VARIABLES = 10
#: The polish stops after this many polished bounds in a row that it did not improve:
#: candidates come largest predicted gain first, and after the local refinement the
#: remaining large "gains" are mostly the steep ridges of the smoothed Coulomb sign
#: at velocity reversals, where the incumbent is already the top of the ridge.
MAX_FAILED_POLISHES = 5
#: Edge lattices are simulated for up to this many uncertain parameters.
MAX_EDGE_VARIABLES = 6
POINTS_PER_EDGE = 17


def fuzzy_parameters(scenario):
    """Triangular fuzzy numbers (Eq. 23) of the scenario's uncertain parameters."""
    return [FuzzyNumber.from_dispersion(scenario.robot[INDEX[name]], scenario.dispersion[name])
            for name in scenario.uncertain]


class Study:
    """The simulations of one analysis, with their count and the envelope they build."""

    def __init__(self, scenario, simulator, envelope, indices):
        self.scenario = scenario
        self.simulator = simulator
        self.envelope = envelope
        self.indices = list(indices)
        self.outputs = scenario.analysis.outputs
        self.n_simulations = 0

    def plants(self, points):
        plants = np.tile(self.scenario.robot, (len(points), 1))
        plants[:, self.indices] = points
        return plants

    def simulate(self, points):
        """Simulate points (n, n_vars); update the envelope; return their outputs (n, n_outputs, n_t)."""
        points = np.atleast_2d(points)
        _, raw = self.simulator.outputs(self.plants(points))
        self.n_simulations += len(points)
        values = output_values(raw, self.outputs)
        self.envelope.update(points, values)
        return values, raw


def _global_search(study, boxes, alpha_levels, settings, rng, progress):
    """One DE per non-degenerate alpha-level; returns the number of DE runs."""
    n_runs = 0
    envelope = study.envelope
    for a in np.argsort(alpha_levels):
        box = boxes[a]
        if np.all(box[:, 1] == box[:, 0]):
            continue
        reference = envelope.bounds[:, a].copy()
        scale = np.max(reference[..., 1] - reference[..., 0], axis=1)
        scale = np.where(scale > 0, scale, 1.0)
        total = settings.generations

        def objective(points, reference=reference, scale=scale):
            values, _ = study.simulate(points)
            return -envelope.improvement(values, reference, scale)

        def callback(generation, best_x, best_f, a=a, total=total):
            progress(f"DE, alpha = {alpha_levels[a]:g}", generation, total)

        de.differential_evolution(objective, box, population_per_variable=settings.population_per_variable,
                                  generations=settings.generations, crossover=settings.crossover,
                                  mutation=settings.mutation, seed=rng, callback=callback)
        n_runs += 1
    return n_runs


def _certify_and_polish(study, boxes, alpha_levels, budget, progress):
    """Certify every bound's incumbent; polish the worst by IPOPT, greedily. Returns counts.

    Each polished point is simulated, and its trajectory updates every bound it
    betters; those bounds are certified again at their new incumbent, so one
    polish usually settles its neighbouring instants too.
    """
    envelope = study.envelope
    levels = [a for a in range(len(alpha_levels)) if np.any(boxes[a][:, 1] > boxes[a][:, 0])]
    certifier = BoundCertifier(study, boxes, levels)
    certifier.refresh()
    progress("certification", 1, 1)
    n_bounds = len(study.outputs) * len(levels) * 2 * envelope.bounds.shape[2]
    uncertified_at_start = int(np.sum(certifier.gains[:, levels] > CERTIFY_TOLERANCE))
    before = envelope.bounds.copy()
    zero_errors = refine_zero_errors(study, certifier, boxes, levels, progress=progress)
    certifier.refresh((envelope.bounds != before).transpose(0, 1, 3, 2))
    refinement = refine(study, certifier, boxes, CERTIFY_TOLERANCE, progress=progress)
    uncertified_after_refinement = int(np.sum(certifier.gains[:, levels] > CERTIFY_TOLERANCE))
    tried = np.zeros(certifier.gains.shape, dtype=bool)
    polisher = None
    n_polished = n_improved = failures_in_a_row = 0
    while n_polished < budget and failures_in_a_row < MAX_FAILED_POLISHES:
        open_gains = np.where(tried, -np.inf, certifier.gains)
        o, a, side, k = np.unravel_index(int(np.argmax(open_gains)), open_gains.shape)
        if not open_gains[o, a, side, k] > CERTIFY_TOLERANCE:
            break
        if polisher is None:
            polisher = BoundPolisher(study.simulator, study.scenario.robot, study.indices)
        tried[o, a, side, k] = True
        start = envelope.arguments[o, a, k, side].copy()
        y, _ = certifier.cache[start.tobytes()]
        before_bounds = envelope.bounds.copy()
        before = before_bounds[o, a, k, side]
        x, _status = polisher.polish(study.outputs[o], 1 if side == 1 else -1, k, boxes[a], start, y[k, 0:2])
        study.simulate(x[None])
        n_polished += 1
        after = envelope.bounds[o, a, k, side]
        if (side == 1 and after > before) or (side == 0 and after < before):
            n_improved += 1
            failures_in_a_row = 0
        else:
            failures_in_a_row += 1
        changed = (envelope.bounds != before_bounds).transpose(0, 1, 3, 2)
        certifier.refresh(changed)
        progress("IPOPT polish", n_polished, budget)
    remaining = int(np.sum(certifier.gains[:, levels] > CERTIFY_TOLERANCE))
    return {"bounds": n_bounds, "certified": n_bounds - remaining, "uncertified_after_search": uncertified_at_start,
            "zero_error_simulations": zero_errors["simulations"],
            "refinement_rounds": refinement["rounds"], "refinement_simulations": refinement["simulations"],
            "uncertified_after_refinement": uncertified_after_refinement,
            "polished": n_polished, "improved_by_polish": n_improved, "uncertified_left": remaining,
            "certify_tolerance": CERTIFY_TOLERANCE}


def analyze(scenario, progress=None, polish_budget=20):
    """Fuzzy response of a scenario: bounds of every output at every alpha-level and instant.

    Parameters
    ----------
    scenario : uncertainty.scenario.Scenario
    progress : bool or None
        Show a progress line on stderr (default: only when stderr is a terminal).
    polish_budget : int
        At most this many uncertified bounds are polished by IPOPT (largest
        predicted gain first, stopping after ``MAX_FAILED_POLISHES`` failures
        in a row); the others are reported in ``counts``.

    Returns
    -------
    uncertainty.result.FuzzyResult
    """
    start_time = time.perf_counter()
    report = progress if callable(progress) else Progress(progress)
    if not scenario.uncertain:
        raise ValueError("fuzzy.dispersion: no uncertain parameter")
    simulator = scenario.simulator()
    numbers = fuzzy_parameters(scenario)
    alpha_levels = np.asarray(scenario.alpha_levels, dtype=float)
    boxes = np.array([alpha_cut_box(numbers, level) for level in alpha_levels])
    indices = [INDEX[name] for name in scenario.uncertain]
    envelope = Envelope(boxes, len(scenario.analysis.outputs), scenario.simulation.n_steps + 1)
    study = Study(scenario, simulator, envelope, indices)
    rng = de.make_rng(scenario.analysis.seed)

    nominal = np.array([number.nominal for number in numbers])
    seeds = [nominal[None]]
    if len(indices) <= MAX_EDGE_VARIABLES:
        seeds += [edge_lattice(box, POINTS_PER_EDGE) for box in boxes if np.any(box[:, 1] > box[:, 0])]
    elif len(indices) <= MAX_CORNER_VARIABLES:
        seeds += [corners(box) for box in boxes]
    seeds = np.unique(np.vstack(seeds), axis=0)
    for start in range(0, len(seeds), 256):
        study.simulate(seeds[start:start + 256])
    report("seeds (nominal, box edges)", 1, 1)

    n_de_runs = _global_search(study, boxes, alpha_levels, scenario.analysis, rng, report)
    counts = {"bounds": 0, "certified": 0, "polished": 0, "improved_by_polish": 0, "uncertified_left": None}
    if scenario.analysis.polish:
        counts = _certify_and_polish(study, boxes, alpha_levels, polish_budget, report)
    counts["de_runs"] = n_de_runs
    nominal_raw = simulator.outputs(study.plants(nominal[None]))[1][0]
    return FuzzyResult(
        t=simulator.times, outputs=tuple(scenario.analysis.outputs), alpha_levels=tuple(alpha_levels.tolist()),
        bounds=envelope.bounds.copy(), arguments=envelope.arguments.copy(), uncertain=scenario.uncertain,
        boxes=boxes, nominal=output_values(nominal_raw, scenario.analysis.outputs),
        xy_reference=simulator.xy_reference_stages[:, ::2].T, qd=simulator.reference[0:2, ::2].T,
        robot=np.asarray(scenario.robot), n_simulations=study.n_simulations, counts=counts,
        settings=scenario.to_dict(), seed=scenario.analysis.seed,
        wall_s=time.perf_counter() - start_time)
