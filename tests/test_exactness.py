"""The paper preset's bounds against an independent search (slow).

The independent search shares nothing with the analysis but the simulator: a
dense 9^4 grid of the alpha = 0 box, 65 evenly spaced points on every edge of it,
and bounded Nelder-Mead (scipy) from the three best of those points for every
bound checked.  Its instants are 14 fixed ones, among them the joint-velocity
reversals (about 0.16, 0.84, 1.22 and 1.78 s, docs/model.md) and the early peak; the 6
where the search's own two lattices disagree most (the largest gap between its
grid estimate and its edge estimate of any bound); and the 6 where its lattices'
minimum of e_sum is largest, all chosen before the analysis is looked at.  Checked
there: both bounds of e1, e2, xp and yp, the maximum of e_sum, and the minimum of
e_sum at the instants where the search finds it above the tolerance (elsewhere 0
is reached, or nearly, and e_sum >= 0, so the analysis' minimum could not be wrong
by more than the tolerance).  Tolerance: 1e-3 of the output's envelope peak width.
"""

import contextlib
import itertools
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.optimize import minimize

import uncertainty
import uncertainty.search.seeds
from tests.fixed_step import one_substep
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.simulation.simulate import Simulator

pytestmark = pytest.mark.slow

OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
#: 14 fixed instants (s); N_HARDEST + N_POSITIVE_MINIMA more are chosen by the independent search itself.
INSTANTS_S = (0.010, 0.025, 0.040, 0.150, 0.160, 0.170, 0.600, 0.840, 0.850, 1.210, 1.220, 1.230, 1.780, 1.950)
N_HARDEST = 6
N_POSITIVE_MINIMA = 6
#: Chosen instants are at least this many instants apart (so they are not one event 6 times).
SEPARATION = 25
GRID_POINTS = 9
EDGE_POINTS = 65
N_STARTS = 3
#: An error of a bound is how far the independent search beats it, relative to the
#: output's envelope peak width (the largest upper - lower over the instants).
TOLERANCE = 1e-3


def outputs_of(raw):
    """(n, 5, n_instants) outputs e1 e2 e_sum xp yp from raw roll-out outputs (n, n_instants, 6)."""
    e1, e2 = raw[..., 0], raw[..., 1]
    return np.stack([e1, e2, np.abs(e1) + np.abs(e2), raw[..., 2], raw[..., 3]], axis=-2)


def e_sum_at(simulator, base, names, points, instants):
    plants = np.tile(base, (len(points), 1))
    plants[:, [INDEX[n] for n in names]] = points
    _, raw = simulator.outputs(plants)
    return np.abs(raw[:, instants, 0]) + np.abs(raw[:, instants, 1])


def box_grid(box, points_per_variable):
    """The full-factorial grid of a box (n_vars, 2), ``points_per_variable`` per variable."""
    unit = np.array(list(itertools.product(np.linspace(0.0, 1.0, points_per_variable), repeat=len(box))))
    return box[:, 0] + unit * (box[:, 1] - box[:, 0])


def box_edges(box, points_per_edge):
    """``points_per_edge`` evenly spaced points on every edge of a box, corners included (unique rows)."""
    n = len(box)
    fractions = np.linspace(0.0, 1.0, points_per_edge)
    points = []
    for free in range(n):
        for code in itertools.product((0, 1), repeat=n - 1):
            corner = np.array([box[j, c] for j, c in zip([i for i in range(n) if i != free], code)])
            line = np.empty((points_per_edge, n))
            line[:, [i for i in range(n) if i != free]] = corner
            line[:, free] = box[free, 0] + fractions * (box[free, 1] - box[free, 0])
            points.append(line)
    return np.unique(np.vstack(points), axis=0)


class Batched:
    """Outputs of single points asked for by concurrent searches, simulated together in one call.

    A search calls `value` and waits; once every running search waits, the last one
    simulates all their points at once (one simulation alone costs a whole block of 8 lanes).
    """

    def __init__(self, simulator, base, names):
        self.simulator, self.base, self.columns = simulator, base, [INDEX[n] for n in names]
        self.condition = threading.Condition()
        self.pending, self.running = [], 0

    def value(self, point, o, k):
        slot = {}
        with self.condition:
            self.pending.append((point, o, k, slot))
            self._flush()
            while not slot:
                self.condition.wait()
        if "error" in slot:
            raise slot["error"]
        return slot["value"]

    def _flush(self):
        if not self.pending or len(self.pending) < self.running:
            return
        requests, self.pending = self.pending, []
        try:
            plants = np.tile(self.base, (len(requests), 1))
            plants[:, self.columns] = [point for point, _, _, _ in requests]
            values = outputs_of(self.simulator.outputs(plants)[1])
            for i, (_, o, k, slot) in enumerate(requests):
                slot["value"] = float(values[i, o, k])
        except Exception as error:
            for *_, slot in requests:
                slot["error"] = error
        self.condition.notify_all()

    @contextlib.contextmanager
    def running_search(self):
        with self.condition:
            self.running += 1
        try:
            yield
        finally:
            with self.condition:
                self.running -= 1
                self._flush()

    def map(self, function, tasks, workers=48):
        def run(task):
            with self.running_search():
                return function(task)

        with ThreadPoolExecutor(workers) as pool:
            return list(pool.map(run, tasks))


def lattice_bounds(simulator, base, names, points, chunk=512):
    """Min and max (5, n_instants, 2) of every output over simulated points, at every instant."""
    bounds = None
    for start in range(0, len(points), chunk):
        plants = np.tile(base, (len(points[start:start + chunk]), 1))
        plants[:, [INDEX[n] for n in names]] = points[start:start + chunk]
        values = outputs_of(simulator.outputs(plants)[1])
        part = np.stack([values.min(axis=0), values.max(axis=0)], axis=-1)
        bounds = part if bounds is None else np.stack([np.minimum(bounds[..., 0], part[..., 0]),
                                                       np.maximum(bounds[..., 1], part[..., 1])], axis=-1)
    return bounds


def largest_apart(score, excluded, n, separation):
    """The n instants of largest ``score``, at least ``separation`` apart, none in ``excluded``."""
    chosen = []
    for k in np.argsort(-score, kind="stable"):
        if all(abs(int(k) - j) >= separation for j in chosen) and int(k) not in excluded:
            chosen.append(int(k))
        if len(chosen) == n:
            break
    return chosen


@pytest.fixture(scope="module")
def independent():
    """The independent search over the alpha = 0 box: instants, bounds (5, n_instants_checked, 2), peaks."""
    scenario = one_substep(preset("paper"))  # the search's exactness at one RK4 step of 1 ms
    simulator = Simulator.from_scenario(scenario)
    names = scenario.uncertain
    widths = [scenario.robot[INDEX[n]] * scenario.dispersion[n] / 100 for n in names]
    box = np.array([[scenario.robot[INDEX[n]] - w, scenario.robot[INDEX[n]] + w] for n, w in zip(names, widths)])
    grid, edge_points = box_grid(box, GRID_POINTS), box_edges(box, EDGE_POINTS)
    grid_bounds = lattice_bounds(simulator, scenario.robot, names, grid)
    edge_bounds = lattice_bounds(simulator, scenario.robot, names, edge_points)
    union = np.stack([np.minimum(grid_bounds[..., 0], edge_bounds[..., 0]),
                      np.maximum(grid_bounds[..., 1], edge_bounds[..., 1])], axis=-1)
    lattice_peaks = np.max(union[..., 1] - union[..., 0], axis=1)
    gap = np.max(np.abs(grid_bounds - edge_bounds) / lattice_peaks[:, None, None], axis=(0, 2))
    fixed = [round(t / scenario.simulation.dt) for t in INSTANTS_S]
    hardest = largest_apart(gap, set(fixed), N_HARDEST, SEPARATION)
    o_sum = OUTPUTS.index("e_sum")
    positive = largest_apart(union[o_sum, :, 0] / lattice_peaks[o_sum], set(fixed + hardest), N_POSITIVE_MINIMA,
                             SEPARATION)
    instants = np.array(sorted(fixed + hardest + positive))

    candidates = np.vstack([grid, edge_points])
    values = np.concatenate([outputs_at(simulator, scenario.robot, names, candidates[i:i + 512], instants)
                             for i in range(0, len(candidates), 512)])  # (n, 5, n_checked)
    bounds = np.stack([values.min(axis=0), values.max(axis=0)], axis=-1)
    batched = Batched(simulator, scenario.robot, names)
    width = box[:, 1] - box[:, 0]
    tasks = [(o, j, side) for o in range(len(OUTPUTS)) for j in range(len(instants)) for side in (0, 1)]

    def search(task):
        o, j, side = task
        sign = 1.0 if side == 1 else -1.0
        best = sign * bounds[o, j, side]
        for start in candidates[np.argsort(-sign * values[:, o, j], kind="stable")[:N_STARTS]]:
            found = minimize(lambda u: -sign * batched.value(box[:, 0] + np.clip(u, 0, 1) * width, o, instants[j]),
                             (start - box[:, 0]) / width, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(box),
                             options={"xatol": 1e-9, "fatol": 1e-10 * lattice_peaks[o], "maxfev": 400,
                                      "initial_simplex": simplex((start - box[:, 0]) / width)})
            best = max(best, -found.fun)
        return sign * best

    found = batched.map(search, tasks)
    for (o, j, side), value in zip(tasks, found):
        bounds[o, j, side] = value
    return {"scenario": scenario, "box": box, "instants": instants, "hardest": hardest, "gap": gap[hardest],
            "positive": positive,
            "bounds": bounds, "lattice_bounds": union[:, instants]}


def simplex(u0, step=0.1):
    """Nelder-Mead's initial simplex in the unit box: u0 and a step along each axis, inwards."""
    points = np.tile(u0, (len(u0) + 1, 1))
    for i in range(len(u0)):
        points[i + 1, i] += step if u0[i] + step <= 1.0 else -step
    return points


def outputs_at(simulator, base, names, points, instants):
    plants = np.tile(base, (len(points), 1))
    plants[:, [INDEX[n] for n in names]] = points
    return outputs_of(simulator.outputs(plants)[1])[:, :, instants]


@pytest.fixture(scope="module")
def analysed():
    scenario = one_substep(preset("paper"))  # the search's exactness at one RK4 step of 1 ms
    return scenario, uncertainty.analyze(scenario, progress=False)


def test_the_box_is_the_analysis_box(independent, analysed):
    _, result = analysed
    np.testing.assert_allclose(independent["box"], result.boxes[0], rtol=1e-15)


def test_bounds_match_an_independent_search(independent, analysed):
    _, result = analysed
    instants, found = independent["instants"], independent["bounds"]
    analysis = np.stack([result.bound(name, 0.0) for name in OUTPUTS])  # (5, n_instants, 2)
    peaks = np.max(analysis[..., 1] - analysis[..., 0], axis=1)
    error_upper = (found[..., 1] - analysis[:, instants, 1]) / peaks[:, None]
    error_lower = (analysis[:, instants, 0] - found[..., 0]) / peaks[:, None]
    o_sum = OUTPUTS.index("e_sum")
    informative = found[o_sum, :, 0] > TOLERANCE * peaks[o_sum]  # 0 is not reached: the minimum says something
    checked_lower = np.ones_like(error_lower, dtype=bool)
    checked_lower[o_sum] = informative
    lines = [f"\nindependent search at {len(instants)} instants; the {N_HARDEST} it found hardest: "
             f"{', '.join(f'{result.t[k]:.3f}' for k in independent['hardest'])} s (grid-edge gap up to "
             f"{independent['gap'].max():.2e} of the peak); its largest e_sum minima: "
             f"{', '.join(f'{result.t[k]:.3f}' for k in independent['positive'])} s; e_sum minima above the tolerance "
             f"at {int(informative.sum())} of the {len(instants)} "
             f"({', '.join(f'{result.t[k]:.3f}' for k in instants[informative])} s)"]
    for o, name in enumerate(OUTPUTS):
        lower = error_lower[o][checked_lower[o]]
        lines.append(f"  {name}: worst upper error {error_upper[o].max():+.2e}, worst lower error "
                     f"{lower.max() if lower.size else float('nan'):+.2e} of the peak {peaks[o]:.4e}")
    print("\n".join(lines))
    assert error_upper.max() <= TOLERANCE
    assert error_lower[checked_lower].max() <= TOLERANCE


def test_how_many_maxima_are_off_the_corners(analysed):
    scenario, result = analysed
    simulator = Simulator.from_scenario(scenario)
    box = result.boxes[0]
    corner_values = e_sum_at(simulator, scenario.robot, result.uncertain, uncertainty.search.seeds.corners(box),
                             np.arange(len(result.t)))
    bounds = result.bound("e_sum", 0.0)
    peak = np.max(bounds[:, 1] - bounds[:, 0])
    beyond = bounds[:, 1] - corner_values.max(axis=0)
    print(f"\ninstants whose e_sum maximum exceeds every corner by more than 1e-3 of the peak: "
          f"{int(np.sum(beyond > 1e-3 * peak))} of {len(result.t)}; largest excess {beyond.max() / peak:.3f} "
          f"of the peak")
    assert np.all(beyond >= 0)  # corners are part of the search, so no bound is below them


def test_full_preset_is_sound_nested_and_nominal(analysed):
    scenario, result = analysed
    rng = np.random.default_rng(24680)  # not the analysis seed
    box = result.boxes[0]
    points = box[:, 0] + rng.random((512, len(box))) * (box[:, 1] - box[:, 0])
    values = np.stack([e_sum_at(Simulator.from_scenario(scenario), scenario.robot, result.uncertain, points,
                                np.arange(len(result.t)))])[0]
    bounds = result.bound("e_sum", 0.0)
    assert np.max(bounds[None, :, 0] - values) <= 1e-9
    assert np.max(values - bounds[None, :, 1]) <= 1e-9
    lower, upper = result.bounds[..., 0], result.bounds[..., 1]
    assert np.all(lower[:, 0] <= lower[:, 1]) and np.all(lower[:, 1] <= lower[:, 2])
    assert np.all(upper[:, 2] <= upper[:, 1]) and np.all(upper[:, 1] <= upper[:, 0])
    np.testing.assert_array_equal(lower[:, 2], upper[:, 2])


#: Instants where an earlier analysis (lattice seeds, DE and local refinement, without
#: the segment bisection) missed the e_sum maximum by up to 1.5e-2 of the peak: after
#: the joint-1 velocity reversal the closed loop switches branch across a surface near
#: v1 = 95.81 (with v2, d1, d2 low), and the maximum is the value reached as v1 tends to
#: it from below; a second such switch shapes e2 near 0.278 s.
HARD_INSTANTS_S = (0.278, 0.947, 0.948, 0.949)


def test_e_sum_maxima_at_the_known_hard_instants(analysed):
    scenario, result = analysed
    simulator = Simulator.from_scenario(scenario)
    names = result.uncertain
    box = result.boxes[0]
    instants = [round(t / scenario.simulation.dt) for t in HARD_INSTANTS_S]
    # The point the reference found for t = 0.948 s, re-simulated here.
    ridge = np.array([95.81, 95.001, 47.500004, 47.515])
    grid = box_grid(box, 9)
    candidates = np.vstack([grid, ridge[None]])
    values = e_sum_at(simulator, scenario.robot, names, candidates, instants)
    true_max = values.max(axis=0)
    for j, k in enumerate(instants):
        start = candidates[np.argmax(values[:, j])]
        found = minimize(lambda x, k=k: -e_sum_at(simulator, scenario.robot, names, x[None], [k])[0, 0], start,
                         method="Nelder-Mead", bounds=box, options={"xatol": 1e-9, "fatol": 1e-13, "maxiter": 400})
        true_max[j] = max(true_max[j], -found.fun)
    bounds = result.bound("e_sum", 0.0)
    peak = np.max(bounds[:, 1] - bounds[:, 0])
    error = (true_max - bounds[instants, 1]) / peak
    print(f"\nknown hard instants {HARD_INSTANTS_S}: upper errors {np.array2string(error, precision=2)} of the peak")
    assert error.max() <= 1e-3
