"""The paper preset's e_sum bounds against an independent exhaustive search (slow).

At 20 instants, among them the joint-velocity reversals (about 0.16, 0.84,
1.22 and 1.78 s, PRESET.md) and the early peak, the true extremes of
e_sum = |e1| + |e2| over the alpha = 0 box are searched by a dense 9^4 grid
followed by bounded Nelder-Mead from the three best grid points: code that
shares nothing with the analysis but the simulator.
"""

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

import uncertainty
import uncertainty.seeds
from uncertainty.parameters import INDEX
from uncertainty.scenario import preset

pytestmark = pytest.mark.slow

#: 14 fixed instants (s); 6 more are those where the analysis puts the maximum
#: furthest beyond every corner of the box (the hard cases).
INSTANTS_S = (0.010, 0.025, 0.040, 0.150, 0.160, 0.170, 0.600, 0.840, 0.850, 1.210, 1.220, 1.230, 1.780, 1.950)
N_HARDEST = 6


def e_sum_at(simulator, base, names, points, instants):
    plants = np.tile(base, (len(points), 1))
    plants[:, [INDEX[n] for n in names]] = points
    _, raw = simulator.outputs(plants)
    return np.abs(raw[:, instants, 0]) + np.abs(raw[:, instants, 1])


def box_grid(box, points_per_variable):
    """The full-factorial grid of a box (n_vars, 2), ``points_per_variable`` per variable."""
    unit = np.array(list(itertools.product(np.linspace(0.0, 1.0, points_per_variable), repeat=len(box))))
    return box[:, 0] + unit * (box[:, 1] - box[:, 0])


@pytest.fixture(scope="module")
def analysed():
    scenario = preset("paper")
    return scenario, uncertainty.analyze(scenario, progress=False)


def test_e_sum_bounds_match_an_exhaustive_search(analysed):
    scenario, result = analysed
    simulator = scenario.simulator()
    names = result.uncertain
    box = result.boxes[0]
    fixed = [round(t / scenario.simulation.dt) for t in INSTANTS_S]
    corner_values = e_sum_at(simulator, scenario.robot, names, uncertainty.seeds.corners(box),
                             np.arange(len(result.t)))
    excess = result.bound("e_sum", 0.0)[:, 1] - corner_values.max(axis=0)
    excess[fixed] = -np.inf
    instants = np.array(sorted(fixed + list(np.argsort(-excess)[:N_HARDEST])))
    grid = box_grid(box, 9)
    values = np.vstack([e_sum_at(simulator, scenario.robot, names, grid[i:i + 512], instants)
                        for i in range(0, len(grid), 512)])
    true_min, true_max = values.min(axis=0), values.max(axis=0)
    for j, k in enumerate(instants):
        for sign in (1.0, -1.0):
            order = np.argsort(-sign * values[:, j])[:3]
            for start in grid[order]:
                def objective(x, k=k, sign=sign):
                    return -sign * e_sum_at(simulator, scenario.robot, names, x[None], [k])[0, 0]
                found = minimize(objective, start, method="Nelder-Mead", bounds=box,
                                 options={"xatol": 1e-9, "fatol": 1e-13, "maxiter": 400})
                if sign > 0:
                    true_max[j] = max(true_max[j], -found.fun)
                else:
                    true_min[j] = min(true_min[j], found.fun)
    bounds = result.bound("e_sum", 0.0)
    peak = np.max(bounds[:, 1] - bounds[:, 0])
    error_upper = (true_max - bounds[instants, 1]) / peak
    error_lower = (bounds[instants, 0] - true_min) / peak
    corner_max = e_sum_at(simulator, scenario.robot, names, uncertainty.seeds.corners(box), instants).max(axis=0)
    off_corner = int(np.sum(true_max > corner_max + 1e-3 * peak))
    print(f"\nworst upper error {error_upper.max():.2e}, worst lower error {error_lower.max():.2e} of the peak "
          f"{peak:.4e} rad; instants (of {len(instants)}) with the maximum off the corners: {off_corner}")
    assert error_upper.max() <= 1e-3
    assert error_lower.max() <= 1e-3


def test_how_many_maxima_are_off_the_corners(analysed):
    scenario, result = analysed
    simulator = scenario.simulator()
    box = result.boxes[0]
    corner_values = e_sum_at(simulator, scenario.robot, result.uncertain, uncertainty.seeds.corners(box),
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
    values = np.stack([e_sum_at(scenario.simulator(), scenario.robot, result.uncertain, points,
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
    simulator = scenario.simulator()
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
