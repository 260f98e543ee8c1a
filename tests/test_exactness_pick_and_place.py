"""The pick-and-place example's bounds against an independent search (slow).

Five fuzzy parameters (the payload, triangular [0.4, 0.5, 0.7] kg, and the
four friction coefficients, +-5 %), a rest-to-rest line that ends at t = 1 s
and a rest phase after it.  At 20 instants the extremes of every output over
the alpha = 0 box are searched by code that shares nothing with the analysis
but the simulator:

* a full-factorial grid of 7^5 = 16,807 points over the box (its edges and
  corners included), simulated in batches;
* bounded Nelder-Mead (scipy) from the three best grid points of every
  problem (output, instant, max or min), in unit coordinates of the box, all
  problems in lockstep so that each round of evaluations is one batch.

The instants: the first milliseconds, the instant the joint speeds reach the
Coulomb smoothing velocity (where the friction mismatch starts to act), the
middle of the move, the end of the motion and the instants before it, the
rest phase after it, and the 8 instants where the grid's interior beats its
own points on the box edges by most (where extremes lie off the edges).  A
minimum of e_sum is compared only where the search finds it clearly above 0
(by more than 1e-2 of the peak).  The search is ``independent_search``'s.

Both at ``[integration] substeps = 1`` (the default, the example's) and with
``"auto"``, where the search runs the schedule the analysis chose.
"""

import dataclasses
import pathlib

import numpy as np
import pytest
from independent_search import OUTPUTS, bound_misses, grid_misses, search

import uncertainty
from uncertainty.model.scenario_file import load

pytestmark = pytest.mark.slow

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "pick_and_place.toml"
N_FROM_GAPS = 8
#: Fixed instants (s) besides the one where the joint speeds reach the smoothing velocity.
#: The motion ends at 1.0 s; the analysis' duration is 1.5 s.
FIXED_S = (0.002, 0.010, 0.060, 0.500, 0.950, 0.990, 1.000, 1.020, 1.100, 1.300, 1.500)
#: A minimum of e_sum carries information where the search finds it above this fraction of the peak.
CLEARLY_ABOVE_ZERO = 1e-2
TOLERANCE = 1e-3


@pytest.fixture(scope="module", params=[1, "auto"], ids=["one_substep", "auto"])
def searched(request):
    scenario = load(EXAMPLE)
    scenario = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation,
                                                                            substeps=request.param))
    result = uncertainty.analyze(scenario, progress=False)
    if request.param == "auto":
        assert result.integration["mode"] == "auto" and result.substeps.max() > 1
    else:
        assert np.all(result.substeps == 1)
    return search(scenario, result, FIXED_S, N_FROM_GAPS)


def test_the_search_box_is_the_analysis_alpha_0_box(searched):
    result, problem = searched["result"], searched["problem"]
    assert result.uncertain == problem.names == ("v1", "v2", "d1", "d2", "m_payload")
    np.testing.assert_array_equal(result.boxes[0], problem.box)


def test_every_bound_agrees_with_the_independent_search(searched):
    misses = bound_misses(searched, TOLERANCE, CLEARLY_ABOVE_ZERO)
    for (name, key), miss in misses.items():
        assert miss.max() <= TOLERANCE, f"{name} {key}: beyond the analysis by {miss.max():.2e} of the peak"


def test_the_grid_beats_no_bound_at_any_instant(searched):
    """The 16,807 grid points, at every one of the 1501 instants, lie within the bounds to TOLERANCE of the peak.

    The instants the Nelder-Mead searches do not cover included two that the face grids of few votes
    (``uncertainty.search.faces.SPARSE_GRID_SIDE``) made exact: the minima of x_P at t = 0.125 s (in a narrow
    curved valley of the (v2, d2) face; 1.7e-3 of the peak short before) and of y_P at 0.146 s (1.3e-3).
    """
    print()
    worst = grid_misses(searched, OUTPUTS, TOLERANCE, CLEARLY_ABOVE_ZERO)
    for name, miss in worst.items():
        assert miss <= TOLERANCE, f"{name}: a grid point beyond the analysis' bounds by {miss:.2e} of the peak"
