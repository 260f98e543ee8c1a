"""The symbolic model and its generated code against Eq. 6 and independent formulations.

The independent formulations (Eq. 7 typed from the paper, the loop closure's
Jacobians by hand, and the multiplier formulation) live in
``tests/continuous_reference.py``, whose closed loop integrates them; they
carry the payload and gravity as well, and ``tests/test_payload_gravity.py``
imports them from here.
"""

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from derive import dynamics as dyn
from derive import kinematics as kin
from derive.parameters import chain_symbols, payload_symbols
from generated import fivebar
from tests.conftest import random_configurations
from tests.continuous_reference import (  # noqa: F401 (coriolis_eq7, gravity_forces: for test_payload_gravity.py)
    body_points,
    constraint_jacobian,
    coriolis_eq7,
    gravity_forces,
    lagrange_multiplier_accelerations,
    mass_matrix_eq7,
    payload_terms,
)
from uncertainty.model.parameters import INDEX


def eq6_matrices(chain, payload=0):
    """M_i and C_i of Eq. 6 for chain i, a point mass ``payload`` at the end of its distal link."""
    s = chain_symbols(chain)
    i = chain - 1
    alpha = s["I1"] + s["m1"] * s["r1"] ** 2 + (s["m2"] + payload) * s["l1"] ** 2
    beta = s["I2"] + s["m2"] * s["r2"] ** 2 + payload * s["l2"] ** 2
    gamma = s["l1"] * (s["m2"] * s["r2"] + payload * s["l2"])
    c, sn = sp.cos(kin.qa[i] - kin.qp[i]), sp.sin(kin.qa[i] - kin.qp[i])
    mass = sp.Matrix([[alpha, gamma * c], [gamma * c, beta]])
    coriolis = sp.Matrix([[0, gamma * kin.dqp[i] * sn], [-gamma * kin.dqa[i] * sn, 0]])
    return mass, coriolis


def chain_gravity(chain, payload=0):
    """G_i = dV_i/d(theta_ai, theta_pi), V_i = -g . (m1 r_c1 + m2 r_c2 + payload P), typed by hand."""
    s = chain_symbols(chain)
    g = payload_symbols()["g"]
    i = chain - 1
    # d/dtheta of (cos, sin) is (-sin, cos): G = -(moment) g . (-sin, cos).
    def lever(angle):
        return -(-g[0] * sp.sin(angle) + g[1] * sp.cos(angle))
    return sp.Matrix([(s["m1"] * s["r1"] + (s["m2"] + payload) * s["l1"]) * lever(kin.qa[i]),
                      (s["m2"] * s["r2"] + payload * s["l2"]) * lever(kin.qp[i])])


@pytest.mark.parametrize("chain", [1, 2])
def test_chain_matrices_equal_eq6_without_payload(chain):
    no_payload = {payload_symbols()["m_payload"]: 0}
    mass_eq6, coriolis_eq6 = eq6_matrices(chain)
    derived = dyn.chain_dynamics(chain)
    assert sp.simplify(derived["mass"].subs(no_payload) - mass_eq6) == sp.zeros(2, 2)
    assert sp.simplify(derived["coriolis"].subs(no_payload) - coriolis_eq6) == sp.zeros(2, 2)


@pytest.mark.parametrize("chain", [1, 2])
def test_chain_equations_with_payload_and_gravity(chain):
    # The payload sits at the end of chain 1's distal link (dynamics.PAYLOAD_CHAIN): Eq. 6 with
    # alpha_1 + m_P l1_1^2, beta_1 + m_P l2_1^2, gamma_1 + m_P l1_1 l2_1; chain 2 as printed.
    assert dyn.PAYLOAD_CHAIN == 1
    i = chain - 1
    payload = payload_symbols()["m_payload"] if chain == dyn.PAYLOAD_CHAIN else 0
    mass, coriolis = eq6_matrices(chain, payload)
    gravity = chain_gravity(chain, payload)
    derived = dyn.chain_dynamics(chain)
    assert sp.simplify(derived["mass"] - mass) == sp.zeros(2, 2)
    assert sp.simplify(derived["coriolis"] - coriolis) == sp.zeros(2, 2)
    assert sp.simplify(derived["gravity"] - gravity) == sp.zeros(2, 1)
    # M_i theta'' + C_i theta' + G_i is the Euler-Lagrange left-hand side of LagrangesMethod.
    acc = sp.Matrix(derived["accelerations"])
    rates = sp.Matrix([kin.dqa[i], kin.dqp[i]])
    residual = mass * acc + coriolis * rates + gravity - derived["lagrange_rhs"]
    assert sp.simplify(residual) == sp.zeros(2, 1)


def test_reduced_velocity_terms_equal_ct_times_rate():
    mass_t, coriolis_t = dyn.reduced_dynamics()
    assert sp.expand(dyn.reduced_mass() - mass_t) == sp.zeros(2, 2)
    # With theta_p' = J theta_a' and gamma = dJ theta_a', both forms of C_t theta_a' agree.
    dqp = dyn.J * kin.dqa
    gamma = dyn.dJ * kin.dqa
    subs = dict(zip(kin.dqp, dqp))
    lhs = dyn.reduced_velocity_terms(dyn.J, gamma).subs(subs)
    rhs = (coriolis_t * kin.dqa).subs(subs)
    assert sp.expand(lhs - rhs) == sp.zeros(2, 1)
    assert sp.expand(dyn.reduced_gravity() - kin.psi(dyn.J).T * dyn.coupled_gravity()) == sp.zeros(2, 1)


def test_integrator_blocks_with_chain_1_constants_as_symbols_are_the_model():
    # The integrators' blocks take chain 1's gamma and the payload's share of alpha as inputs.
    values = dict(zip(dyn.coupling, dyn.payload_chain_constants()))
    assert sp.expand(values[dyn.coupling[0]] - dyn.chain_dynamics(1)["mass"][0, 1]
                     / sp.cos(kin.qa[0] - kin.qp[0])) == 0
    mass_t = dyn.reduced_mass(coupling_symbol=True)
    bias = dyn.reduced_bias_terms(coupling_symbol=True)
    assert sp.expand(mass_t.subs(values) - dyn.reduced_mass()) == sp.zeros(2, 2)
    assert sp.expand(bias.subs(values) - dyn.reduced_velocity_terms() - dyn.reduced_gravity()) == sp.zeros(2, 1)
    # No product l1_1 m2_1 r2_1 is left outside the symbol.
    s = chain_symbols(1)
    for entry in list(mass_t) + list(bias):
        assert sp.expand(entry).coeff(s["l1"] * s["m2"] * s["r2"]) == 0


def potential_energy(q, p, payload_chain=2):
    """V = -sum m_k g . r_k over the links and the payload, typed by hand."""
    g = np.array([p[INDEX["g_x"]], p[INDEX["g_y"]]])
    return -sum(mass * g @ position for mass, position, _ in body_points(q, p, payload_chain))


def mass_matrix_with_payload(q, p, payload_chain=2):
    """Eq. 7's M plus the payload's m J^T J (in the 4 coordinates)."""
    return mass_matrix_eq7(q, p) + payload_terms(q, np.zeros(4), p, payload_chain)[0]


def test_forward_dynamics_matches_lagrange_multipliers(paper):
    rng = np.random.default_rng(20261213)
    worst = 0.0
    for qa, qp, _ in random_configurations(paper, 1000, rng):
        dqa = rng.uniform(-3, 3, 2)
        tau = rng.uniform(-50, 50, 2)
        jac = np.asarray(fivebar.passive_jacobian(qa, paper))
        q, dq = np.concatenate([qa, qp]), np.concatenate([dqa, jac @ dqa])
        reference = lagrange_multiplier_accelerations(q, dq, tau, paper, 0.01)[:2]
        generated = np.asarray(fivebar.forward_dynamics(qa, dqa, tau, paper, 0.01)).ravel()
        worst = max(worst, np.linalg.norm(generated - reference) / np.linalg.norm(reference))
    assert worst < 1e-10


def test_passive_angles_and_jacobian_match_independent_geometry(paper):
    rng = np.random.default_rng(7)
    for qa, qp, xy in random_configurations(paper, 200, rng):
        qp_gen, xy_gen = (np.asarray(a).ravel() for a in fivebar.forward_kinematics(qa, paper))
        np.testing.assert_allclose(qp_gen, qp, atol=1e-12)
        np.testing.assert_allclose(xy_gen, xy, atol=1e-12)
        a = constraint_jacobian(np.concatenate([qa, qp]), paper)
        jac_reference = -np.linalg.solve(a[:, 2:], a[:, :2])
        np.testing.assert_allclose(np.asarray(fivebar.passive_jacobian(qa, paper)), jac_reference, atol=1e-12)
        np.testing.assert_allclose(np.asarray(fivebar.loop_closure(np.concatenate([qa, qp]), paper)).ravel(),
                                   0, atol=1e-14)


def test_psi_rate_is_the_time_derivative_of_psi(paper):
    qa, dqa = ca.SX.sym("qa", 2), ca.SX.sym("dqa", 2)
    psi = fivebar.psi(qa, paper)
    rate = ca.Function("rate", [qa, dqa], [ca.reshape(ca.jtimes(ca.vec(psi), qa, dqa), 4, 2)])
    rng = np.random.default_rng(3)
    for qa_value, _, _ in random_configurations(paper, 50, rng):
        dqa_value = rng.uniform(-2, 2, 2)
        np.testing.assert_allclose(np.asarray(fivebar.psi_rate(qa_value, dqa_value, paper)),
                                   np.asarray(rate(qa_value, dqa_value)), atol=1e-12)


def test_mt_rate_minus_twice_ct_is_skew_symmetric(paper):
    qa, dqa = ca.SX.sym("qa", 2), ca.SX.sym("dqa", 2)
    mass_t, coriolis_t = fivebar.reduced_dynamics(qa, dqa, paper)
    mass_rate = ca.reshape(ca.jtimes(ca.vec(mass_t), qa, dqa), 2, 2)
    n = ca.Function("n", [qa, dqa], [mass_rate - 2 * coriolis_t])
    rng = np.random.default_rng(11)
    for qa_value, _, _ in random_configurations(paper, 200, rng):
        value = np.asarray(n(qa_value, rng.uniform(-3, 3, 2)))
        assert np.abs(value + value.T).max() <= 1e-10 * max(1.0, np.abs(value).max())


def test_free_motion_conserves_kinetic_energy(frictionless):
    p = frictionless
    rng = np.random.default_rng(5)
    qa0, _, _ = random_configurations(p, 1, rng, margin=0.6)[0]
    dqa0 = rng.uniform(-0.3, 0.3, 2)
    x = ca.SX.sym("x", 4)
    ode = ca.vertcat(x[2:4], fivebar.forward_dynamics(x[0:2], x[2:4], ca.DM.zeros(2), p, 0.0))
    times = np.linspace(0, 1, 101)
    integrator = ca.integrator("free", "cvodes", {"x": x, "ode": ode}, 0.0, times[1:],
                               {"abstol": 1e-14, "reltol": 1e-13})
    trajectory = np.hstack([np.r_[qa0, dqa0][:, None], np.asarray(integrator(x0=np.r_[qa0, dqa0])["xf"])])

    def kinetic_energy(state):
        mass_t, _ = fivebar.reduced_dynamics(state[0:2], state[2:4], p)
        return 0.5 * state[2:4] @ np.asarray(mass_t) @ state[2:4]

    energies = np.array([kinetic_energy(s) for s in trajectory.T])
    assert np.abs(energies / energies[0] - 1).max() < 1e-8
    for state in trajectory.T:
        qp, _ = fivebar.forward_kinematics(state[0:2], p)
        h = np.asarray(fivebar.loop_closure(np.concatenate([state[0:2], np.asarray(qp).ravel()]), p))
        assert np.abs(h).max() < 1e-10
        assert np.asarray(fivebar.singularity_measures(state[0:2], p)).min() > 0.1


def test_inverse_then_forward_kinematics_along_the_preset_circle(paper):
    angles = np.linspace(0, 2 * np.pi, 721)
    points = np.column_stack([0.05 * np.cos(angles), 0.1 + 0.05 * np.sin(angles)])
    qa = np.asarray(fivebar.inverse_kinematics.map(len(points))(points.T, paper))
    xy = np.asarray(fivebar.forward_kinematics.map(len(points))(qa, paper)[1]).T
    assert np.abs(xy - points).max() < 1e-12


def test_preset_angles_at_the_centre(paper):
    qa = np.asarray(fivebar.inverse_kinematics([0.0, 0.1], paper)).ravel()
    qp, _ = fivebar.forward_kinematics(qa, paper)
    np.testing.assert_allclose(qa, [1.366831, 1.774761], atol=1e-6)
    np.testing.assert_allclose(np.asarray(qp).ravel(), [-0.605818, -2.535774], atol=1e-6)


def test_inverse_dynamics_inverts_forward_dynamics(paper):
    rng = np.random.default_rng(13)
    for qa, _, _ in random_configurations(paper, 50, rng):
        dqa, tau = rng.uniform(-2, 2, 2), rng.uniform(-40, 40, 2)
        ddqa = fivebar.forward_dynamics(qa, dqa, tau, paper, 0.01)
        np.testing.assert_allclose(np.asarray(fivebar.inverse_dynamics(qa, dqa, ddqa, paper, 0.01)).ravel(),
                                   tau, rtol=1e-11, atol=1e-10)


def test_pid_gains_place_the_poles():
    omega, xi = 70.0, 1.0
    k_p, k_d, k_i = np.asarray(fivebar.pid_gains(omega, xi)).ravel()
    assert (k_p, k_d, k_i) == (14700.0, 210.0, 343000.0)
    # e''' + k_D e'' + k_P e' + k_I e = 0 must be (s + w)(s^2 + 2 xi w s + w^2).
    expected = np.polymul([1, omega], [1, 2 * xi * omega, omega ** 2])
    np.testing.assert_allclose([1, k_d, k_p, k_i], expected, rtol=1e-15)
