"""The linearly implicit (Rosenbrock) step of the laws that leave the plant's Coulomb friction acting.

Feedforward, and any kind without friction compensation, leave d tanh(v / eps)
of the plant acting at the measured velocity, so their closed loop is stiff
wherever a joint velocity is near zero (lambda ~ d / (eps M), about 1.7e5 1/s on
the pick-and-place move), and RK4 needs up to 64 steps per millisecond there.
Their roll-outs take the second-order L-stable Rosenbrock step of ode23s
(``generated.fivebar.step_method``).  Checked here against independent forms:

- the continuous-time closed loop by CVODES (BDF, rtol 1e-11): the 1 ms step
  is within the default integration tolerance of the run's own peak error, and
  converges at second order;
- the step written out (numpy: a dense 6 x 6 solve with the whole Jacobian of
  the generated closed loop, where the step eliminates blocks to a 2 x 2 solve);
- the lane kernels against CasADi's ``mapaccum`` roll-out, the forward
  sensitivities against central differences, the adjoint against the forward
  sensitivities, with a varying schedule.
"""

import dataclasses
import pathlib

import casadi as ca
import numpy as np
import pytest
from test_substeps import assert_sensitivities_match_central_differences

import uncertainty
from generated import fivebar
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario_file import load
from uncertainty.model.settings import ControllerSettings
from uncertainty.model.trajectory import reference_function
from uncertainty.search import integration_check
from uncertainty.simulation import adjoint, sensitivity
from uncertainty.simulation.simulate import Simulator

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
UNCERTAIN = ("v1", "v2", "d1", "d2", "m_payload")


@pytest.fixture(scope="module")
def pick_and_place():
    """The pick-and-place move (1.5 s, a rest after 1 s) under the feedforward law."""
    scenario = load(EXAMPLES / "pick_and_place.toml")
    return dataclasses.replace(scenario, controller=ControllerSettings(kind="feedforward"))


@pytest.fixture(scope="module")
def short_circle():
    """The paper preset's first 0.3 s under the feedforward law."""
    paper = uncertainty.preset("paper")
    return dataclasses.replace(paper, controller=ControllerSettings(kind="feedforward"),
                               simulation=dataclasses.replace(paper.simulation, duration=0.3))


def corner_plant(scenario):
    """The plant at the upper end of every fuzzy number's support."""
    plant = np.asarray(scenario.robot, dtype=float).copy()
    for name, number in scenario.fuzzy_numbers().items():
        plant[INDEX[name]] = number.support[1]
    return plant


def schedule(scenario):
    """A schedule that varies: 1, 2, 3 and 5 steps in turn."""
    return np.resize(np.array([1, 2, 3, 5], dtype=np.int64), scenario.simulation.n_steps)


@pytest.mark.parametrize("law, method", [
    ("computed_torque", "rk4"), ("pid", "rk4"), ("passivity", "rk4"), ("sliding_mode", "rk4"),
    ("pid-nogravity", "rk4"), ("feedforward", "rosenbrock2"), ("feedforward-nofriction", "rosenbrock2"),
    ("computed_torque-nofriction", "rosenbrock2"), ("pid-nofriction-nogravity", "rosenbrock2")])
def test_the_laws_that_leave_the_plant_friction_acting_take_the_linearly_implicit_step(law, method):
    assert fivebar.step_method(law) == method
    kind, friction, gravity = fivebar.parse_law(law)
    controller = ControllerSettings(kind=kind, friction_compensation=friction,
                                    **({"gravity_compensation": gravity} if kind == "pid" else {}))
    assert (method == "rosenbrock2") == (not controller.compensates_measured_friction)


def test_the_steps_converge_at_second_order_to_the_continuous_closed_loop(pick_and_place):
    """Measured: max |e - e_cvodes| 3.0e-7 rad at 1 ms, 7.5e-8 at 0.5 ms, 1.9e-8 at 0.25 ms, against a peak
    |e| of 9.5e-4 rad; RK4 at 1 ms is off by 6.3e-3 rad and at 16 steps per ms still by 1.8e-4."""
    n = pick_and_place.simulation.n_steps
    base = Simulator.from_scenario(pick_and_place, substeps=np.ones(n, dtype=np.int64))
    assert base.step_method == "rosenbrock2"
    exact_e = continuous_error(pick_and_place, base)
    errors = [np.abs(base.with_substeps(np.full(n, count, dtype=np.int64)).run(corner_plant(pick_and_place)).e
                     - exact_e).max() for count in (1, 2, 4)]
    assert 3.0 < errors[0] / errors[1] < 5.0 and 3.0 < errors[1] / errors[2] < 5.0, errors  # 4: second order


def test_a_run_with_auto_steps_is_the_continuous_closed_loop_to_the_tolerance(pick_and_place):
    """The single-run step control (scale: the run's peak |e|) meets the tolerance against CVODES."""
    simulator = Simulator.from_scenario(pick_and_place)
    exact_e = continuous_error(pick_and_place, simulator)
    run = simulator.run(corner_plant(pick_and_place))
    assert run.integration.met and run.integration.method == "rosenbrock2"
    tolerance = pick_and_place.simulation.integration_tolerance
    assert np.abs(run.e - exact_e).max() <= tolerance * np.abs(exact_e).max()


def continuous_error(scenario, simulator):
    """e = qd - qa of the corner plant by CVODES (BDF, rtol 1e-11) at the simulator's output instants."""
    plant, model = corner_plant(scenario), simulator.model_parameters
    reference = reference_function(simulator.trajectory, model)
    cvodes = fivebar.cvodes_integrator(simulator.times, abstol=1e-13, reltol=1e-11, law=simulator.law)(
        lambda t: reference(t)[0])
    angles = np.asarray(cvodes(simulator.initial_state, plant, model, simulator.control_vector)).T[:, 0:2]
    qd = np.asarray(reference.map(len(simulator.times))(simulator.times)[0])[0:2].T
    return qd - angles


def test_the_step_is_the_rosenbrock_formula_written_out(short_circle):
    """ode23s's step: W = I - h d J, k1 = W^-1 (f0 + h d f_t), k2 = W^-1 (f(x + h/2 k1) - k1) + k1."""
    simulator = Simulator.from_scenario(short_circle)
    plant, model, s = corner_plant(short_circle), simulator.model_parameters, simulator.control_vector
    loop = fivebar.LAW_CLOSED_LOOPS[simulator.law]
    step = fivebar.LAW_STEPS[fivebar.variant_name(simulator.law)]
    h, d = short_circle.simulation.dt, 1.0 / (2.0 + np.sqrt(2.0))
    rng = np.random.default_rng(20261224)
    states, _ = simulator.outputs(plant[None])

    x_sym, r_sym = ca.SX.sym("x", 6), ca.SX.sym("r", 6)
    f_sym = loop(x_sym, r_sym, plant, model, s)
    derivatives = ca.Function("derivatives", [x_sym, r_sym], [f_sym, ca.jacobian(f_sym, x_sym),
                                                              ca.jacobian(f_sym, r_sym)])

    def f(x, r):
        return np.asarray(loop(x, r, plant, model, s)).ravel()

    for k in rng.choice(short_circle.simulation.n_steps, 12, replace=False):
        x = states[0, k] + rng.normal(0, 1e-3, 6)
        r_start, r_mid, r_end = (simulator.reference[:, 2 * k + j] for j in range(3))
        f0, jacobian, f_r = (np.asarray(value) for value in derivatives(x, r_start))
        rate = np.concatenate([r_start[2:6], (r_end[4:6] - r_start[4:6]) / h])
        f_t = f_r @ rate
        w = np.eye(6) - h * d * jacobian
        k1 = np.linalg.solve(w, f0.ravel() + h * d * f_t)
        k2 = np.linalg.solve(w, f(x + h / 2 * k1, r_mid) - k1) + k1
        expected = x + h * k2
        got = np.asarray(step(x, np.concatenate([r_start, r_mid, r_end]), plant, model, s, h)).ravel()
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10 * np.abs(expected - x).max())


def test_lane_rollout_with_a_schedule_equals_casadi_mapaccum(short_circle):
    simulator = Simulator.from_scenario(short_circle, substeps=schedule(short_circle))
    plant = corner_plant(short_circle)
    states, outputs = simulator.outputs(plant[None])
    variant = simulator.variant_rows(plant[None], [INDEX[name] for name in UNCERTAIN[:4]])[0]
    rollout = fivebar.rk4_rollout(short_circle.simulation.n_steps, str(variant), schedule(short_circle))
    x, y = (np.asarray(a).T for a in rollout(simulator.initial_state, simulator.reference, plant,
                                             simulator.model_parameters, simulator.control_vector,
                                             short_circle.simulation.dt))
    np.testing.assert_allclose(states[0], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(outputs[0], y, rtol=0, atol=1e-9)  # torques: N m


def test_forward_sensitivities_with_a_schedule_match_central_differences(short_circle):
    simulator = Simulator.from_scenario(short_circle, substeps=schedule(short_circle))
    plant = corner_plant(short_circle)
    for name in ("d1", "v2"):
        assert_sensitivities_match_central_differences(simulator, plant, INDEX[name])


def test_adjoint_gradients_with_a_schedule_equal_forward_sensitivities(short_circle):
    simulator = Simulator.from_scenario(short_circle, substeps=schedule(short_circle))
    base = corner_plant(short_circle)
    rows = np.tile(base, (3, 1))
    rows[:, [INDEX[name] for name in UNCERTAIN[:4]]] *= np.linspace(0.97, 1.0, 3)[:, None]
    indices = [INDEX[name] for name in UNCERTAIN[:4]]
    instants = np.array([40, 150, short_circle.simulation.n_steps])
    seeds = np.zeros((len(rows), 1, 6))
    seeds[:, 0, 0], seeds[:, 0, 1] = 1.0, -0.5
    _, _, gradients = adjoint.instant_gradients(simulator, rows, instants, seeds, indices)
    _, dy = sensitivity.output_sensitivities(simulator, rows, indices)
    for row, k in enumerate(instants):
        forward = seeds[row, 0] @ dy[row, k]
        np.testing.assert_allclose(gradients[row, 0], forward, rtol=1e-9, atol=1e-12 * np.abs(forward).max())


def test_the_analysis_plan_has_no_stability_floor_for_the_linearly_implicit_step(pick_and_place):
    """RK4 would need steps of lambda h <= 0.75 wherever a velocity is near zero; an L-stable step needs none."""
    simulator = Simulator.from_scenario(pick_and_place)
    box = np.array([number.support for number in pick_and_place.fuzzy_numbers().values()])
    nominal = np.asarray(pick_and_place.robot, dtype=float)[[INDEX[name] for name in UNCERTAIN]]
    points = integration_check.representative_points(box, nominal, pick_and_place.analysis.seed)
    plants = np.tile(pick_and_place.robot, (len(points), 1))
    plants[:, [INDEX[name] for name in UNCERTAIN]] = points
    substeps, plan = integration_check.plan(simulator, plants, pick_and_place.simulation.integration_tolerance)
    assert plan["stiff_intervals"] == 0
    assert substeps.max() < 64
