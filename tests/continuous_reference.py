"""An independent continuous-time reference of the closed loop, and the measurement of the fixed step's error.

What is independent of the project and what is shared:

- **Dynamics** (independent): Eq. 7's M and C of the two chains typed from the
  paper, the loop closure's Jacobian and its rate typed by hand, the payload as
  a point mass at the end of chain 2's distal link (the derivation puts it on
  chain 1's: both are P where the loop closes), gravity as generalised forces,
  and the closed chain solved with two Lagrange multipliers in one linear solve
  (`lagrange_multiplier_accelerations`).  The passive angles come from the
  independent geometry of ``tests/conftest.py`` (`elbow_circle_intersection`).
  Nothing of ``derive/`` or of ``generated/``'s dynamics is used;
  ``tests/test_model.py`` and ``tests/test_payload_gravity.py`` check this
  formulation against the generated one (they import it from here).
- **Controller** (independent): Eqs. 15-17 written here, tau = M^ w + h^ + f^
  with w = k_P e + k_D e' + k_I int e dt (+ theta_a^d'' with acceleration
  feed-forward), the gains k_P = (1 + 2 xi) omega_r^2, k_D = (1 + 2 xi) omega_r,
  k_I = omega_r^3 computed here from the scenario's omega_r and xi, M^ and
  h^ = C_t^ theta_a' + G_t^ the reduced model of the same multiplier formulation
  at the MODEL parameters (`reduced_terms`), and the friction compensation
  f^ = v^ theta_a' + d^ tanh(theta_a' / eps).  The other kinds (feed-forward
  computed torque, joint PID, Slotine-Li passivity, sliding mode) and the
  compensation switches are written here from their equations too
  (`law_torque`); the passivity laws' Christoffel matrix of M^(theta_a) is
  formed from complex-step derivatives of the independent M_t along the
  chain's tangents (`christoffel_matrix`), exact to rounding.  The plant runs
  on ITS parameters (payload and gravity included).
- **Integration** (independent): ``scipy.integrate.solve_ivp`` with an implicit
  method (Radau by default), rtol 1e-10 and a tight atol, the state
  (theta_a, theta_a', int e dt) reported at the output instants through
  ``t_eval``; the run is cut at the trajectory's knots (the end of a line's
  motion, a via point's time), where the reference's higher derivatives jump.
- **Reference** (shared): the joint references theta_a^d(t) and their two time
  derivatives are the project's, ``uncertainty.model.trajectory.reference_function``
  (the CasADi inverse kinematics of the model geometry, differentiated
  automatically), evaluated at any t the integrator asks for.  A run starts on
  it as the project's does: theta_a(0) = theta_a^d(0), theta_a'(0) = theta_a^d'(0),
  integral 0.

Accuracy (measured): Radau at rtol 1e-10 is within 1.1e-10 of the peak |e| of
Radau at 1e-11 on the paper circle (0.3 s, plant v1 105, v2 95, d1 52.5,
d2 47.5), BDF at 1e-10 within 9e-9 (for 4.5 times fewer right-hand sides); on
the vertical example, whose error is twenty times smaller, Radau at 1e-10 is
within 1.9e-8 of its peak (3e-12 rad).  The project's RK4 converges to it at
its fourth order: its error falls 15-16-fold per halved step (0.1 to 0.05 ms
on the circle's first 0.3 s, 0.05 to 0.025 ms on every full run of `runs`
whose plant's friction differs from the model's).

``python -m tests.continuous_reference`` prints the table of the fixed step's
error (`measure`): per run the peak |e|, the error of the project's RK4 at 1 ms
and at the fine steps against this reference, as fractions of the peak |e|,
and the reference's CPU time.
"""

import cmath
import dataclasses
import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from tests.conftest import elbow_circle_intersection
from uncertainty.model.parameters import INDEX

#: Relative tolerance of the reference's integration.
RTOL = 1e-10
#: Absolute tolerances of (qa1, qa2, dqa1, dqa2, ie1, ie2): rad, rad/s, rad s.  The integral's is smaller
#: since it enters the acceleration through k_I = omega_r^3 (343000 1/s^3 in the preset).
ATOL = (1e-12, 1e-12, 1e-12, 1e-12, 1e-14, 1e-14)
#: Where the payload sits in the independent formulation (the derivation's chain is 1).
PAYLOAD_CHAIN = 2
#: The link lengths in the order of the loop closure's Jacobian.
LENGTHS = ("l1_1", "l1_2", "l2_1", "l2_2")


# --- The independent dynamics (Eq. 7, the loop closure, the payload, gravity, multipliers) ---------------------

def _cos(angle):
    """cos of a scalar: ``math.cos`` for a real one (the results as ever), ``cmath.cos`` for the complex step."""
    return cmath.cos(angle) if isinstance(angle, complex) else math.cos(angle)


def _sin(angle):
    """sin of a scalar: ``math.sin`` for a real one, ``cmath.sin`` for the complex step."""
    return cmath.sin(angle) if isinstance(angle, complex) else math.sin(angle)


def _dtype(*arrays):
    """complex when any of ``arrays`` is (a complex-step evaluation), else float."""
    return complex if any(np.iscomplexobj(a) for a in arrays) else float


def mass_matrix_eq7(q, p):
    """The 4x4 M of Eq. 7, typed from the paper (numpy).

    Parameters
    ----------
    q : numpy.ndarray (4,)
        (theta_a1, theta_a2, theta_p1, theta_p2), rad.
    p : numpy.ndarray
        Parameter vector (order of ``PARAMETERS``).

    Returns
    -------
    numpy.ndarray (4, 4)
    """
    m = np.zeros((4, 4), dtype=_dtype(q))
    for i in range(2):
        c = i + 1
        l1, m1, m2 = p[INDEX[f"l1_{c}"]], p[INDEX[f"m1_{c}"]], p[INDEX[f"m2_{c}"]]
        r1, r2 = p[INDEX[f"r1_{c}"]], p[INDEX[f"r2_{c}"]]
        alpha = p[INDEX[f"I1_{c}"]] + m1 * r1 ** 2 + m2 * l1 ** 2
        beta = p[INDEX[f"I2_{c}"]] + m2 * r2 ** 2
        gamma = m2 * l1 * r2
        m[i, i], m[i + 2, i + 2] = alpha, beta
        m[i, i + 2] = m[i + 2, i] = gamma * _cos(q[i] - q[i + 2])
    return m


def coriolis_eq7(q, dq, p):
    """The 4x4 C of Eq. 7, typed from the paper (numpy).

    Parameters
    ----------
    q, dq : numpy.ndarray (4,)
        Joint angles (rad) and rates (rad/s) in the order of Eq. 7.
    p : numpy.ndarray
        Parameter vector.

    Returns
    -------
    numpy.ndarray (4, 4)
    """
    cmat = np.zeros((4, 4))
    for i in range(2):
        c = i + 1
        gamma = p[INDEX[f"m2_{c}"]] * p[INDEX[f"l1_{c}"]] * p[INDEX[f"r2_{c}"]]
        s = math.sin(q[i] - q[i + 2])
        cmat[i, i + 2] = gamma * dq[i + 2] * s
        cmat[i + 2, i] = -gamma * dq[i] * s
    return cmat


def constraint_jacobian(q, p):
    """dh/dtheta (2x4) of Eq. 10, typed by hand.

    Parameters
    ----------
    q : numpy.ndarray (4,)
    p : numpy.ndarray

    Returns
    -------
    numpy.ndarray (2, 4)
    """
    l11, l12, l21, l22 = (p[INDEX[n]] for n in LENGTHS)
    s0, s1, s2, s3 = (_sin(angle) for angle in q)
    c0, c1, c2, c3 = (_cos(angle) for angle in q)
    return np.array([[-l11 * s0, l12 * s1, -l21 * s2, l22 * s3],
                     [l11 * c0, -l12 * c1, l21 * c2, -l22 * c3]])


def constraint_bias(q, dq, p):
    """(d/dt dh/dtheta) theta', typed by hand.

    Parameters
    ----------
    q, dq : numpy.ndarray (4,)
    p : numpy.ndarray

    Returns
    -------
    numpy.ndarray (2,)
    """
    # Signed lengths along the loop: chain 1 forward (+), chain 2 back (-), as in h.
    signed = [sign * p[INDEX[n]] * rate ** 2 for sign, n, rate in zip((1, -1, 1, -1), LENGTHS, dq)]
    return np.array([-sum(w * math.cos(angle) for w, angle in zip(signed, q)),
                     -sum(w * math.sin(angle) for w, angle in zip(signed, q))])


def unit(angle):
    """(cos, sin) of the scalar ``angle`` (real, or complex for the complex step)."""
    return np.array([_cos(angle), _sin(angle)])


def unit_rate(angle):
    """d/dangle of unit(angle) (scalar ``angle``, real or complex)."""
    return np.array([-_sin(angle), _cos(angle)])


def body_points(q, p, payload_chain):
    """(mass, position, 2x4 Jacobian of the position in theta) of every point mass, typed by hand.

    The links' centres of mass of both chains and the payload at P, computed
    along ``payload_chain`` (P is the same along either chain where h = 0).

    Parameters
    ----------
    q : numpy.ndarray (4,)
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    list of (float, numpy.ndarray (2,), numpy.ndarray (2, 4))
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
    """The payload's 4x4 mass matrix m J^T J and velocity force m J^T (dJ/dt theta') at P.

    Parameters
    ----------
    q, dq : numpy.ndarray (4,)
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    (numpy.ndarray (4, 4), numpy.ndarray (4,))
    """
    i = payload_chain - 1
    c = payload_chain
    l1, l2, m = p[INDEX[f"l1_{c}"]], p[INDEX[f"l2_{c}"]], p[INDEX["m_payload"]]
    if m == 0:
        return np.zeros((4, 4)), np.zeros(4)
    jac = np.zeros((2, 4), dtype=_dtype(q))
    jac[:, i], jac[:, i + 2] = l1 * unit_rate(q[i]), l2 * unit_rate(q[i + 2])
    centripetal = -l1 * unit(q[i]) * dq[i] ** 2 - l2 * unit(q[i + 2]) * dq[i + 2] ** 2
    return m * jac.T @ jac, m * jac.T @ centripetal


def gravity_forces(q, p, payload_chain):
    """Generalised gravity forces Q = sum J_k^T m_k g on theta (= -G), typed by hand.

    Parameters
    ----------
    q : numpy.ndarray (4,)
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (4,)
    """
    g = np.array([p[INDEX["g_x"]], p[INDEX["g_y"]]])
    if not g.any():
        return np.zeros(4)
    return sum(jac.T @ (mass * g) for mass, _, jac in body_points(q, p, payload_chain))


def active_friction(dqa, p, eps):
    """f_a = v theta_a' + d tanh(theta_a' / eps) (Eq. 8 smoothed; the exact sign for eps = 0).

    Parameters
    ----------
    dqa : numpy.ndarray (2,)
        Active joint rates (rad/s).
    p : numpy.ndarray
        Parameter vector whose ``v1 v2 d1 d2`` are used.
    eps : float
        Coulomb smoothing (rad/s).

    Returns
    -------
    numpy.ndarray (2,)
    """
    v = np.array([p[INDEX["v1"]], p[INDEX["v2"]]])
    d = np.array([p[INDEX["d1"]], p[INDEX["d2"]]])
    return v * dqa + d * (np.tanh(dqa / eps) if eps > 0 else np.sign(dqa))


def lagrange_multiplier_accelerations(q, dq, tau, p, eps, payload_chain=PAYLOAD_CHAIN):
    """theta'' of the closed chain from 4 coordinates and 2 multipliers in one linear solve.

    Eq. 7's M and C, the payload as a point mass at the end of ``payload_chain``'s
    distal link (by default chain 2, the other chain than the derivation's) and
    gravity as generalised forces, all typed here.

    Parameters
    ----------
    q, dq : numpy.ndarray (4,)
        A consistent state of the closed chain (h(q) = 0, dh/dtheta dq = 0).
    tau : numpy.ndarray (2,)
        Active torques (N m).
    p : numpy.ndarray
        Parameter vector (its friction is the active joints').
    eps : float
        Coulomb smoothing (rad/s).
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (4,)
        theta'' in the order of q.
    """
    payload_mass, payload_force = payload_terms(q, dq, p, payload_chain)
    m = mass_matrix_eq7(q, p) + payload_mass
    a = constraint_jacobian(q, p)
    friction = active_friction(dq[:2], p, eps)
    force = (np.concatenate([tau - friction, [0.0, 0.0]]) - coriolis_eq7(q, dq, p) @ dq - payload_force
             + gravity_forces(q, p, payload_chain))
    kkt = np.zeros((6, 6))
    kkt[:4, :4], kkt[:4, 4:], kkt[4:, :4] = m, a.T, a
    solution = np.linalg.solve(kkt, np.concatenate([force, -constraint_bias(q, dq, p)]))
    return solution[:4]


def reduced_terms(q, dq, p, payload_chain=PAYLOAD_CHAIN):
    """M_t and h_t = C_t theta_a' + G_t of the active joints, by the same multipliers as the accelerations.

    The torques that give the active accelerations ``ddqa`` without friction
    solve, with the passive accelerations and the two multipliers, the
    equations of `lagrange_multiplier_accelerations` (one 6x6 system); they are
    affine in ``ddqa``: tau = M_t ddqa + h_t.  Columns for ddqa = 0, e_1, e_2
    give h_t and M_t.

    Parameters
    ----------
    q, dq : numpy.ndarray (4,)
        A consistent state of the closed chain.
    p : numpy.ndarray
        Parameter vector (friction not read).
    payload_chain : {1, 2}

    Returns
    -------
    (numpy.ndarray (2, 2), numpy.ndarray (2,))
    """
    payload_mass, payload_force = payload_terms(q, dq, p, payload_chain)
    m = mass_matrix_eq7(q, p) + payload_mass
    a = constraint_jacobian(q, p)
    force = -coriolis_eq7(q, dq, p) @ dq - payload_force + gravity_forces(q, p, payload_chain)
    # Unknowns (ddqp, lambda, tau): M[:, 2:] ddqp + A^T lambda - [I; 0] tau = force - M[:, :2] ddqa,
    #                               A[:, 2:] ddqp = -bias - A[:, :2] ddqa.
    system = np.zeros((6, 6))
    system[:4, 0:2], system[:4, 2:4], system[4:, 0:2] = m[:, 2:], a.T, a[:, 2:]
    system[0, 4] = system[1, 5] = -1.0
    ddqa = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # columns: 0, e_1, e_2
    rhs = np.vstack([force[:, None] - m[:, :2] @ ddqa, -constraint_bias(q, dq, p)[:, None] - a[:, :2] @ ddqa])
    tau = np.linalg.solve(system, rhs)[4:6]
    bias = tau[:, 0]
    return tau[:, 1:] - bias[:, None], bias


def closed_chain_state(qa, dqa, p):
    """The joint angles and rates of the closed chain (qa, qp), (dqa, dqp) and P, by independent geometry.

    Parameters
    ----------
    qa, dqa : numpy.ndarray (2,)
    p : numpy.ndarray

    Returns
    -------
    (numpy.ndarray (4,), numpy.ndarray (4,), numpy.ndarray (2,))
    """
    l11, l12, l21, l22 = (p[INDEX[n]] for n in LENGTHS)
    b1 = np.array([p[INDEX["xa_1"]], 0.0]) + l11 * unit(qa[0])
    b2 = np.array([p[INDEX["xa_2"]], 0.0]) + l12 * unit(qa[1])
    xy = elbow_circle_intersection(b1, b2, l21, l22)
    q = np.array([qa[0], qa[1], math.atan2(xy[1] - b1[1], xy[0] - b1[0]), math.atan2(xy[1] - b2[1], xy[0] - b2[0])])
    a = constraint_jacobian(q, p)
    (h11, h12), (h21, h22) = a[:, 2:]
    rhs = a[:, :2] @ dqa
    dqp = -np.array([h22 * rhs[0] - h12 * rhs[1], h11 * rhs[1] - h21 * rhs[0]]) / (h11 * h22 - h12 * h21)
    return q, np.concatenate([dqa, dqp]), xy


def reduced_mass(q, p, payload_chain=PAYLOAD_CHAIN):
    """M_t of the active joints at any q, real or complex (the complex step of `mass_derivatives`).

    The mass part of `reduced_terms`' elimination (the same 6x6 system with no
    velocity or gravity force): tau = M_t ddqa when the multipliers hold the
    chain closed.  Defined off the closed chain too, where the system is
    regular; along the chain it is M^(theta_a).

    Parameters
    ----------
    q : numpy.ndarray (4,), float or complex
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (2, 2), of q's type
    """
    payload_mass, _ = payload_terms(q, np.zeros(4), p, payload_chain)
    m = mass_matrix_eq7(q, p) + payload_mass
    a = constraint_jacobian(q, p)
    system = np.zeros((6, 6), dtype=_dtype(q))
    system[:4, 0:2], system[:4, 2:4], system[4:, 0:2] = m[:, 2:], a.T, a[:, 2:]
    system[0, 4] = system[1, 5] = -1.0
    return np.linalg.solve(system, np.vstack([-m[:, :2], -a[:, :2]]))[4:6]


def chain_tangents(q, p):
    """Psi = d(theta_a, theta_p)/d theta_a (4x2) along the closed chain: [I; -(dh/dtheta_p)^-1 dh/dtheta_a].

    Parameters
    ----------
    q : numpy.ndarray (4,)
        A consistent configuration.
    p : numpy.ndarray

    Returns
    -------
    numpy.ndarray (4, 2)
    """
    a = constraint_jacobian(q, p)
    return np.vstack([np.eye(2), -np.linalg.solve(a[:, 2:], a[:, :2])])


#: The complex step (rad): its truncation error is of order step^2, with no cancellation.
COMPLEX_STEP = 1e-20


def mass_derivative(q, direction, p, payload_chain=PAYLOAD_CHAIN):
    """The derivative of M_t(q) along ``direction`` (4,) by the complex step Im M_t(q + i h d) / h.

    Along a tangent of the closed chain (a column of `chain_tangents`, or
    theta' itself) it is the derivative of M^(theta_a) through the chain.

    Parameters
    ----------
    q, direction : numpy.ndarray (4,)
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (2, 2)
    """
    return np.imag(reduced_mass(q + 1j * COMPLEX_STEP * np.asarray(direction, dtype=float), p,
                                payload_chain)) / COMPLEX_STEP


def mass_rate(qa, dqa, p, payload_chain=PAYLOAD_CHAIN):
    """dM^/dt at (theta_a, theta_a'): one complex step along the chain's rate theta' (not through Gamma).

    Parameters
    ----------
    qa, dqa : numpy.ndarray (2,)
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (2, 2)
    """
    q, dq, _ = closed_chain_state(qa, dqa, p)
    return mass_derivative(q, dq, p, payload_chain)


def christoffel_matrix(qa, dqa, p, payload_chain=PAYLOAD_CHAIN):
    """C^_ij = sum_k Gamma_ijk theta'_k, Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2, of M^(theta_a).

    q are the two active angles; dM/dq_k is the complex-step derivative of M_t
    along the chain's tangent of theta_a,k.

    Parameters
    ----------
    qa, dqa : numpy.ndarray (2,)
    p : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (2, 2)
    """
    q, _, _ = closed_chain_state(qa, dqa, p)
    tangents = chain_tangents(q, p)
    dm = [mass_derivative(q, tangents[:, k], p, payload_chain) for k in range(2)]  # dm[k][i, j] = dM_ij/dq_k
    c = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            c[i, j] = sum((dm[k][i, j] + dm[j][i, k] - dm[i][j, k]) * dqa[k] for k in range(2)) / 2
    return c


# --- The closed loop ----------------------------------------------------------------------------------------------

def pid_gains(omega_r, xi):
    """(k_P, k_D, k_I) = ((1 + 2 xi) omega_r^2, (1 + 2 xi) omega_r, omega_r^3) (Sec. II-D, docs/model.md)."""
    return (1 + 2 * xi) * omega_r ** 2, (1 + 2 * xi) * omega_r, omega_r ** 3


#: The controller kinds of the reference, computed torque (Eqs. 15-17) first.
KINDS = ("computed_torque", "feedforward", "pid", "passivity", "sliding_mode")


def law_parts(law):
    """(kind, friction compensation, gravity compensation) of a law's name: "pid-nofriction-nogravity".

    Parameters
    ----------
    law : str
        A kind of ``KINDS``, then "-nofriction", then "-nogravity" (pid only).

    Returns
    -------
    (str, bool, bool)
    """
    kind, *dropped = law.split("-")
    friction, gravity = "nofriction" not in dropped, "nogravity" not in dropped
    expected = kind + ("" if friction else "-nofriction") + ("" if gravity else "-nogravity")
    if kind not in KINDS or expected != law or (not gravity and kind != "pid"):
        raise ValueError(f"not a control law: {law!r}")
    return kind, friction, gravity


def controller_law(controller):
    """The law's name of a ``ControllerSettings`` (its kind and the compensations it drops)."""
    kind = getattr(controller, "kind", "computed_torque")
    friction = getattr(controller, "friction_compensation", True)
    gravity = getattr(controller, "gravity_compensation", True)
    return kind + ("" if friction else "-nofriction") + ("" if gravity else "-nogravity")


def model_inertia(qd, model, payload_chain=PAYLOAD_CHAIN):
    """diag M^(theta_d) (2,): the joint PID's D at the first reference point, by the independent M^."""
    q, dq, _ = closed_chain_state(np.asarray(qd, dtype=float), np.zeros(2), model)
    return np.diag(reduced_terms(q, dq, model, payload_chain)[0]).copy()


def controller_settings(controller, coulomb_smoothing, qd_start, model, payload_chain=PAYLOAD_CHAIN):
    """The settings every law reads, by name, from a ``ControllerSettings`` (computed here).

    Parameters
    ----------
    controller : uncertainty.model.settings.ControllerSettings
    coulomb_smoothing : float
        eps (rad/s).
    qd_start : numpy.ndarray (2,)
        theta_d(0), where the PID's D = diag M^ is taken.
    model : numpy.ndarray
    payload_chain : {1, 2}

    Returns
    -------
    dict
        k_p, k_d, k_i (`pid_gains`), feedforward (1.0 or 0.0), coulomb_smoothing, lambda = omega_r,
        k_damping = 2 xi omega_r, k_s1, k_s2, phi, D1, D2.
    """
    omega_r, xi = controller.omega_r, controller.xi
    k_p, k_d, k_i = pid_gains(omega_r, xi)
    gain = getattr(controller, "switching_gain", (10.0, 10.0))
    k_s = tuple(gain) if isinstance(gain, (tuple, list)) else (gain, gain)
    inertia = model_inertia(qd_start, model, payload_chain)
    return {"k_p": k_p, "k_d": k_d, "k_i": k_i,
            "feedforward": float(getattr(controller, "acceleration_feedforward", False)),
            "coulomb_smoothing": float(coulomb_smoothing), "lambda": float(omega_r),
            "k_damping": 2 * xi * omega_r, "k_s1": float(k_s[0]), "k_s2": float(k_s[1]),
            "phi": float(getattr(controller, "boundary_layer", 0.5)), "D1": inertia[0], "D2": inertia[1]}


def model_gravity(q, p, payload_chain=PAYLOAD_CHAIN):
    """G^ of the active joints at a consistent q: `reduced_terms`' h_t at rest."""
    return reduced_terms(q, np.zeros(4), p, payload_chain)[1]


def law_torque(law, x, reference, model, settings, payload_chain=PAYLOAD_CHAIN):
    """The torque of a control law, written from its equations (docs/controllers.md) at the model's parameters.

    With e = theta_d - theta_a, e' its rate, z = int e dt, M^, h^ = C_t^ theta_a' + G^ and
    f^(v) = v^ v + d^ tanh(v / eps) the model's (`reduced_terms`, `active_friction`):

    - computed_torque: M^(theta) w + h^(theta, theta') + f^(theta'), w = [theta_d''] + K_P e + K_D e' + K_I z;
    - feedforward: M^(theta_d) (theta_d'' + K_P e + K_D e' + K_I z) + h^(theta_d, theta_d') + f^(theta_d');
    - pid: D (K_P e + K_D e' + K_I z) + G^(theta) + f^(theta'), D = diag(D1, D2);
    - passivity: M^ theta_r'' + C^ theta_r' + G^ + f^(theta') + K M^ s, theta_r' = theta_d' + lambda e,
      theta_r'' = theta_d'' + lambda e', s = e' + lambda e, C^ the Christoffel matrix (`christoffel_matrix`);
    - sliding_mode: passivity + k_s,i sat(s_i / phi), sat the clip to [-1, 1].

    "-nofriction" drops f^, "-nogravity" (pid) G^.

    Parameters
    ----------
    law : str
        A law's name (`law_parts`).
    x : numpy.ndarray (6,)
        (qa, dqa, ie).
    reference : tuple of numpy.ndarray or numpy.ndarray (6,)
        (qd, dqd, ddqd).
    model : numpy.ndarray
        The model's parameters (payload and gravity included).
    settings : mapping
        By name: k_p, k_d, k_i, feedforward, coulomb_smoothing, lambda, k_damping, k_s1, k_s2, phi, D1, D2
        (a law reads its own).
    payload_chain : {1, 2}

    Returns
    -------
    numpy.ndarray (2,)
    """
    kind, friction_compensation, gravity_compensation = law_parts(law)
    x = np.asarray(x, dtype=float)
    qa, dqa, ie = x[0:2], x[2:4], x[4:6]
    if isinstance(reference, tuple):
        qd, dqd, ddqd = reference
    else:
        reference = np.asarray(reference, dtype=float)
        qd, dqd, ddqd = reference[0:2], reference[2:4], reference[4:6]
    k_p, k_d, k_i = settings["k_p"], settings["k_d"], settings["k_i"]
    eps = settings["coulomb_smoothing"]
    e, de = qd - qa, dqd - dqa
    if kind == "computed_torque":
        w = k_p * e + k_d * de + k_i * ie + (ddqd if settings["feedforward"] else 0.0)
        q, dq, _ = closed_chain_state(qa, dqa, model)
        mass_t, bias = reduced_terms(q, dq, model, payload_chain)
        tau = mass_t @ w + bias
        friction_rate = dqa
    elif kind == "feedforward":
        q, dq, _ = closed_chain_state(qd, dqd, model)
        mass_t, bias = reduced_terms(q, dq, model, payload_chain)
        tau = mass_t @ (ddqd + k_p * e + k_d * de + k_i * ie) + bias
        friction_rate = dqd
    elif kind == "pid":
        tau = np.array([settings["D1"], settings["D2"]]) * (k_p * e + k_d * de + k_i * ie)
        if gravity_compensation:
            q, _, _ = closed_chain_state(qa, dqa, model)
            tau = tau + model_gravity(q, model, payload_chain)
        friction_rate = dqa
    else:  # passivity, sliding_mode
        lam, k_damping = settings["lambda"], settings["k_damping"]
        dqr, ddqr, s = dqd + lam * e, ddqd + lam * de, de + lam * e
        q, dq, _ = closed_chain_state(qa, dqa, model)
        mass_t, _ = reduced_terms(q, dq, model, payload_chain)
        coriolis = christoffel_matrix(qa, dqa, model, payload_chain)
        tau = mass_t @ ddqr + coriolis @ dqr + model_gravity(q, model, payload_chain) + k_damping * (mass_t @ s)
        if kind == "sliding_mode":
            tau = tau + np.array([settings["k_s1"], settings["k_s2"]]) * np.clip(s / settings["phi"], -1.0, 1.0)
        friction_rate = dqa
    if friction_compensation:
        tau = tau + active_friction(friction_rate, model, eps)
    return tau


def closed_loop_derivative(law, x, reference, plant, model, settings, payload_chain=PAYLOAD_CHAIN, torque=None):
    """dx/dt of (qa, dqa, ie): the plant's multiplier dynamics under `law_torque` at the model.

    Parameters
    ----------
    law, x, reference, model, settings, payload_chain
        As for `law_torque`.
    plant : numpy.ndarray
        The plant's parameters; its friction uses the settings' coulomb_smoothing.
    torque : numpy.ndarray (2,), optional
        `law_torque` at these arguments, when already evaluated.

    Returns
    -------
    numpy.ndarray (6,)
        (dqa, ddqa, qd - qa).
    """
    x = np.asarray(x, dtype=float)
    qa, dqa = x[0:2], x[2:4]
    qd = reference[0] if isinstance(reference, tuple) else np.asarray(reference, dtype=float)[0:2]
    tau = law_torque(law, x, reference, model, settings, payload_chain) if torque is None else torque
    q, dq, _ = closed_chain_state(qa, dqa, plant)
    ddq = lagrange_multiplier_accelerations(q, dq, tau, plant, settings["coulomb_smoothing"], payload_chain)
    return np.concatenate([dqa, ddq[:2], qd - qa])


def breakpoints(trajectory, duration):
    """Instants in (0, duration) where the reference's higher derivatives may jump.

    The knots of a via-point path or of samples, the end of the motion, the
    ends of a trapezoidal line's blends; none for the circle.

    Parameters
    ----------
    trajectory : uncertainty.model.trajectory.Trajectory
    duration : float

    Returns
    -------
    list of float
    """
    knots = set()
    for name in ("times", "t"):
        values = getattr(trajectory, name, None)
        if isinstance(values, tuple):
            knots.update(float(v) for v in values)
    motion_time = getattr(trajectory, "motion_time", None)
    if motion_time is not None:
        knots.add(float(motion_time))
        blend_time = getattr(trajectory, "blend_time", None)
        if blend_time is not None:
            knots.update((float(blend_time), float(motion_time - blend_time)))
    return sorted(k for k in knots if 0 < k < duration)


class ContinuousClosedLoop:
    """The closed loop of a scenario with a plant, in continuous time, written independently of the project.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
        Its robot is the controller's model; its trajectory, controller (any
        kind, `law_torque`) and Coulomb smoothing are used.
    plant : array_like (n_parameters,)
        The plant's parameters (payload and gravity included).
    payload_chain : {1, 2}
        Where the independent formulation carries the payload.
    """

    def __init__(self, scenario, plant, payload_chain=PAYLOAD_CHAIN):
        from uncertainty.model.trajectory import reference_function
        self.scenario = scenario
        self.model = np.array(scenario.robot, dtype=float)
        self.plant = np.array(plant, dtype=float)
        self.payload_chain = payload_chain
        self.eps = float(scenario.simulation.coulomb_smoothing)
        self.gains = pid_gains(scenario.controller.omega_r, scenario.controller.xi)
        self.feedforward = bool(getattr(scenario.controller, "acceleration_feedforward", False))
        self._reference = reference_function(scenario.trajectory, self.model)
        #: The control law's name (`law_parts`) and its settings by name (`controller_settings`).
        self.law = controller_law(scenario.controller)
        law_parts(self.law)
        self.settings = controller_settings(scenario.controller, self.eps, self.reference(0.0)[0], self.model,
                                            payload_chain)
        #: Number of right-hand side evaluations so far.
        self.n_evaluations = 0

    def reference(self, t):
        """(qd, dqd, ddqd) at t (the project's reference function: the shared part)."""
        r = np.asarray(self._reference(t)[0], dtype=float).ravel()
        return r[0:2], r[2:4], r[4:6]

    def initial_state(self):
        """(qa, dqa, ie) at t = 0: on the reference, integral 0."""
        qd, dqd, _ = self.reference(0.0)
        return np.concatenate([qd, dqd, np.zeros(2)])

    def control_torque(self, t, x, reference=None):
        """The controller's torque (`law_torque`): for computed torque tau = M^ w + h^ + f^ (Eqs. 15-17).

        Parameters
        ----------
        t : float
        x : numpy.ndarray (6,)
            (qa, dqa, ie).
        reference : tuple of numpy.ndarray, optional
            (qd, dqd, ddqd) at t, when already evaluated.

        Returns
        -------
        numpy.ndarray (2,)
        """
        reference = self.reference(t) if reference is None else reference
        return law_torque(self.law, x, reference, self.model, self.settings, self.payload_chain)

    def derivative(self, t, x):
        """dx/dt of (qa, dqa, ie): the plant's multiplier dynamics under the controller's torque."""
        self.n_evaluations += 1
        return closed_loop_derivative(self.law, x, self.reference(t), self.plant, self.model, self.settings,
                                      self.payload_chain)

    def outputs(self, t, x):
        """(e, P of the plant, tau) at one instant."""
        qd, _, _ = self.reference(t)
        _, _, xy = closed_chain_state(x[0:2], x[2:4], self.plant)
        return qd - x[0:2], xy, self.control_torque(t, x)


@dataclasses.dataclass(frozen=True)
class ReferenceRun:
    """A run of the continuous reference; arrays have one row per output instant.

    Attributes
    ----------
    t : (n,) time (s); e : (n, 2) e = qd - qa (rad); xy : (n, 2) P of the plant (m);
    tau : (n, 2) the controller's torques (N m); x : (n, 6) the state (qa, dqa, ie);
    cpu_s : CPU time of the integration (s); n_evaluations : right-hand sides evaluated;
    method, rtol : of ``solve_ivp``.
    """

    t: np.ndarray
    e: np.ndarray
    xy: np.ndarray
    tau: np.ndarray
    x: np.ndarray
    cpu_s: float
    n_evaluations: int
    method: str
    rtol: float


def reference_run(scenario, plant, t_eval=None, method="Radau", rtol=RTOL, atol=ATOL):
    """Integrate the independent closed loop with ``scipy.integrate.solve_ivp``.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
        The model (its robot), trajectory, controller and Coulomb smoothing.
    plant : array_like (n_parameters,)
        The plant's parameters.
    t_eval : array_like, optional
        Output instants, increasing, within [0, duration]; default the
        scenario's k dt, k = 0..n.
    method : str
        A ``solve_ivp`` method: "Radau" or "BDF" (implicit), "LSODA".
    rtol : float
    atol : float or sequence of 6 floats

    Returns
    -------
    ReferenceRun
    """
    loop = ContinuousClosedLoop(scenario, plant)
    t_eval = np.asarray(scenario.simulation.times if t_eval is None else t_eval, dtype=float)
    duration = float(t_eval[-1])
    edges = [0.0, *breakpoints(scenario.trajectory, duration), duration]
    x = loop.initial_state()
    states = np.empty((len(t_eval), 6))
    if t_eval[0] == 0.0:
        states[0] = x
    start = time.process_time()
    for a, b in zip(edges[:-1], edges[1:]):
        inside = np.flatnonzero((t_eval > a) & (t_eval <= b))
        points = t_eval[inside]
        if not len(points) or points[-1] != b:
            points = np.append(points, b)
        solution = solve_ivp(loop.derivative, (a, b), x, method=method, t_eval=points, rtol=rtol,
                             atol=np.asarray(atol, dtype=float))
        if solution.status != 0:
            raise RuntimeError(f"solve_ivp ({method}) failed on [{a}, {b}] s: {solution.message}")
        states[inside] = solution.y[:, :len(inside)].T
        x = solution.y[:, -1]
    cpu_s = time.process_time() - start
    outputs = [loop.outputs(t, s) for t, s in zip(t_eval, states)]
    e, xy, tau = (np.array([o[k] for o in outputs]) for k in range(3))
    return ReferenceRun(t_eval, e, xy, tau, states, cpu_s, loop.n_evaluations, method, rtol)


# --- The measurement ----------------------------------------------------------------------------------------------

def with_step(scenario, dt, duration=None):
    """The scenario with ``[trajectory] dt`` (and optionally the duration) changed.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
    dt : float
        The project's RK4 step and output interval (s): one step per interval (``substeps = 1``).
    duration : float, optional

    Returns
    -------
    uncertainty.model.scenario.Scenario
    """
    settings = {"dt": dt, "substeps": 1} if duration is None else {"dt": dt, "duration": duration, "substeps": 1}
    return dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, **settings))


def project_errors(scenario, plant, steps, duration=None, reference=None):
    """The project's tracking error at fixed steps against the reference, on the instants of the coarsest step.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
    plant : array_like
    steps : sequence of float
        RK4 steps (s); each must divide the coarsest, and the duration.
    duration : float, optional
        Default the scenario's.
    reference : ReferenceRun, optional
        On the coarsest step's instants; computed when not given.

    Returns
    -------
    (ReferenceRun, dict)
        The reference, and per step the worst |e_project - e_reference| over
        both joints and every instant, as a fraction of the reference's peak |e|.
    """
    import uncertainty

    duration = scenario.simulation.duration if duration is None else duration
    coarse = max(steps)
    grid = with_step(scenario, coarse, duration).simulation.times
    if reference is None:
        reference = reference_run(scenario, plant, t_eval=grid)
    peak = np.abs(reference.e).max()
    errors = {}
    for dt in steps:
        stride = round(coarse / dt)
        if abs(stride * dt - coarse) > 1e-12 * coarse:
            raise ValueError(f"step {dt} does not divide {coarse}")
        run = uncertainty.Simulator.from_scenario(with_step(scenario, dt, duration)).run(plant)
        errors[dt] = np.abs(run.e[::stride] - reference.e).max() / peak
    return reference, errors


def runs():
    """The measured runs: (name, scenario, plant, note) of the integration issue's table and the vertical example.

    Returns
    -------
    list of (str, uncertainty.model.scenario.Scenario, numpy.ndarray, str)
    """
    import pathlib

    import uncertainty

    examples = pathlib.Path(__file__).resolve().parent.parent / "examples"
    paper = uncertainty.preset("paper")
    circle_plant = uncertainty.with_values(paper.robot, {"v1": 105.0, "v2": 95.0, "d1": 52.5, "d2": 47.5})
    pick = uncertainty.load_scenario(examples / "pick_and_place.toml")
    pick_plant = uncertainty.with_values(pick.robot, {"v1": 95.0, "v2": 95.0, "d1": 47.5, "d2": 47.5,
                                                      "m_payload": 0.4})
    upright = dataclasses.replace(
        pick, robot=uncertainty.with_values(pick.robot, {"g_y": -9.81}),
        controller=dataclasses.replace(pick.controller, acceleration_feedforward=True))
    upright_plant = uncertainty.with_values(upright.robot, {"v1": 95.0, "v2": 95.0, "d1": 47.5, "d2": 47.5,
                                                            "m_payload": 0.4995})
    vertical = uncertainty.load_scenario(examples / "vertical_via_points.toml")
    heavier = uncertainty.with_values(vertical.robot, {name: 1.05 * vertical.robot[INDEX[name]]
                                                       for name in ("m1_1", "m1_2", "m2_1", "m2_2")})
    return [
        ("paper circle", paper, circle_plant, "v1 105, v2 95, d1 52.5, d2 47.5"),
        ("pick_and_place.toml", pick, pick_plant, "v 95, d 47.5, m_payload 0.4"),
        ("pick_and_place line, g_y -9.81, feed-forward", upright, upright_plant, "v 95, d 47.5, m_payload 0.4995"),
        ("vertical_via_points.toml", vertical, vertical.robot, "nominal (= model)"),
        ("vertical_via_points.toml", vertical, heavier, "the four link masses +5 %"),
    ]


def measure(steps=(1e-3, 5e-4, 5e-5, 2.5e-5), duration=None, names=None, out=print):
    """Print the table of the fixed step's error against the reference for the measured runs.

    Parameters
    ----------
    steps : sequence of float
        The project's RK4 steps; the coarsest gives the instants compared.
    duration : float, optional
        Shorten every run to this (s); default each scenario's.
    names : sequence of str, optional
        Only the runs of these names.
    out : callable
        Where the lines go.

    Returns
    -------
    list of dict
        Per run: name, plant, peak |e|, the error per step, CPU time and right-hand sides of the reference.
    """
    rows = []
    header = (f"{'run':46s} {'plant':32s} {'peak |e|':>9s} " + " ".join(f"{f'{dt * 1e3:g} ms':>9s}" for dt in steps)
              + f" {'ref CPU s':>9s} {'ref RHS':>8s}")
    out(header)
    for name, scenario, plant, note in runs():
        if names is not None and name not in names:
            continue
        reference, errors = project_errors(scenario, plant, steps, duration)
        peak = np.abs(reference.e).max()
        out(f"{name:46s} {note:32s} {peak:9.3e} " + " ".join(f"{errors[dt]:9.2e}" for dt in steps)
            + f" {reference.cpu_s:9.1f} {reference.n_evaluations:8d}")
        rows.append({"name": name, "plant": note, "peak": peak, "errors": errors, "cpu_s": reference.cpu_s,
                     "n_evaluations": reference.n_evaluations})
    return rows


#: Substeps per 1-ms interval of the convergence figure.
FIGURE_SUBSTEPS = (1, 2, 4, 8, 16, 32)


def convergence_figure(path, names=("paper circle", "pick_and_place.toml",
                                    "pick_and_place line, g_y -9.81, feed-forward")):
    """Plot the error against the reference of N substeps per interval, and of ``"auto"``, for the runs ``names``.

    Parameters
    ----------
    path : str or pathlib.Path
        Where the PNG goes.
    names : sequence of str
        Runs of `runs`.

    Returns
    -------
    dict
        Per run: the errors at ``FIGURE_SUBSTEPS`` and (mean substeps, error) of "auto".
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import uncertainty

    figure, ax = plt.subplots(figsize=(6.4, 4.2))
    measured = {}
    for name, scenario, plant, note in runs():
        if name not in names:
            continue
        reference = reference_run(scenario, plant)
        peak = np.abs(reference.e).max()
        errors = []
        for n in FIGURE_SUBSTEPS:
            fixed = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps=n))
            errors.append(np.abs(uncertainty.Simulator.from_scenario(fixed).run(plant).e - reference.e).max() / peak)
        auto = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps="auto"))
        run = uncertainty.Simulator.from_scenario(auto).run(plant)
        auto_point = (float(run.integration.substeps.mean()), float(np.abs(run.e - reference.e).max() / peak))
        line, = ax.loglog(FIGURE_SUBSTEPS, errors, "o-", label=f"{name} ({note})")
        ax.loglog(*auto_point, "*", markersize=14, color=line.get_color())
        measured[name] = {"errors": dict(zip(FIGURE_SUBSTEPS, errors)), "auto": auto_point}
    ax.axhline(2e-4, color="0.4", linestyle="--", linewidth=1, label="tolerance 2e-4")
    ax.set_xlabel("RK4 substeps per 1-ms interval (star: \"auto\" at its mean)")
    ax.set_ylabel("worst |e| error / peak |e|")
    ax.set_title("Discretisation error against the continuous-time reference")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=130)
    plt.close(figure)
    return measured


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="shorten every run to this (s)")
    parser.add_argument("--run", action="append", default=None, help="only the runs of this name (repeatable)")
    parser.add_argument("--figure", default=None, help="write the convergence figure (substeps) to this PNG instead")
    arguments = parser.parse_args()
    if arguments.figure:
        for run_name, found in convergence_figure(arguments.figure).items():
            print(run_name, found)
    else:
        print("error of the project's RK4 at each step against the reference, as a fraction of the peak |e|")
        measure(duration=arguments.duration, names=arguments.run)
