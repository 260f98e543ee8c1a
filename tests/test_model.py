"""The symbolic model and its generated code against Eq. 6 and independent formulations.

The independent formulations here (Eq. 7 typed from the paper, the loop
closure's Jacobians by hand, and the multiplier formulation) carry the payload
and gravity as well; ``tests/test_payload_gravity.py`` uses them.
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


def mass_matrix_eq7(q, p):
    """The 4x4 M of Eq. 7, typed from the paper (numpy)."""
    m = np.zeros((4, 4))
    for i in range(2):
        c = i + 1
        l1, m1, m2 = p[INDEX[f"l1_{c}"]], p[INDEX[f"m1_{c}"]], p[INDEX[f"m2_{c}"]]
        r1, r2 = p[INDEX[f"r1_{c}"]], p[INDEX[f"r2_{c}"]]
        alpha = p[INDEX[f"I1_{c}"]] + m1 * r1 ** 2 + m2 * l1 ** 2
        beta = p[INDEX[f"I2_{c}"]] + m2 * r2 ** 2
        gamma = m2 * l1 * r2
        m[i, i], m[i + 2, i + 2] = alpha, beta
        m[i, i + 2] = m[i + 2, i] = gamma * np.cos(q[i] - q[i + 2])
    return m


def coriolis_eq7(q, dq, p):
    """The 4x4 C of Eq. 7, typed from the paper (numpy)."""
    cmat = np.zeros((4, 4))
    for i in range(2):
        c = i + 1
        gamma = p[INDEX[f"m2_{c}"]] * p[INDEX[f"l1_{c}"]] * p[INDEX[f"r2_{c}"]]
        s = np.sin(q[i] - q[i + 2])
        cmat[i, i + 2] = gamma * dq[i + 2] * s
        cmat[i + 2, i] = -gamma * dq[i] * s
    return cmat


def constraint_jacobian(q, p):
    """dh/dtheta (2x4) of Eq. 10, typed by hand."""
    l11, l12, l21, l22 = (p[INDEX[n]] for n in ("l1_1", "l1_2", "l2_1", "l2_2"))
    return np.array([[-l11 * np.sin(q[0]), l12 * np.sin(q[1]), -l21 * np.sin(q[2]), l22 * np.sin(q[3])],
                     [l11 * np.cos(q[0]), -l12 * np.cos(q[1]), l21 * np.cos(q[2]), -l22 * np.cos(q[3])]])


def constraint_bias(q, dq, p):
    """(d/dt dh/dtheta) theta', typed by hand."""
    lengths = np.array([p[INDEX[n]] for n in ("l1_1", "l1_2", "l2_1", "l2_2")])
    signs = np.array([1, -1, 1, -1])
    return np.array([-np.sum(signs * lengths * np.cos(q) * dq ** 2),
                     -np.sum(signs * lengths * np.sin(q) * dq ** 2)])


def unit(angle):
    return np.array([np.cos(angle), np.sin(angle)])


def unit_rate(angle):
    """d/dangle of unit(angle)."""
    return np.array([-np.sin(angle), np.cos(angle)])


def body_points(q, p, payload_chain):
    """(mass, position, 2x4 Jacobian of the position in theta) of every point mass, typed by hand.

    The links' centres of mass of both chains and the payload at P, computed
    along ``payload_chain`` (P is the same along either chain where h = 0).
    """
    points = []
    for i in range(2):
        c = i + 1
        a, th_a, th_p = np.array([p[INDEX[f"xa_{c}"]], 0.0]), q[i], q[i + 2]
        l1, l2, r1, r2 = (p[INDEX[f"{k}_{c}"]] for k in ("l1", "l2", "r1", "r2"))
        for mass, along_a, along_p in ((p[INDEX[f"m1_{c}"]], r1, 0.0), (p[INDEX[f"m2_{c}"]], l1, r2)):
            jac = np.zeros((2, 4))
            jac[:, i], jac[:, i + 2] = along_a * unit_rate(th_a), along_p * unit_rate(th_p)
            points.append((mass, a + along_a * unit(th_a) + along_p * unit(th_p), jac))
        if c == payload_chain:
            jac = np.zeros((2, 4))
            jac[:, i], jac[:, i + 2] = l1 * unit_rate(th_a), l2 * unit_rate(th_p)
            points.append((p[INDEX["m_payload"]], a + l1 * unit(th_a) + l2 * unit(th_p), jac))
    return points


def payload_terms(q, dq, p, payload_chain):
    """The payload's 4x4 mass matrix m J^T J and velocity force m J^T (dJ/dt theta') at P."""
    i = payload_chain - 1
    c = payload_chain
    l1, l2, m = p[INDEX[f"l1_{c}"]], p[INDEX[f"l2_{c}"]], p[INDEX["m_payload"]]
    jac = np.zeros((2, 4))
    jac[:, i], jac[:, i + 2] = l1 * unit_rate(q[i]), l2 * unit_rate(q[i + 2])
    centripetal = -l1 * unit(q[i]) * dq[i] ** 2 - l2 * unit(q[i + 2]) * dq[i + 2] ** 2
    return m * jac.T @ jac, m * jac.T @ centripetal


def gravity_forces(q, p, payload_chain):
    """Generalised gravity forces Q = sum J_k^T m_k g on theta (= -G), typed by hand."""
    g = np.array([p[INDEX["g_x"]], p[INDEX["g_y"]]])
    return sum(jac.T @ (mass * g) for mass, _, jac in body_points(q, p, payload_chain))


def potential_energy(q, p, payload_chain=2):
    """V = -sum m_k g . r_k over the links and the payload, typed by hand."""
    g = np.array([p[INDEX["g_x"]], p[INDEX["g_y"]]])
    return -sum(mass * g @ position for mass, position, _ in body_points(q, p, payload_chain))


def mass_matrix_with_payload(q, p, payload_chain=2):
    """Eq. 7's M plus the payload's m J^T J (in the 4 coordinates)."""
    return mass_matrix_eq7(q, p) + payload_terms(q, np.zeros(4), p, payload_chain)[0]


def lagrange_multiplier_accelerations(q, dq, tau, p, eps, payload_chain=2):
    """theta'' of the closed chain from 4 coordinates and 2 multipliers in one linear solve.

    Eq. 7's M and C, the payload as a point mass at the end of ``payload_chain``'s
    distal link (by default chain 2, the other chain than the derivation's) and
    gravity as generalised forces, all typed here.
    """
    payload_mass, payload_force = payload_terms(q, dq, p, payload_chain)
    m = mass_matrix_eq7(q, p) + payload_mass
    a = constraint_jacobian(q, p)
    v = np.array([p[INDEX["v1"]], p[INDEX["v2"]]])
    d = np.array([p[INDEX["d1"]], p[INDEX["d2"]]])
    friction = v * dq[:2] + d * (np.tanh(dq[:2] / eps) if eps > 0 else np.sign(dq[:2]))
    force = (np.concatenate([tau - friction, [0.0, 0.0]]) - coriolis_eq7(q, dq, p) @ dq - payload_force
             + gravity_forces(q, p, payload_chain))
    kkt = np.block([[m, a.T], [a, np.zeros((2, 2))]])
    solution = np.linalg.solve(kkt, np.concatenate([force, -constraint_bias(q, dq, p)]))
    return solution[:4]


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
