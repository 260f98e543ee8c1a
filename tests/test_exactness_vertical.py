"""The vertical example's bounds against an independent search (slow).

The robot in a vertical plane on a via-point path, its four link masses +-5 %
and friction crisp.  Its minima of e_sum are mostly constrained ones, above 0:
the nominal error (friction's) is more than 5 % of mass can cancel, so the
zero-error search leaves most instants to the later stages
(``zero_error.chord_settled``, ``zero_error._zero_in_reach``).  At 16 instants the
extremes of every output over the alpha = 0 box are searched by
``independent_search`` (a 7^4 grid, then Nelder-Mead from its three best
points per problem), which shares nothing with the analysis but the
simulator: the first milliseconds, while the robot takes its weight, the via
points' times, the end of the motion and the rest after it, and the 4
instants where the grid's interior beats its edges by most.
"""

import pathlib

import pytest
from independent_search import bound_misses, search

import uncertainty
from tests.fixed_step import one_substep
from uncertainty.model.scenario_file import load

pytestmark = pytest.mark.slow

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "vertical_via_points.toml"
#: The via points are reached at 0, 0.4, ..., 1.6 s; the analysis' duration is 2 s.
FIXED_S = (0.002, 0.010, 0.030, 0.100, 0.400, 0.800, 1.200, 1.600, 1.650, 1.800, 2.000)
N_FROM_GAPS = 4
#: A minimum of e_sum carries information where the search finds it above this fraction of the peak.
CLEARLY_ABOVE_ZERO = 1e-2
TOLERANCE = 1e-3


@pytest.fixture(scope="module")
def searched():
    scenario = one_substep(load(EXAMPLE))  # the search's exactness at one RK4 step
    return search(scenario, uncertainty.analyze(scenario, progress=False), FIXED_S, N_FROM_GAPS)


def test_the_search_box_is_the_analysis_alpha_0_box(searched):
    result, problem = searched["result"], searched["problem"]
    assert result.uncertain == problem.names == ("m1_1", "m1_2", "m2_1", "m2_2")
    assert (result.boxes[0] == problem.box).all()


def test_every_bound_agrees_with_the_independent_search(searched):
    misses = bound_misses(searched, TOLERANCE, CLEARLY_ABOVE_ZERO)
    for (name, key), miss in misses.items():
        assert miss.max() <= TOLERANCE, f"{name} {key}: beyond the analysis by {miss.max():.2e} of the peak"
