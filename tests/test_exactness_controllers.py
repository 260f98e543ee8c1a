"""The pick-and-place example's bounds under each control law against an independent search (slow).

The example (five fuzzy parameters: the payload, triangular [0.4, 0.5, 0.7] kg,
and the four friction coefficients, +-5 %; a rest-to-rest line that ends at
t = 1 s and a rest phase after it) under each controller kind at its default
gains: "computed_torque" (the example's own law, whose errors and positions
``tests/test_exactness_pick_and_place.py`` checks; here its torques too),
"passivity" (Slotine-Li), "sliding_mode" (the passivity law with a saturated
switching term), "pid" (joint PID with gravity and friction compensation) and
"feedforward" (the model's inverse dynamics along the reference, integrated by
the linearly implicit step), at the default ``[integration] substeps = "auto"`` and the default
``[analysis] polish_every_bound = "auto"`` (``uncertainty.search.every_bound``: on this example the
refinement runs out of rounds under every law but feedforward, so the stage runs); and "pid" once more
with ``polish_every_bound = false``, whose bounds are not exact (a strict expected failure).
Every output is bounded, the joint torques ``tau1``, ``tau2`` (N m) included.

At 20 instants, chosen as ``tests/test_exactness_pick_and_place.py`` chooses
them (11 fixed ones, the instant the joint speeds reach the Coulomb smoothing
velocity, and the 8 where the grid's interior beats its own points on the box
edges by most), ``independent_search``'s 7^5 grid and bounded Nelder-Mead from
its three best points per problem (sharing nothing with the analysis but the
simulator, on the analysis' RK4 schedule) must not beat any bound by more than
1e-3 of the output's peak envelope width; nor may any of the grid's 16,807
points at any of the 1501 instants.  A minimum of e_sum is compared only where
the search finds it clearly above 0 (by more than 1e-2 of the peak).  No
instant is excluded, the torques' included.
"""

import dataclasses
import functools
import pathlib
import time

import numpy as np
import pytest
from independent_search import bound_misses, grid_misses, search

import uncertainty
from uncertainty.model.scenario_file import load
from uncertainty.model.settings import ControllerSettings

pytestmark = pytest.mark.slow

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "pick_and_place.toml"
KINDS = ("computed_torque", "passivity", "sliding_mode", "pid", "feedforward")
OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp", "tau1", "tau2")
N_FROM_GAPS = 8
#: Fixed instants (s) besides the one where the joint speeds reach the smoothing velocity (the pick-and-place
#: test's).  The motion ends at 1.0 s; the analysis' duration is 1.5 s.
FIXED_S = (0.002, 0.010, 0.060, 0.500, 0.950, 0.990, 1.000, 1.020, 1.100, 1.300, 1.500)
#: A minimum of e_sum carries information where the search finds it above this fraction of the peak.
CLEARLY_ABOVE_ZERO = 1e-2
TOLERANCE = 1e-3


#: PID with ``[analysis] polish_every_bound = false`` (no ``uncertainty.search.every_bound``), a case beside the kinds.
PID_WITHOUT_EVERY_BOUND = "pid, polish_every_bound = false"
CASES = KINDS + (PID_WITHOUT_EVERY_BOUND,)


def kind_of(case):
    """The controller kind of a case of ``CASES``."""
    return "pid" if case == PID_WITHOUT_EVERY_BOUND else case


def setting_of(case):
    """``[analysis] polish_every_bound`` of a case of ``CASES``."""
    return False if case == PID_WITHOUT_EVERY_BOUND else "auto"


def scenario_of(case):
    """The pick-and-place example under the case's controller kind (its default gains), every output bounded."""
    scenario = load(EXAMPLE)
    analysis = dataclasses.replace(scenario.analysis, outputs=OUTPUTS, polish_every_bound=setting_of(case))
    return dataclasses.replace(scenario, controller=ControllerSettings(kind=kind_of(case)), analysis=analysis)


#: Without the every-bound stage the joint PID's bounds are not exact (measured 2026-12-25): the torques are, since
#: the reversal stage's ridge and slope seeds (tau1 within 2.6e-4 of the peak, tau2 within 9.5e-4), but the search
#: beats e1, e2, x_P and y_P by up to 2.1e-3 (e1's minimum at 1.1 s, e2's maximum at 1.5 s) and the 7^5 grid x_P at
#: 1.479 s by 4.4e-3.  All but x_P's maximum at 0.065 s are in the hold after 1 s, whose outputs over the box have
#: narrow crests (the limit cycle's velocity reversals, where the residual friction switches): about 10,000 of its
#: 42,028 bounds stay uncertified, and the IPOPT polish stops at its first failure.  The stage, SLSQP from every
#: uncertified bound's incumbent, reaches the search's values at every miss.  Kept visible: strict, so that the test
#: reports when the analysis without the stage is exact.
PID_NOT_EXACT = pytest.mark.xfail(strict=True, reason="pid bounds of e1, e2, x_P, y_P in the hold, without the "
                                  "every-bound stage, miss worse points (up to 2.1e-3 of the peak; the grid 4.4e-3)")

#: The expected failures, per kind and test.  Computed torque's tau1 missed at velocity reversals (measured
#: 2026-12-24: by 0.267 of the peak at 0.065 s, 1.03e-2 at 1.000 s) until the reversal stage
#: (``uncertainty.search.reversals``); now its every bound is within 7.5e-4 (2026-12-25).
NOT_EXACT = {(PID_WITHOUT_EVERY_BOUND, "bounds"): PID_NOT_EXACT, (PID_WITHOUT_EVERY_BOUND, "grid"): PID_NOT_EXACT}


@functools.cache
def analysed(case):
    """The example's analysis in the case (once per case for the module's tests) and its wall seconds."""
    scenario = scenario_of(case)
    assert scenario.simulation.substeps == "auto"
    start = time.perf_counter()
    result = uncertainty.analyze(scenario, progress=False)
    assert result.integration["mode"] == "auto"
    return result, time.perf_counter() - start


@pytest.fixture(scope="module", params=CASES)
def searched(request):
    scenario = scenario_of(request.param)
    result, analysis_s = analysed(request.param)
    start = time.perf_counter()
    found = search(scenario, result, FIXED_S, N_FROM_GAPS, outputs=OUTPUTS)
    searched_s = time.perf_counter() - start
    counts = result.counts
    print(f"\n{request.param}: the analysis took {analysis_s:.1f} s, the independent search {searched_s:.1f} s "
          f"(substeps {int(result.substeps.min())} to {int(result.substeps.max())}; refinement settled: "
          f"{counts['refinement_settled']}; every-bound polishes: {counts.get('every_bound_polishes', 0)}, "
          f"stage {counts['stage_seconds'].get('every_bound', 0.0):.1f} s)")
    return {**found, "case": request.param}


def test_the_search_box_is_the_analysis_alpha_0_box(searched):
    result, problem = searched["result"], searched["problem"]
    assert result.uncertain == problem.names == ("v1", "v2", "d1", "d2", "m_payload")
    assert result.outputs == OUTPUTS == problem.output_names
    assert searched["scenario"].controller.kind == kind_of(searched["case"])
    assert searched["scenario"].analysis.polish_every_bound == setting_of(searched["case"])
    # "auto" runs the stage exactly where the refinement ran out of rounds.
    counts = result.counts
    assert ("every_bound_polishes" in counts) == (setting_of(searched["case"]) == "auto"
                                                  and not counts["refinement_settled"])
    assert len(searched["instants"]) == len(FIXED_S) + 1 + N_FROM_GAPS
    np.testing.assert_array_equal(result.boxes[0], problem.box)


def test_every_bound_agrees_with_the_independent_search(searched, request):
    if (searched["case"], "bounds") in NOT_EXACT:
        request.applymarker(NOT_EXACT[searched["case"], "bounds"])
    print(f"\n{searched['case']}:", end="")
    misses = bound_misses(searched, TOLERANCE, CLEARLY_ABOVE_ZERO)
    assert {name for name, _ in misses} == set(OUTPUTS)
    failures = [f"{name} {key}: beyond the analysis by {miss.max():.2e} of the peak"
                for (name, key), miss in misses.items() if miss.max() > TOLERANCE]
    assert not failures, f"{searched['case']}: " + "; ".join(failures)


def test_the_grid_beats_no_bound_at_any_instant(searched, request):
    """The 16,807 grid points, at every one of the 1501 instants, lie within the bounds to TOLERANCE of the peak."""
    if (searched["case"], "grid") in NOT_EXACT:
        request.applymarker(NOT_EXACT[searched["case"], "grid"])
    print(f"\n{searched['case']}:")
    worst = grid_misses(searched, OUTPUTS, TOLERANCE, CLEARLY_ABOVE_ZERO)
    failures = [f"{name}: a grid point beyond the analysis' bounds by {miss:.2e} of the peak"
                for name, miss in worst.items() if miss > TOLERANCE]
    assert not failures, f"{searched['case']}: " + "; ".join(failures)


#: Every instant (s) of joint 1's first velocity reversal under computed torque, where the plants that reverse last
#: hold tau1's upper bound (``uncertainty.search.reversals``).
REVERSAL_S = tuple(round(0.058 + 0.001 * i, 3) for i in range(11))


def test_computed_torque_s_torques_through_joint_1_s_reversal_agree_with_the_independent_search():
    """At each instant of 0.058-0.068 s, where joint 1's velocity comes up to zero and a sliver of the box (5e-4 of
    d1's range at 0.065 s) has not reversed yet, the independent search beats no torque bound by more than 1e-3 of
    the peak (before the reversal stage: by 0.267 at 0.065 s)."""
    scenario = scenario_of("computed_torque")
    result, _ = analysed("computed_torque")
    found = search(scenario, result, REVERSAL_S, 0, outputs=("tau1", "tau2"))
    assert {round(float(t), 3) for t in result.t[found["instants"]]} >= set(REVERSAL_S)
    misses = bound_misses(found, TOLERANCE, CLEARLY_ABOVE_ZERO)
    failures = [f"{name} {key}: beyond the analysis by {miss.max():.2e} of the peak"
                for (name, key), miss in misses.items() if miss.max() > TOLERANCE]
    assert not failures, "; ".join(failures)
