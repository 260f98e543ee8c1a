"""The paper preset's torque bounds against an independent search (slow).

``tau1``, ``tau2`` (N m) of computed torque with PID and full friction
compensation, the paper's box (the four friction coefficients, +-5 %), at 20
instants: 14 fixed ones (the start, the joint-velocity reversals at about
0.16, 0.84, 1.22 and 1.78 s, where the Coulomb compensation tanh(v / eps) swings
the torque by 2 d_hat within a few milliseconds, and between them) and 6 where
the grid's interior beats its own points on the box edges by most.  The search
(``independent_search``: a 7^4 grid and bounded Nelder-Mead from its three best
points per problem) shares nothing with the analysis but the simulator and runs
the analysis' RK4 schedule.  Tolerance: 1e-3 of the torque's envelope peak width.
"""

import numpy as np
import pytest
from independent_search import bound_misses, search

import uncertainty
from uncertainty.model.scenario_file import from_dict

pytestmark = pytest.mark.slow

OUTPUTS = ("tau1", "tau2")
FIXED_S = (0.002, 0.010, 0.040, 0.150, 0.160, 0.170, 0.600, 0.840, 0.850, 1.210, 1.220, 1.780, 1.790, 1.950)
N_FROM_GAPS = 6
TOLERANCE = 1e-3


@pytest.fixture(scope="module")
def searched():
    scenario = from_dict({"preset": "paper", "analysis": {"outputs": list(OUTPUTS)}})
    result = uncertainty.analyze(scenario, progress=False)
    return search(scenario, result, FIXED_S, N_FROM_GAPS, outputs=OUTPUTS)


def test_every_torque_bound_agrees_with_the_independent_search(searched):
    misses = bound_misses(searched, TOLERANCE, clearly_above_zero=0.0)
    assert set(misses) == {(name, key) for name in OUTPUTS for key in ("max", "min")}
    for (name, key), miss in misses.items():
        assert miss.max() <= TOLERANCE, f"{name} {key}: beyond the analysis by {miss.max():.2e} of the peak"


def test_the_grid_beats_no_torque_bound_at_any_instant(searched):
    result, grid = searched["result"], searched["grid"]
    for o, name in enumerate(OUTPUTS):
        bounds = result.bound(name, 0.0)
        peak = np.max(bounds[:, 1] - bounds[:, 0])
        above = (grid["max"][:, o] - bounds[:, 1]) / peak
        below = (bounds[:, 0] - grid["min"][:, o]) / peak
        print(f"{name}: grid beyond the upper bound by at most {above.max():+.2e} of the peak {peak:.3g} N m "
              f"(t = {result.t[np.argmax(above)]:.3f} s), below the lower by {below.max():+.2e} "
              f"(t = {result.t[np.argmax(below)]:.3f} s)")
        assert max(above.max(), below.max()) <= TOLERANCE
