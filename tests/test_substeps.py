"""RK4 substeps per output interval: the lane roll-out, sensitivities and adjoint against independent forms.

A schedule of ``substeps[k]`` RK4 steps in output interval k must be the same
arithmetic in every form the project integrates in: the lane kernels (C
driver ``lanes_driver.c``), CasADi's ``mapaccum`` roll-out
(``generated.fivebar.rk4_rollout``), the forward sensitivities and the adjoint
sweep (which computes the states inside each interval again).  One step
everywhere must be today's scheme bit for bit.
"""

import dataclasses

import numpy as np
import pytest

import uncertainty
from generated import fivebar
from uncertainty.model.parameters import INDEX
from uncertainty.simulation import adjoint, sensitivity, step_control
from uncertainty.simulation.simulate import output_columns, schedule_stage_times

DURATION = 0.3
FRICTION = ("v1", "v2", "d1", "d2")


@pytest.fixture(scope="module")
def scenario():
    paper = uncertainty.preset("paper")
    return dataclasses.replace(paper, simulation=dataclasses.replace(paper.simulation, duration=DURATION))


@pytest.fixture(scope="module")
def schedule(scenario):
    """A schedule that varies: 1, 2, 3 and 5 steps in turn (odd counts too)."""
    return np.resize(np.array([1, 2, 3, 5], dtype=np.int64), scenario.simulation.n_steps)


def plants(scenario, n=3):
    base = np.asarray(scenario.robot, dtype=float)
    rows = np.tile(base, (n, 1))
    rows[:, [INDEX[name] for name in FRICTION]] *= np.linspace(0.95, 1.05, n)[:, None]
    rows[:, INDEX["m2_1"]] *= np.linspace(1.0, 1.04, n)  # the general variant as well
    return rows


def test_stage_times_of_a_schedule():
    times = schedule_stage_times(1e-3, np.array([1, 2]))
    np.testing.assert_allclose(times, [0, 5e-4, 1e-3, 1.25e-3, 1.5e-3, 1.75e-3, 2e-3], rtol=0, atol=1e-18)
    np.testing.assert_array_equal(output_columns(np.array([1, 2])), [0, 2, 6])
    np.testing.assert_array_equal(schedule_stage_times(1e-3, np.ones(4, dtype=np.int64)),
                                  np.arange(9) * 5e-4)


def test_one_substep_everywhere_is_the_default_bit_for_bit(scenario):
    default = uncertainty.Simulator.from_scenario(scenario)
    explicit = default.with_substeps(np.ones(scenario.simulation.n_steps, dtype=np.int64))
    rows = plants(scenario)
    for a, b in zip(default.outputs(rows), explicit.outputs(rows)):
        np.testing.assert_array_equal(a, b)


def test_lane_rollout_with_a_schedule_equals_casadi_mapaccum(scenario, schedule):
    simulator = uncertainty.Simulator.from_scenario(scenario, substeps=schedule)
    rows = plants(scenario)
    states, outputs = simulator.outputs(rows)
    rollout = fivebar.rk4_rollout(scenario.simulation.n_steps, "general", schedule)
    for row, plant in enumerate(rows):
        x, y = (np.asarray(a).T for a in rollout(simulator.initial_state, simulator.reference, plant,
                                                 simulator.model_parameters, simulator.control_vector,
                                                 scenario.simulation.dt))
        np.testing.assert_allclose(states[row], x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(outputs[row], y, rtol=0, atol=1e-9)  # torques: N m


def test_a_doubled_schedule_converges_at_fourth_order(scenario):
    """Against 32 steps everywhere: each doubling of the steps cuts the error by about 16 (RK4)."""
    rows = plants(scenario)[[0]]
    base = uncertainty.Simulator.from_scenario(scenario)
    fine = base.with_substeps(np.full(scenario.simulation.n_steps, 32)).outputs(rows)[1]
    errors = [np.abs(base.with_substeps(np.full(scenario.simulation.n_steps, n)).outputs(rows)[1][..., 0:2]
                     - fine[..., 0:2]).max() for n in (4, 8)]
    assert 10 < errors[0] / errors[1] < 24, errors


def test_forward_sensitivities_with_a_schedule_match_central_differences(scenario, schedule):
    simulator = uncertainty.Simulator.from_scenario(scenario, substeps=schedule)
    assert_sensitivities_match_central_differences(simulator, plants(scenario)[1], INDEX["d1"])


def assert_sensitivities_match_central_differences(simulator, plant, index):
    """e1, e2's forward sensitivities to parameter ``index`` against central differences of 1e-4 of it."""
    _, dy = sensitivity.output_sensitivities(simulator, plant[None], [index])
    step = 1e-4 * plant[index]
    up, down = plant.copy(), plant.copy()
    up[index] += step
    down[index] -= step
    difference = (simulator.outputs(up[None])[1] - simulator.outputs(down[None])[1])[0] / (2 * step)
    scale = np.abs(difference[:, 0:2]).max()
    np.testing.assert_allclose(dy[0, :, 0:2, 0], difference[:, 0:2], rtol=0, atol=1e-5 * scale)


def test_adjoint_gradients_with_a_schedule_equal_forward_sensitivities(scenario, schedule):
    simulator = uncertainty.Simulator.from_scenario(scenario, substeps=schedule)
    rows = plants(scenario)
    indices = [INDEX[name] for name in FRICTION] + [INDEX["m2_1"]]
    instants = np.array([40, 150, scenario.simulation.n_steps])
    seeds = np.zeros((len(rows), 1, 6))
    seeds[:, 0, 0], seeds[:, 0, 1] = 1.0, -0.5
    _, _, gradients = adjoint.instant_gradients(simulator, rows, instants, seeds, indices)
    _, dy = sensitivity.output_sensitivities(simulator, rows, indices)
    for row, k in enumerate(instants):
        forward = seeds[row, 0] @ dy[row, k]
        np.testing.assert_allclose(gradients[row, 0], forward, rtol=1e-9, atol=1e-12 * np.abs(forward).max())


def test_the_probe_measures_the_change_of_one_interval_under_one_more_halving(scenario, schedule):
    """The probe's local error of interval k is the difference of two one-interval runs from the same state."""
    simulator = uncertainty.Simulator.from_scenario(scenario, substeps=schedule)
    rows = plants(scenario)[[2]]
    local = step_control.local_errors(simulator, rows)
    states, _ = simulator.outputs(rows)
    step = fivebar.RK4_STEPS["general"]
    dt = scenario.simulation.dt

    def advance(x, count, reference, start):
        for j in range(count):
            r3 = reference[:, start + 2 * j:start + 2 * j + 3].T.ravel()
            x = np.asarray(step(x, r3, rows[0], simulator.model_parameters, simulator.control_vector,
                                dt / count)).ravel()
        return x

    finer = simulator.with_substeps(2 * schedule)
    for k in (0, 3, 101):
        columns, n = output_columns(schedule)[k], int(schedule[k])
        coarse = advance(states[0, k], n, simulator.reference, columns)
        fine = advance(states[0, k], 2 * n, finer.reference, 2 * columns)
        np.testing.assert_allclose(local[0, :, k], fine - coarse, rtol=1e-6, atol=1e-15)


def test_run_lengths_and_refine():
    assert step_control.run_lengths(np.array([2, 2, 2])) == [[2, 3]]
    refined = step_control.refine(np.ones(9, dtype=np.int64), np.array([0, 0, 0, 0, 20.0, 0, 0, 0, 0]))
    # 20^(1/4) = 2.1: a factor of 4 (the next power of two), spread to two intervals on either side.
    np.testing.assert_array_equal(refined, [1, 1, 4, 4, 4, 4, 4, 1, 1])


def test_a_fixed_schedule_reports_its_error_and_auto_meets_the_tolerance_on_one_run(scenario):
    plant = uncertainty.with_values(scenario.robot, {"v1": 105.0, "v2": 95.0, "d1": 52.5, "d2": 47.5})
    one = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps=1))
    fixed = uncertainty.Simulator.from_scenario(one).run(plant)
    assert fixed.integration.mode == "fixed" and fixed.integration.substeps.max() == 1
    assert fixed.integration.largest > fixed.integration.tolerance  # 1 ms is off by more than 2e-4 of the peak
    auto = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps="auto"))
    run = uncertainty.Simulator.from_scenario(auto).run(plant)
    assert run.integration.mode == "auto" and run.integration.met
    assert run.integration.largest <= run.integration.tolerance
    # The measured error of the chosen schedule: against 64 steps everywhere, within the tolerance of the peak.
    finest = uncertainty.Simulator.from_scenario(scenario, substeps=np.full(scenario.simulation.n_steps, 64))
    exact = finest.outputs(plant[None])[1][0]
    assert np.abs(run.e - exact[:, 0:2]).max() <= run.integration.tolerance * np.abs(exact[:, 0:2]).max()


def test_with_substeps_keeps_the_latest_schedules_and_they_run_as_built_afresh(scenario):
    from uncertainty.simulation.simulate import DERIVED_KEPT
    base = uncertainty.Simulator.from_scenario(scenario)
    n = scenario.simulation.n_steps
    schedules = [np.full(n, k) for k in range(1, DERIVED_KEPT + 2)]
    first = base.with_substeps(schedules[0])
    assert base.with_substeps(schedules[0].copy()) is first  # the same schedule, the same closed loop
    plant = uncertainty.with_values(scenario.robot, {"v1": 104.0, "d2": 48.0})
    fresh = uncertainty.Simulator.from_scenario(scenario, substeps=schedules[0])
    np.testing.assert_array_equal(first.outputs(plant[None])[1], fresh.outputs(plant[None])[1])
    for schedule in schedules[1:]:
        base.with_substeps(schedule)
    assert base.with_substeps(schedules[0]) is not first  # the oldest was let go
    assert base.with_substeps(schedules[-1]) is base.with_substeps(schedules[-1])
