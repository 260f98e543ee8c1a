"""Fuzzy dynamic analysis by alpha-level optimisation (Sec. III, Eq. 22).

For every alpha-level, output and instant the analysis bounds the output over
the alpha-cut box of the uncertain parameters:

1. seeds: the nominal vector and the corners of every box;
2. global search: per alpha-level, Differential Evolution (DE/rand/1/bin, the
   paper's settings by default) whose objective is how far a trajectory pushes
   past the seed envelope, summed over outputs, instants and both bounds; every
   trajectory DE simulates updates the bounds at all instants;
3. certification and polish: each bound's incumbent is checked against the
   first-order optimality conditions of its box problem with exact forward
   sensitivities; bounds that fail are polished by IPOPT (largest predicted
   gain first, within a budget) and the polished point, simulated again,
   replaces the incumbent only where it is better.

Bounds are values actually simulated, so none is narrower than an evaluated
point; they are nested across alpha-levels because every point updates every
box that contains it.
"""

import sys
import time

import numpy as np

from uncertainty import de
from uncertainty.envelope import Envelope, output_values
from uncertainty.fuzzy import FuzzyNumber, alpha_cut_box
from uncertainty.parameters import INDEX
from uncertainty.polish import BoundPolisher
from uncertainty.result import FuzzyResult
from uncertainty.sensitivity import output_sensitivities

#: A bound is certified when the first-order gain its incumbent could still make
#: over the box is below this fraction of the output's envelope peak.
CERTIFY_TOLERANCE = 1e-4
MAX_CORNER_VARIABLES = 10


class Progress:
    """A one-line progress report on stderr, shown only on a terminal (or when forced)."""

    def __init__(self, enabled=None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = None

    def __call__(self, stage, done, total):
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        if (stage, filled) == self._last and done < total:
            return
        self._last = (stage, filled)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\r{stage:<28} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {elapsed:6.1f} s")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


def fuzzy_parameters(scenario):
    """Triangular fuzzy numbers (Eq. 23) of the scenario's uncertain parameters."""
    return [FuzzyNumber.from_dispersion(scenario.robot[INDEX[name]], scenario.dispersion[name])
            for name in scenario.uncertain]


def corners(box):
    """All 2^n corners of a box (n_vars, 2), with repeated corners of zero-width sides removed."""
    n = box.shape[0]
    codes = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1
    points = np.where(codes == 1, box[None, :, 1], box[None, :, 0])
    return np.unique(points, axis=0)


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


def _output_gradient(name, row, y, dy, instant):
    """Value and gradient (n_vars,) of one output at one instant from sensitivities."""
    if name == "e_sum":
        signs = np.where(y[instant, 0:2] >= 0, 1.0, -1.0)
        return None, signs @ dy[instant, 0:2, :]
    return None, dy[instant, row, :]


RAW_ROWS = {"e1": 0, "e2": 1, "xp": 2, "yp": 3}


def first_order_gain(point, gradient, box, direction):
    """The gain a first-order step inside the box could still make for ``direction * f``."""
    g = direction * gradient
    width = box[:, 1] - box[:, 0]
    tol = 1e-12 * np.maximum(np.abs(box).max(axis=1), 1.0)
    room_up = np.where(width > 0, box[:, 1] - point, 0.0)
    room_down = np.where(width > 0, point - box[:, 0], 0.0)
    room_up = np.where(room_up > tol, room_up, 0.0)
    room_down = np.where(room_down > tol, room_down, 0.0)
    return float(np.sum(np.maximum(g, 0.0) * room_up + np.maximum(-g, 0.0) * room_down))


def _certify_and_polish(study, boxes, alpha_levels, budget, progress):
    """Check every bound's incumbent; polish the worst by IPOPT. Returns counts."""
    envelope = study.envelope
    names = study.outputs
    scale = np.max(envelope.bounds[:, :, :, 1] - envelope.bounds[:, :, :, 0], axis=(1, 2))
    scale = np.where(scale > 0, scale, 1.0)
    candidates = []
    n_certified = 0
    n_bounds = 0
    sensitivities = {}
    levels = [a for a in range(len(alpha_levels)) if np.any(boxes[a][:, 1] > boxes[a][:, 0])]
    incumbents = np.unique(envelope.arguments[:, levels].reshape(-1, len(study.indices)), axis=0)
    for j, point in enumerate(incumbents):
        sensitivities[point.tobytes()] = output_sensitivities(study.simulator, study.plants(point[None])[0],
                                                              study.indices)
        progress("sensitivities", j + 1, len(incumbents))
    n_instants = envelope.bounds.shape[2]
    for o, name in enumerate(names):
        for a in levels:
            for side, direction in ((0, -1.0), (1, 1.0)):
                for k in range(n_instants):
                    n_bounds += 1
                    point = envelope.arguments[o, a, k, side]
                    y, dy = sensitivities[point.tobytes()]
                    if name == "e_sum":
                        e = y[k, 0:2]
                        if direction < 0 and np.any(np.abs(e) < 1e-14) and np.any(dy[k, 0:2] != 0):
                            candidates.append((np.inf, o, a, side, k, point.copy(), e.copy()))
                            continue
                        gradient = np.where(e >= 0, 1.0, -1.0) @ dy[k, 0:2, :]
                    else:
                        gradient = dy[k, RAW_ROWS[name], :]
                    gain = first_order_gain(point, gradient, boxes[a], direction)
                    if gain <= CERTIFY_TOLERANCE * scale[o]:
                        n_certified += 1
                    else:
                        candidates.append((gain / scale[o], o, a, side, k, point.copy(), y[k, 0:2].copy()))
    candidates.sort(key=lambda c: -c[0])
    chosen = candidates[:budget]
    n_improved = 0
    polisher = BoundPolisher(study.simulator, study.scenario.robot, study.indices) if chosen else None
    for j, (_, o, a, side, k, start, e_start) in enumerate(chosen):
        name = names[o]
        before = envelope.bounds[o, a, k, side]
        x, _status = polisher.polish(name, 1 if side == 1 else -1, k, boxes[a], start, e_start)
        study.simulate(x[None])
        after = envelope.bounds[o, a, k, side]
        if (side == 1 and after > before) or (side == 0 and after < before):
            n_improved += 1
        progress("IPOPT polish", j + 1, len(chosen))
    return {"bounds": n_bounds, "certified": n_certified, "polished": len(chosen), "improved_by_polish": n_improved,
            "uncertified_unpolished": len(candidates) - len(chosen)}


def analyze(scenario, progress=None, polish_budget=40):
    """Fuzzy response of a scenario: bounds of every output at every alpha-level and instant.

    Parameters
    ----------
    scenario : uncertainty.scenario.Scenario
    progress : bool or None
        Show a progress line on stderr (default: only when stderr is a terminal).
    polish_budget : int
        At most this many uncertified bounds are polished by IPOPT (largest
        predicted gain first); the others are reported in ``counts``.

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
    if len(indices) <= MAX_CORNER_VARIABLES:
        seeds += [corners(box) for box in boxes]
    study.simulate(np.unique(np.vstack(seeds), axis=0))
    report("seeds (nominal, corners)", 1, 1)

    n_de_runs = _global_search(study, boxes, alpha_levels, scenario.analysis, rng, report)
    counts = {"bounds": 0, "certified": 0, "polished": 0, "improved_by_polish": 0, "uncertified_unpolished": 0}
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
