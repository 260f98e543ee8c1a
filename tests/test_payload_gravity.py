"""A payload at P and gravity in the plane: the model against independent formulations, and the closed loop.

The independent formulations are those of ``tests/test_model.py`` (Eq. 7 typed
from the paper, the loop closure's Jacobians by hand, the multiplier
formulation), extended by hand with the payload as a point mass at the end of
chain 2's distal link (the derivation puts it on chain 1's: both are P where
the loop closes) and with gravity as generalised forces.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from generated import fivebar
from tests.conftest import random_configurations
from tests.paper_runs import REFERENCE, paper_runs
from tests.test_lanes import lane_run, native_run
from tests.test_model import (
    coriolis_eq7,
    gravity_forces,
    lagrange_multiplier_accelerations,
    mass_matrix_with_payload,
    payload_terms,
    potential_energy,
)
from uncertainty.model.parameters import INDEX, PARAMETERS, with_values
from uncertainty.model.scenario import preset
from uncertainty.simulation.sensitivity import output_sensitivities
from uncertainty.simulation.simulate import Simulator

VERTICAL = {"g_x": 0.0, "g_y": -9.81}
FRICTION = ("v1", "v2", "d1", "d2")


def random_parameters(paper, rng):
    """The paper's vector with every entry off by up to 10 %, a payload of 0-2 kg, gravity of 0-9.81 m/s^2."""
    p = paper * rng.uniform(0.9, 1.1, len(paper))
    direction = rng.uniform(0, 2 * np.pi)
    magnitude = rng.uniform(0, 9.81)
    return with_values(p, {"m_payload": rng.uniform(0, 2), "g_x": magnitude * np.cos(direction),
                           "g_y": magnitude * np.sin(direction)})


def random_states(paper, n, seed):
    """n (p, qa, qp, dqa) with random parameters, each configuration by independent geometry."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = random_parameters(paper, rng)
        qa, qp, _ = random_configurations(p, 1, rng)[0]
        out.append((p, qa, qp, rng.uniform(-3, 3, 2)))
    return out, rng


def test_the_parameter_vector_appends_payload_and_gravity(paper):
    assert PARAMETERS[-3:] == ("m_payload", "g_x", "g_y") and len(PARAMETERS) == 25
    assert PARAMETERS[:4] == ("l1_1", "l1_2", "l2_1", "l2_2") and PARAMETERS[18:22] == FRICTION
    assert [fivebar.PAPER[name] for name in PARAMETERS[-3:]] == [0.0, 0.0, 0.0]
    assert fivebar.UNITS["m_payload"] == "kg" and fivebar.UNITS["g_y"] == "m/s^2"


def test_forward_dynamics_matches_lagrange_multipliers(paper):
    states, rng = random_states(paper, 1000, 20261215)
    worst = worst_inverse = 0.0
    for p, qa, qp, dqa in states:
        tau = rng.uniform(-50, 50, 2)
        jac = np.asarray(fivebar.passive_jacobian(qa, p))
        q, dq = np.concatenate([qa, qp]), np.concatenate([dqa, jac @ dqa])
        reference = lagrange_multiplier_accelerations(q, dq, tau, p, 0.01)[:2]
        generated = np.asarray(fivebar.forward_dynamics(qa, dqa, tau, p, 0.01)).ravel()
        worst = max(worst, np.linalg.norm(generated - reference) / np.linalg.norm(reference))
        torque = np.asarray(fivebar.inverse_dynamics(qa, dqa, reference, p, 0.01)).ravel()
        worst_inverse = max(worst_inverse, np.linalg.norm(torque - tau) / np.linalg.norm(tau))
    assert worst < 1e-10
    assert worst_inverse < 1e-10


def coriolis_with_payload(q, dq, p):
    """Eq. 7's C with the payload at the end of chain 1's distal link: gamma_1 + m_P l1_1 l2_1."""
    extra = p[INDEX["m_payload"]] * p[INDEX["l1_1"]] * p[INDEX["l2_1"]]
    c = coriolis_eq7(q, dq, p)
    s = np.sin(q[0] - q[2])
    c[0, 2] += extra * dq[2] * s
    c[2, 0] -= extra * dq[0] * s
    return c


def test_reduced_dynamics_and_gravity_equal_independent_evaluations(paper):
    states, _ = random_states(paper, 300, 31)
    for p, qa, qp, dqa in states:
        q = np.concatenate([qa, qp])
        psi, psi_rate = np.asarray(fivebar.psi(qa, p)), np.asarray(fivebar.psi_rate(qa, dqa, p))
        dq = psi @ dqa
        mass_t, coriolis_t = (np.asarray(m) for m in fivebar.reduced_dynamics(qa, dqa, p))
        gravity_t = np.asarray(fivebar.reduced_gravity(qa, p)).ravel()
        # Payload on chain 1, as derived: the matrices themselves (Eq. 14).
        mass_1 = mass_matrix_with_payload(q, p, payload_chain=1)
        np.testing.assert_allclose(mass_t, psi.T @ mass_1 @ psi, rtol=1e-12, atol=1e-14)
        coriolis_1 = coriolis_with_payload(q, dq, p)
        np.testing.assert_allclose(coriolis_t, psi.T @ mass_1 @ psi_rate + psi.T @ coriolis_1 @ psi,
                                   rtol=1e-11, atol=1e-12)
        # Payload on chain 2: the same M_t, C_t theta_a' and G_t on the constraint manifold.
        mass_2 = mass_matrix_with_payload(q, p, payload_chain=2)
        np.testing.assert_allclose(mass_t, psi.T @ mass_2 @ psi, rtol=1e-12, atol=1e-14)
        velocity_force = coriolis_eq7(q, dq, p) @ dq + payload_terms(q, dq, p, 2)[1]
        np.testing.assert_allclose(coriolis_t @ dqa, psi.T @ (mass_2 @ psi_rate @ dqa + velocity_force),
                                   rtol=1e-11, atol=1e-11)
        for chain in (1, 2):
            np.testing.assert_allclose(gravity_t, -psi.T @ gravity_forces(q, p, chain), rtol=1e-12, atol=1e-12)


def test_reduced_gravity_is_the_gradient_of_the_potential_on_the_manifold(paper):
    states, _ = random_states(paper, 50, 37)
    step = 1e-6
    def potential(angles, p):
        qp = np.asarray(fivebar.forward_kinematics(angles, p)[0]).ravel()
        return potential_energy(np.concatenate([angles, qp]), p)

    for p, qa, _, _ in states:
        gradient = np.array([potential(qa + step * e, p) - potential(qa - step * e, p) for e in np.eye(2)]) / (2 * step)
        gravity_t = np.asarray(fivebar.reduced_gravity(qa, p)).ravel()
        # Central differences: error of order step^2 times the third derivative, far below 1e-7 here.
        np.testing.assert_allclose(gravity_t, gradient, rtol=1e-7, atol=1e-7 * np.abs(gradient).max())


def test_mt_rate_minus_twice_ct_is_skew_symmetric_with_payload(paper):
    qa, dqa = ca.SX.sym("qa", 2), ca.SX.sym("dqa", 2)
    states, _ = random_states(paper, 100, 41)
    for p, qa_value, _, dqa_value in states:
        mass_t, coriolis_t = fivebar.reduced_dynamics(qa, dqa, p)
        mass_rate = ca.reshape(ca.jtimes(ca.vec(mass_t), qa, dqa), 2, 2)
        value = np.asarray(ca.Function("n", [qa, dqa], [mass_rate - 2 * coriolis_t])(qa_value, dqa_value))
        assert np.abs(value + value.T).max() <= 1e-10 * max(1.0, np.abs(value).max())


#: Free motions from near the hanging equilibrium (P below the base), gravity 20 degrees off the vertical.
FREE_MOTIONS = (((-1.0, 4.2), (0.5, -0.5)), ((-0.9, 4.0), (1.0, 0.5)), ((-1.3, 4.4), (-1.0, 1.0)))


@pytest.mark.parametrize("qa0, dqa0", FREE_MOTIONS)
def test_free_motion_conserves_kinetic_plus_potential_energy(frictionless, qa0, dqa0):
    angle = np.radians(290)
    p = with_values(frictionless, {"m_payload": 1.0, "g_x": 9.81 * np.cos(angle), "g_y": 9.81 * np.sin(angle)})
    x = ca.SX.sym("x", 4)
    ode = ca.vertcat(x[2:4], fivebar.forward_dynamics(x[0:2], x[2:4], ca.DM.zeros(2), p, 0.0))
    times = np.linspace(0, 1, 101)
    integrator = ca.integrator("free", "cvodes", {"x": x, "ode": ode}, 0.0, times[1:],
                               {"abstol": 1e-14, "reltol": 1e-13})
    x0 = np.r_[qa0, dqa0]
    trajectory = np.hstack([x0[:, None], np.asarray(integrator(x0=x0)["xf"])])

    def energies(state):
        """T and V from the 4 coordinates, both typed independently (payload along chain 2)."""
        qp = np.asarray(fivebar.forward_kinematics(state[0:2], p)[0]).ravel()
        jac = np.asarray(fivebar.passive_jacobian(state[0:2], p))
        q, dq = np.r_[state[0:2], qp], np.r_[state[2:4], jac @ state[2:4]]
        return 0.5 * dq @ mass_matrix_with_payload(q, p) @ dq, potential_energy(q, p)

    kinetic, potential = np.array([energies(s) for s in trajectory.T]).T
    total = kinetic + potential
    # Relative to the kinetic energy scale of the motion (its largest T): the energy the motion exchanges.
    assert np.abs(total - total[0]).max() / kinetic.max() < 1e-8
    assert np.ptp(potential) > 0.3 * kinetic.max()  # gravity really does work on the motion
    measures = np.array([np.asarray(fivebar.singularity_measures(s[0:2], p)).ravel() for s in trajectory.T])
    assert measures[:, 0].min() > 0.5  # far from the parallel singularity: the assembly mode holds


def test_without_payload_and_gravity_the_paper_runs_are_unchanged():
    reference = np.load(REFERENCE)
    runs = paper_runs()
    np.testing.assert_array_equal(runs["signs"], reference["signs"])
    np.testing.assert_array_equal(runs["t"], reference["t"])
    assert np.all(runs["plants"][:, [INDEX[name] for name in ("m_payload", "g_x", "g_y")]] == 0)
    assert np.abs(runs["e"] - reference["e"]).max() <= 1e-12
    assert np.abs(runs["xy"] - reference["xy"]).max() <= 1e-12


def vertical_simulator(feedforward, robot_changes=VERTICAL):
    """The paper preset in a vertical plane (g_y = -9.81), the controller's model as its robot."""
    scenario = preset("paper")
    robot = with_values(scenario.robot, robot_changes)
    controller = dataclasses.replace(scenario.controller, acceleration_feedforward=feedforward)
    return Simulator.from_scenario(dataclasses.replace(scenario, robot=robot, controller=controller))


def test_gravity_is_compensated_with_the_plant_equal_to_the_model():
    simulator = vertical_simulator(feedforward=True)
    nominal = simulator.model_parameters[None]
    assert simulator.friction_only(nominal)
    _, outputs = simulator.outputs(nominal)  # the friction-only roll-out: gravity cancels symbolically
    assert np.abs(outputs[0, :, 0:2]).max() < 1e-9
    # The general roll-outs compute the plant's G_t and the controller's separately: they cancel numerically.
    for run in (lane_run, native_run):
        _, general = run(simulator, nominal, "general")
        assert np.abs(general[0, :, 0:2]).max() < 1e-9
    # What error there is (5.4e-10 rad: RK4's, the reference not being a polynomial) is the horizontal robot's.
    horizontal = vertical_simulator(feedforward=True, robot_changes={})
    _, flat = lane_run(horizontal, horizontal.model_parameters[None], "general")
    assert np.abs(general[0, :, 0:2] - flat[0, :, 0:2]).max() <= 1e-14
    # A controller whose model has no gravity lets the same plant sag: gravity is in the plant.
    _, sagging = lane_run(horizontal, simulator.model_parameters[None], "general")
    assert np.abs(sagging[0, :, 0:2]).max() > 1e-4


def test_nominal_error_without_feedforward_does_not_depend_on_gravity():
    # With the plant equal to the model, e'' = qd'' - w whatever M_t, C_t and G_t are.
    horizontal = vertical_simulator(feedforward=False, robot_changes={})
    vertical = vertical_simulator(feedforward=False)
    _, flat = lane_run(horizontal, horizontal.model_parameters[None], "general")
    _, upright = lane_run(vertical, vertical.model_parameters[None], "general")
    _, upright_friction_only = vertical.outputs(vertical.model_parameters[None])
    peak = np.abs(flat[0, :, 0:2]).max()
    assert 5e-5 < peak < 1.6e-4  # the preset's nominal error (docs/model.md)
    assert np.abs(upright[0, :, 0:2] - flat[0, :, 0:2]).max() <= 1e-12
    assert np.abs(upright_friction_only[0, :, 0:2] - flat[0, :, 0:2]).max() <= 1e-12


def test_friction_only_rollout_stays_exact_with_payload_and_gravity():
    simulator = vertical_simulator(feedforward=False, robot_changes={**VERTICAL, "m_payload": 0.5})
    base = simulator.model_parameters
    rng = np.random.default_rng(43)
    plants = np.array([with_values(base, {name: base[INDEX[name]] * f for name, f in zip(FRICTION, factors)})
                       for factors in rng.uniform(0.95, 1.05, (8, 4))])
    assert np.all(simulator.friction_only_rows(plants))
    _, friction_only = lane_run(simulator, plants, "friction")
    _, general = lane_run(simulator, plants, "general")
    assert np.abs(friction_only[:, :, 0:2]).max() > 1e-3  # friction mismatch of a few percent: mrad errors
    assert np.abs(friction_only[:, :, 0:4] - general[:, :, 0:4]).max() <= 1e-12


def test_the_payload_derivative_is_the_closed_loop_s(paper):
    """``payload_derivative`` (the point mass's kinematics) against ``closed_loop_derivative`` (the Lagrangian).

    Random parameters (payload 0-2 kg in the model, gravity of any direction up
    to 9.81 m/s^2), configurations, rates and integral states; the plant
    differs from the model in friction (+-5 %) and payload (0-2 kg).  With the
    model's own payload it computes ``friction_only_derivative``'s numbers.
    """
    states, rng = random_states(paper, 1000, 20261217)
    computed_torque = {"k_p": 2500.0, "k_d": 100.0, "k_i": 5000.0, "feedforward": 1.0, "coulomb_smoothing": 0.01}
    settings = np.array([computed_torque.get(name, 0.0) for name in fivebar.SETTINGS])  # the other laws' unread
    symbols = [ca.SX.sym(name, n) for name, n in (("x", 6), ("r", 6), ("p_plant", 25), ("p_model", 25),
                                                  ("s", fivebar.N_SETTINGS))]
    payload_derivative, friction_only_derivative = (
        ca.Function(f"{name}_function", symbols, [derivative(*symbols)])
        for name, derivative in (("payload", fivebar.payload_derivative),
                                 ("friction", fivebar.friction_only_derivative)))
    worst = 0.0
    for p, qa, _, dqa in states:
        plant = with_values(p, {name: p[INDEX[name]] * rng.uniform(0.95, 1.05) for name in FRICTION})
        reference = np.concatenate([qa + rng.uniform(-1e-2, 1e-2, 2), dqa + rng.uniform(-0.1, 0.1, 2),
                                    rng.uniform(-50, 50, 2)])
        x = np.concatenate([qa, dqa, rng.uniform(-1e-3, 1e-3, 2)])
        same = np.asarray(payload_derivative(x, reference, plant, p, settings)).ravel()
        assert np.array_equal(same, np.asarray(friction_only_derivative(x, reference, plant, p, settings)).ravel())
        plant = with_values(plant, {"m_payload": rng.uniform(0, 2)})
        payload = np.asarray(payload_derivative(x, reference, plant, p, settings)).ravel()
        general = np.asarray(fivebar.closed_loop(x, reference, plant, p, settings)).ravel()
        worst = max(worst, np.abs(payload - general).max() / np.abs(general).max())
    assert worst < 1e-12  # measured 9e-14


def test_payload_rollout_agrees_with_the_general_one():
    """Plants with another payload than the model's and friction off by +-5 %, vertical plane, whole runs."""
    simulator = vertical_simulator(feedforward=True, robot_changes={**VERTICAL, "m_payload": 0.5})
    base = simulator.model_parameters
    rng = np.random.default_rng(44)
    plants = np.array([with_values(base, {**{name: base[INDEX[name]] * f for name, f in zip(FRICTION, factors[:4])},
                                          "m_payload": 0.5 * factors[4]})
                       for factors in rng.uniform(0.8, 1.2, (8, 5))])
    assert np.all(simulator.variant_rows(plants) == "payload")
    _, payload = lane_run(simulator, plants, "payload")
    _, general = lane_run(simulator, plants, "general")
    peak = np.abs(general[:, :, 0:2]).max()
    assert peak > 1e-3
    # The same dynamics by two routes, rounding apart: measured over the 2 s, 3.1e-13 of the peak in e
    # and 6.4e-16 m in P.
    assert np.abs(payload[:, :, 0:2] - general[:, :, 0:2]).max() <= 1e-11 * peak
    assert np.abs(payload[:, :, 2:4] - general[:, :, 2:4]).max() <= 1e-14


def test_each_plant_runs_the_cheapest_variant_that_holds_it():
    simulator = vertical_simulator(feedforward=True, robot_changes={"m_payload": 0.5})
    base = simulator.model_parameters
    plants = np.array([base, with_values(base, {"d1": 51.0}), with_values(base, {"m_payload": 0.6}),
                       with_values(base, {"v2": 99.0, "m_payload": 0.4}), with_values(base, {"m2_1": 1.1}),
                       with_values(base, {"g_y": -1.0})])
    assert list(simulator.variant_rows(plants)) == ["friction", "friction", "payload", "payload", "general", "general"]
    # Differentiated parameters must be the variant's too (it reads the others from the model).
    assert list(simulator.variant_rows(plants[:2], [INDEX["m_payload"]])) == ["payload", "payload"]
    assert list(simulator.variant_rows(plants[:1], [INDEX["l1_1"]])) == ["general"]


@pytest.mark.parametrize("gravity", [{}, VERTICAL])
def test_a_payload_unknown_to_the_model_gives_an_error(gravity):
    simulator = vertical_simulator(feedforward=True, robot_changes=gravity)
    plant = with_values(simulator.model_parameters, {"m_payload": 0.5})
    assert not simulator.friction_only(plant[None])
    result = simulator.run(plant)
    assert np.abs(result.e).max() > 1e-5
    # The model's own payload: exact again.
    informed = vertical_simulator(feedforward=True, robot_changes={**gravity, "m_payload": 0.5})
    assert np.abs(informed.run(plant).e).max() < 1e-9


@pytest.mark.parametrize("name, step", [("m_payload", 1e-5), ("g_y", 1e-4)])
def test_sensitivities_to_payload_and_gravity_match_central_differences(name, step):
    simulator = vertical_simulator(feedforward=False, robot_changes={**VERTICAL, "m_payload": 0.5})
    plant = with_values(simulator.model_parameters, {"m_payload": 0.6, "g_y": -9.5, "v1": 103.0})
    index = INDEX[name]
    _, dy = output_sensitivities(simulator, plant, [index, INDEX["v1"]])
    up, down = plant.copy(), plant.copy()
    up[index] += step
    down[index] -= step
    _, y = simulator.outputs(np.array([up, down]))
    central = (y[0] - y[1]) / (2 * step)
    # As for the other parameters (tests/test_lanes.py): truncation O(step^2) and amplified rounding,
    # both far below 1e-5 of the peak; a wrong derivative would be off by orders of magnitude.
    assert np.abs(central[:, 0:4]).max() > 0
    assert np.all(np.abs(dy[0, :, :, 0] - central).max(axis=0) <= 1e-5 * np.abs(central).max(axis=0))
