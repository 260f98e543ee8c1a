"""The five-bar robot as CasADi functions: kinematics, dynamics, closed loop, integrators.

Every function takes the physical parameters as one vector ``p`` in the order
of ``PARAMETERS``; ``PAPER`` holds their values in the paper preset.  The
last three, ``m_payload g_x g_y``, are a point mass carried at P and gravity
in the plane of the robot (0 in the paper preset).  The contract names are
``PARAMETERS``, ``PAPER``, ``forward_kinematics``, ``inverse_kinematics``,
``reduced_dynamics`` (M_t and C_t, payload included) and ``reduced_gravity``
(G_t); all functions are ``casadi.Function`` objects, callable with numpy
arrays (results convert with ``numpy.asarray``) and with CasADi symbols.

Closed-loop state x = (qa1, qa2, dqa1, dqa2, ie1, ie2), ie the integral of the
joint error e = qd - qa.  Reference r = (qd1, qd2, dqd1, dqd2, ddqd1, ddqd2).
Settings s as ``SETTINGS``: (k_p, k_d, k_i, feedforward, eps) of Eqs. 15-17, then the keys of the other
control laws (``KINDS``, ``law_torque``), read only by the laws that use them.
"""

import functools
import hashlib
from collections.abc import Mapping
from types import MappingProxyType

import casadi as ca

from generated import expressions as ex
from generated.table import (  # noqa: F401 (the contract's names, read from here)
    DEFAULT_LAW,
    DESCRIPTIONS,
    KINDS,
    N_PARAMETERS,
    OUTPUTS,
    PAPER,
    PARAMETERS,
    REFERENCE,
    SETTINGS,
    STATE,
    TABLE_I,
    UNITS,
    law_name,
    parse_law,
)


def solve2(a, b):
    """Solve the 2x2 system a x = b (b with one or more columns) by Cramer's rule."""
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return ca.vertcat(a[1, 1] * b[0, :] - a[0, 1] * b[1, :],
                      a[0, 0] * b[1, :] - a[1, 0] * b[0, :]) / det


def closed_chain(qa, dqa, p):
    """cos and sin of all joint angles, theta', J, dh/dtheta_p and P at (qa, dqa)."""
    cqa, sqa = ca.cos(qa), ca.sin(qa)
    cqp, sqp, xy = ex.forward_kinematics_trig(cqa, sqa, p)
    cq, sq = ca.vertcat(cqa, cqp), ca.vertcat(sqa, sqp)
    hp, ha = ex.constraint_jacobians(cq, sq, p)
    jac = solve2(hp, -ha)
    dq = ca.vertcat(dqa, ca.mtimes(jac, dqa))
    return cq, sq, dq, jac, hp, xy


def passive_state(qa, dqa, p):
    """Joint angles, rates, J and dJ/dt of the closed chain at (qa, dqa).

    Returns
    -------
    tuple
        cos(q) (4), sin(q) (4), dq (4), J (2x2), dJ/dt (2x2) and P (2), as
        CasADi expressions, q = (qa1, qa2, qp1, qp2).
    """
    cq, sq, dq, jac, hp, xy = closed_chain(qa, dqa, p)
    dhp, dha = ex.constraint_jacobian_rates(cq, sq, dq, p)
    jac_rate = solve2(hp, -(ca.mtimes(dhp, jac) + dha))
    return cq, sq, dq, jac, jac_rate, xy


def reduced_matrices(qa, dqa, p):
    """M_t and C_t (Eq. 14) as expressions."""
    cq, sq, dq, jac, jac_rate, _ = passive_state(qa, dqa, p)
    return ex.reduced_dynamics(cq, sq, dq, ca.vec(jac.T), ca.vec(jac_rate.T), p)


def reduced_gravity_terms(qa, p):
    """G_t = Psi^T G (Eq. 14 extended) as an expression."""
    cq, sq, _, jac, _, _ = closed_chain(qa, ca.DM.zeros(2), p)
    return ex.reduced_gravity(cq, sq, ca.vec(jac.T), p)


def reduced_terms(qa, dqa, p):
    """M_t and C_t theta_a' + G_t (Eq. 14 extended) by the cheaper route of the integrators.

    C_t theta_a' + G_t is formed as Psi^T (M [0; gamma] + C theta' + G) with
    gamma = (dJ/dt) theta_a' from one 2x2 solve, never forming dJ/dt itself.
    Chain 1's gamma of Eq. 6 and the payload's share of its alpha are computed
    once per parameter vector; with m_payload = 0 and g = 0 the results are, to
    the bit, those of the model before the payload and gravity existed.
    """
    cq, sq, dq, jac, hp, _ = closed_chain(qa, dqa, p)
    gamma = solve2(hp, -ex.constraint_bias(cq, sq, dq, p))
    jac_rows = ca.vec(jac.T)
    coupling = ex.payload_chain_constants(p)
    mass_t = ex.reduced_mass(cq, sq, jac_rows, coupling, p)
    return mass_t, ex.reduced_bias_terms(cq, sq, dq, jac_rows, gamma, coupling, p)


def accelerations(qa, dqa, tau, p, eps):
    """theta_a'' = M_t^-1 (tau_a - C_t theta_a' - G_t - f_a) as an expression."""
    mass_t, bias_terms = reduced_terms(qa, dqa, p)
    return solve2(mass_t, tau - bias_terms - ex.active_friction(dqa, p, eps))


def control_torque(x, r, p_model, s):
    """Computed torque + PID (Eqs. 15-17) with the model parameters, its payload and gravity."""
    qa, dqa, ie = x[0:2], x[2:4], x[4:6]
    mass_t, bias_terms = reduced_terms(qa, dqa, p_model)
    friction = ex.active_friction(dqa, p_model, s[4]) + bias_terms
    e, de = r[0:2] - qa, r[2:4] - dqa
    # C_t theta_a' + G_t enter Eq. 15 through the friction slot with C_t_hat = 0 and G_t_hat = 0.
    return ex.control_torque(ca.vec(mass_t.T), ca.DM.zeros(4), ca.DM.zeros(2), friction,
                             e, de, ie, r[4:6], dqa, s[0:4])


def closed_loop_derivative(x, r, p_plant, p_model, s):
    """dx/dt of the closed loop: the plant (p_plant) under the controller (p_model)."""
    qa, dqa = x[0:2], x[2:4]
    tau = control_torque(x, r, p_model, s)
    ddqa = accelerations(qa, dqa, tau, p_plant, s[4])
    return ca.vertcat(dqa, ddqa, r[0:2] - qa)


FRICTION = ("v1", "v2", "d1", "d2")
FRICTION_INDICES = tuple(PARAMETERS.index(name) for name in FRICTION)


def friction_only_derivative(x, r, p_plant, p_model, s):
    """dx/dt when the plant differs from the model in friction only (v1 v2 d1 d2).

    With M_t, C_t and G_t of the model equal to the plant's (payload and
    gravity included), Eq. 15 cancels them exactly:
    M_t theta_a'' + C_t theta_a' + G_t + f_a = M_t w_c + C_t theta_a' + G_t + f_a_hat,
    so theta_a'' = w_c + M_t^-1 (f_a_hat - f_a), half the work of
    ``closed_loop_derivative``.  Only the friction entries of ``p_plant`` are read.
    """
    qa, dqa, ie = x[0:2], x[2:4], x[4:6]
    mass_t, _ = reduced_terms(qa, dqa, p_model)
    p_friction = plant_friction_parameters(p_plant, p_model)
    mismatch = ex.active_friction(dqa, p_model, s[4]) - ex.active_friction(dqa, p_friction, s[4])
    e, de = r[0:2] - qa, r[2:4] - dqa
    w = s[0] * e + s[1] * de + s[2] * ie + s[3] * r[4:6]
    return ca.vertcat(dqa, w + solve2(mass_t, mismatch), e)



PAYLOAD = FRICTION + ("m_payload",)
PAYLOAD_INDICES = tuple(PARAMETERS.index(name) for name in PAYLOAD)


def point_mass_terms(cq, sq, dq, jac, hp, p_model):
    """J_P = dP/dtheta_a, a_0 = (dJ_P/dt) theta_a' and g: the payload's share of the reduced dynamics.

    A point mass m at P adds m J_P^T (J_P theta_a'' + a_0 - g) to M_t theta_a'' + C_t theta_a' + G_t
    (see ``payload_derivative``).
    """
    # theta_p'' at theta_a'' = 0 (gamma of reduced_terms): the passive joints' share of a_0.
    gamma = solve2(hp, -ex.constraint_bias(cq, sq, dq, p_model))
    # P = A_1 + l1_1 (cos qa1, sin qa1) + l2_1 (cos qp1, sin qp1) along chain 1; q = (qa1, qa2, qp1, qp2).
    proximal, distal = p_model[PARAMETERS.index("l1_1")], p_model[PARAMETERS.index("l2_1")]
    across_a, across_p = ca.vertcat(-sq[0], cq[0]), ca.vertcat(-sq[2], cq[2])
    jac_p = ca.horzcat(proximal * across_a + distal * jac[0, 0] * across_p, distal * jac[0, 1] * across_p)
    rate_p = (-proximal * dq[0] ** 2 * ca.vertcat(cq[0], sq[0]) - distal * dq[2] ** 2 * ca.vertcat(cq[2], sq[2])
              + distal * gamma[0] * across_p)
    gravity = ca.vertcat(p_model[PARAMETERS.index("g_x")], p_model[PARAMETERS.index("g_y")])
    return jac_p, rate_p, gravity


def plant_friction_parameters(p_plant, p_model):
    """The model's parameter vector with the plant's friction (v1 v2 d1 d2)."""
    return ca.vertcat(*[p_plant[i] if i in FRICTION_INDICES else p_model[i] for i in range(N_PARAMETERS)])


def payload_derivative(x, r, p_plant, p_model, s):
    """dx/dt when the plant differs from the model in friction and payload mass only.

    The payload is a point mass at P, so its share of M_t theta_a'' + C_t theta_a' + G_t
    is m_payload J_P^T (J_P theta_a'' + a_0 - g), with J_P = dP/dtheta_a and
    a_0 = (dJ_P/dt) theta_a' the acceleration of P at theta_a'' = 0.  The plant's
    terms are the model's plus dm = m_payload - m_payload_hat times that share,
    and Eq. 15 cancels the model's:
    (M_t + dm J_P^T J_P) theta_a'' = M_t w_c + f_a_hat - f_a - dm J_P^T (a_0 - g), i.e.
    theta_a'' = w_c + (M_t + dm J_P^T J_P)^-1 (f_a_hat - f_a - dm J_P^T (J_P w_c + a_0 - g)).
    An independent route to the plant's dynamics (the point mass's kinematics,
    not the Lagrangian of its chain), at about the cost of
    ``friction_only_derivative``; with dm = 0 it computes that function's
    numbers.  Only the friction and payload entries of ``p_plant`` are read.
    """
    qa, dqa, ie = x[0:2], x[2:4], x[4:6]
    mass_t, _ = reduced_terms(qa, dqa, p_model)
    cq, sq, dq, jac, hp, _ = closed_chain(qa, dqa, p_model)
    jac_p, rate_p, gravity = point_mass_terms(cq, sq, dq, jac, hp, p_model)
    p_friction = plant_friction_parameters(p_plant, p_model)
    mismatch = ex.active_friction(dqa, p_model, s[4]) - ex.active_friction(dqa, p_friction, s[4])
    e, de = r[0:2] - qa, r[2:4] - dqa
    w = s[0] * e + s[1] * de + s[2] * ie + s[3] * r[4:6]
    dm = p_plant[PARAMETERS.index("m_payload")] - p_model[PARAMETERS.index("m_payload")]
    mass = mass_t + dm * ca.mtimes(jac_p.T, jac_p)
    force = mismatch - dm * ca.mtimes(jac_p.T, ca.mtimes(jac_p, w) + rate_p - gravity)
    return ca.vertcat(dqa, w + solve2(mass, force), e)


#: Roll-out variants, cheapest first, and the parameters in which a plant may differ from the
#: model for each: the others are read from the model.
VARIANTS = MappingProxyType({"friction": FRICTION, "payload": PAYLOAD, "general": PARAMETERS})


_qa, _dqa, _ddqa, _tau = (ca.SX.sym(n, 2) for n in ("qa", "dqa", "ddqa", "tau"))
_q, _dq = ca.SX.sym("q", 4), ca.SX.sym("dq", 4)
_xy = ca.SX.sym("xy", 2)
_p, _p_model = ca.SX.sym("p", N_PARAMETERS), ca.SX.sym("p_model", N_PARAMETERS)
_eps = ca.SX.sym("eps")
_x, _r, _s = ca.SX.sym("x", 6), ca.SX.sym("r", 6), ca.SX.sym("s", len(SETTINGS))
_dt = ca.SX.sym("dt")
_cse = {"cse": True}

_qp, _xy_fk = ex.forward_kinematics(_qa, _p)
forward_kinematics = ca.Function("forward_kinematics", [_qa, _p], [_qp, _xy_fk],
                                 ["qa", "p"], ["qp", "xy"], _cse)
_qa_ik, _cos_ik = ex.inverse_kinematics(_xy, _p)
inverse_kinematics = ca.Function("inverse_kinematics", [_xy, _p], [_qa_ik],
                                 ["xy", "p"], ["qa"], _cse)
inverse_kinematics_cosines = ca.Function("inverse_kinematics_cosines", [_xy, _p], [_cos_ik],
                                         ["xy", "p"], ["cosines"], _cse)
loop_closure = ca.Function("loop_closure", [_q, _p], [ex.loop_closure(_q, _p)],
                           ["q", "p"], ["h"], _cse)
_hp, _ha = ex.constraint_jacobians(ca.cos(_q), ca.sin(_q), _p)
constraint_jacobians = ca.Function("constraint_jacobians", [_q, _p], [_hp, _ha],
                                   ["q", "p"], ["dh_dqp", "dh_dqa"], _cse)
coupled_dynamics = ca.Function("coupled_dynamics", [_q, _dq, _p],
                               list(ex.coupled_dynamics(ca.cos(_q), ca.sin(_q), _dq, _p)),
                               ["q", "dq", "p"], ["M", "C"], _cse)
coupled_gravity = ca.Function("coupled_gravity", [_q, _p], [ex.coupled_gravity(ca.cos(_q), ca.sin(_q), _p)],
                              ["q", "p"], ["G"], _cse)

_state = passive_state(_qa, _dqa, _p)
passive_jacobian = ca.Function("passive_jacobian", [_qa, _p], [_state[3]], ["qa", "p"], ["J"], _cse)
psi = ca.Function("psi", [_qa, _p], [ca.vertcat(ca.SX.eye(2), _state[3])], ["qa", "p"], ["Psi"], _cse)
psi_rate = ca.Function("psi_rate", [_qa, _dqa, _p], [ca.vertcat(ca.SX.zeros(2, 2), _state[4])],
                       ["qa", "dqa", "p"], ["dPsi"], _cse)
joint_state = ca.Function("joint_state", [_qa, _dqa, _p], [ca.vertcat(_qa, _qp), _state[2]],
                          ["qa", "dqa", "p"], ["q", "dq"], _cse)
singularity_measures = ca.Function("singularity_measures", [_qa, _p],
                                   [ex.singularity_measures(_state[0], _state[1])], ["qa", "p"], ["measures"], _cse)

_mass_t, _coriolis_t = reduced_matrices(_qa, _dqa, _p)
reduced_dynamics = ca.Function("reduced_dynamics", [_qa, _dqa, _p], [_mass_t, _coriolis_t],
                               ["qa", "dqa", "p"], ["Mt", "Ct"], _cse)
_gravity_t = reduced_gravity_terms(_qa, _p)
reduced_gravity = ca.Function("reduced_gravity", [_qa, _p], [_gravity_t], ["qa", "p"], ["Gt"], _cse)
active_friction = ca.Function("active_friction", [_dqa, _p, _eps], [ex.active_friction(_dqa, _p, _eps)],
                              ["dqa", "p", "eps"], ["f"], _cse)
forward_dynamics = ca.Function("forward_dynamics", [_qa, _dqa, _tau, _p, _eps],
                               [accelerations(_qa, _dqa, _tau, _p, _eps)],
                               ["qa", "dqa", "tau", "p", "eps"], ["ddqa"], _cse)
inverse_dynamics = ca.Function(
    "inverse_dynamics", [_qa, _dqa, _ddqa, _p, _eps],
    [ca.mtimes(_mass_t, _ddqa) + ca.mtimes(_coriolis_t, _dqa) + _gravity_t + ex.active_friction(_dqa, _p, _eps)],
    ["qa", "dqa", "ddqa", "p", "eps"], ["tau"], _cse)

_omega, _xi = ca.SX.sym("omega_r"), ca.SX.sym("xi")
pid_gains = ca.Function("pid_gains", [_omega, _xi], [ex.pid_gains(_omega, _xi)],
                        ["omega_r", "xi"], ["k_p_k_d_k_i"])

closed_loop = ca.Function("closed_loop", [_x, _r, _p, _p_model, _s],
                          [closed_loop_derivative(_x, _r, _p, _p_model, _s)],
                          ["x", "r", "p_plant", "p_model", "s"], ["dx"], _cse)
_tau_ctl = control_torque(_x, _r, _p_model, _s)
closed_loop_outputs = ca.Function(
    "closed_loop_outputs", [_x, _r, _p, _p_model, _s],
    [ca.vertcat(_r[0:2] - _x[0:2], passive_state(_x[0:2], _x[2:4], _p)[5], _tau_ctl)],
    ["x", "r", "p_plant", "p_model", "s"], ["y"], _cse)


def _rk4(derivative, x, r_start, r_mid, r_end, p_plant, p_model, s, dt):
    k1 = derivative(x, r_start, p_plant, p_model, s)
    k2 = derivative(x + dt / 2 * k1, r_mid, p_plant, p_model, s)
    k3 = derivative(x + dt / 2 * k2, r_mid, p_plant, p_model, s)
    k4 = derivative(x + dt * k3, r_end, p_plant, p_model, s)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


_r3 = ca.SX.sym("r3", 18)
rk4_step = ca.Function("rk4_step", [_x, _r3, _p, _p_model, _s, _dt],
                       [_rk4(closed_loop_derivative, _x, _r3[0:6], _r3[6:12], _r3[12:18], _p, _p_model, _s, _dt)],
                       ["x", "r3", "p_plant", "p_model", "s", "dt"], ["x_next"], _cse)
rk4_step_friction_only = ca.Function(
    "rk4_step_friction_only", [_x, _r3, _p, _p_model, _s, _dt],
    [_rk4(friction_only_derivative, _x, _r3[0:6], _r3[6:12], _r3[12:18], _p, _p_model, _s, _dt)],
    ["x", "r3", "p_plant", "p_model", "s", "dt"], ["x_next"], _cse)
rk4_step_payload = ca.Function(
    "rk4_step_payload", [_x, _r3, _p, _p_model, _s, _dt],
    [_rk4(payload_derivative, _x, _r3[0:6], _r3[6:12], _r3[12:18], _p, _p_model, _s, _dt)],
    ["x", "r3", "p_plant", "p_model", "s", "dt"], ["x_next"], _cse)
#: The RK4 step and derivative of computed torque's variants (``VARIANTS``); `law_step` and
#: `law_derivative` give those of any law.
RK4_STEPS = MappingProxyType({"friction": rk4_step_friction_only, "payload": rk4_step_payload, "general": rk4_step})
DERIVATIVES = MappingProxyType({"friction": friction_only_derivative, "payload": payload_derivative,
                                "general": closed_loop_derivative})


# ---------------------------------------------------------------------------------------------------------------
# Control laws past computed torque (derive/control_laws.py).  A law is a controller kind and the compensations
# it drops: "passivity", "pid-nogravity", "computed_torque-nofriction".  A roll-out variant of a law other than
# computed torque with both compensations is named "<law>/<variant>" ("passivity/friction").

N_SETTINGS = len(SETTINGS)
_SETTING = {name: index for index, name in enumerate(SETTINGS)}


def variant_name(law, variant="general"):
    """The roll-out variant ``variant`` of ``VARIANTS`` under ``law``: "friction", or "passivity/friction"."""
    parse_law(law)
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(map(repr, VARIANTS))}, got {variant!r}")
    return variant if law == DEFAULT_LAW else f"{law}/{variant}"


def split_variant(variant):
    """(law, base variant of ``VARIANTS``) of a roll-out variant's name (`variant_name`)."""
    law, _, base = str(variant).rpartition("/")
    law = law or DEFAULT_LAW
    if base not in VARIANTS or (law == DEFAULT_LAW and "/" in str(variant)):
        raise ValueError(f"variant must be one of {', '.join(map(repr, VARIANTS))}, optionally after a law "
                         f"and '/' ('passivity/friction'), got {variant!r}")
    parse_law(law)
    return law, base


def variant_parameters(variant):
    """The parameters in which a plant may differ from the model under ``variant`` (those of its base)."""
    return VARIANTS[split_variant(variant)[1]]


def function_suffix(variant):
    """The part of a function's or library's name that says its variant ("" for computed torque's general)."""
    law, base = split_variant(variant)
    parts = ([] if law == DEFAULT_LAW else [law.replace("-", "_")]) + ([] if base == "general" else [base])
    return "".join(f"_{part}" for part in parts)


class ModelSide:
    """The model's reduced dynamics at one state, each quantity formed on first use.

    Parameters
    ----------
    qa, dqa : casadi.SX or casadi.MX
        Active joint angles and rates.
    p : casadi.SX or casadi.MX
        The parameter vector (the model's for a controller, a plant's for its dynamics).
    """

    def __init__(self, qa, dqa, p):
        self.qa, self.dqa, self.p = qa, dqa, p
        self.cq, self.sq, self.dq, self.jac, self.hp, self.xy = closed_chain(qa, dqa, p)
        self._jac_rows, self._coupling = ca.vec(self.jac.T), ex.payload_chain_constants(p)
        self._mass = self._bias = self._gravity = None

    @property
    def mass(self):
        """M_t (Eq. 14)."""
        if self._mass is None:
            self._mass = ex.reduced_mass(self.cq, self.sq, self._jac_rows, self._coupling, self.p)
        return self._mass

    @property
    def bias(self):
        """C_t theta_a' + G_t at the state's rates."""
        if self._bias is None:
            gamma = solve2(self.hp, -ex.constraint_bias(self.cq, self.sq, self.dq, self.p))
            self._bias = ex.reduced_bias_terms(self.cq, self.sq, self.dq, self._jac_rows, gamma, self._coupling, self.p)
        return self._bias

    @property
    def gravity(self):
        """G_t."""
        if self._gravity is None:
            self._gravity = ex.reduced_gravity(self.cq, self.sq, self._jac_rows, self.p)
        return self._gravity

    def velocity_terms(self, rates):
        """Q(v) = C_t(theta, v) v at the state's angles and active rates v."""
        dq = ca.vertcat(rates, ca.mtimes(self.jac, rates))
        gamma = solve2(self.hp, -ex.constraint_bias(self.cq, self.sq, dq, self.p))
        return ex.reduced_velocity_terms(self.cq, self.sq, dq, self._jac_rows, gamma, self._coupling, self.p)

    def christoffel_product(self, rates):
        """C^(theta, theta') v with C^ the Christoffel matrix of M_t (derive/control_laws.py)."""
        return ex.christoffel_product(self.velocity_terms(self.dqa + rates), self.velocity_terms(self.dqa - rates))


def law_torque(law, x, r, model, s):
    """The torque of ``law`` at state x and reference r, with the model's dynamics ``model`` (`ModelSide`).

    Settings s as ``SETTINGS``: k_p k_d k_i feedforward coulomb_smoothing, then lambda and k_damping
    (passivity, sliding mode), k_s1 k_s2 phi (sliding mode) and D1 D2 (pid).
    """
    kind, friction_compensation, gravity_compensation = parse_law(law)
    qa, dqa, ie = x[0:2], x[2:4], x[4:6]
    e, de = r[0:2] - qa, r[2:4] - dqa
    eps, gains, none = s[_SETTING["coulomb_smoothing"]], s[0:3], ca.DM.zeros(2)
    friction = ex.active_friction(dqa, model.p, eps) if friction_compensation else none
    if kind == "computed_torque":
        return ex.control_torque(ca.vec(model.mass.T), ca.DM.zeros(4), none, friction + model.bias,
                                 e, de, ie, r[4:6], dqa, s[0:4])
    if kind == "feedforward":
        along = ModelSide(r[0:2], r[2:4], model.p)
        friction_along = ex.active_friction(r[2:4], model.p, eps) if friction_compensation else none
        return ex.feedforward_torque(ca.vec(along.mass.T), along.bias, friction_along, e, de, ie, r[4:6], gains)
    if kind == "pid":
        inertia = s[_SETTING["D1"]:_SETTING["D2"] + 1]
        return ex.pid_torque(inertia, model.gravity if gravity_compensation else none, friction, e, de, ie, gains)
    passivity_gains = s[_SETTING["lambda"]:_SETTING["k_damping"] + 1]
    reference_rates, _ = ex.passivity_reference(r[2:4], e, de, s[_SETTING["lambda"]])
    arguments = (ca.vec(model.mass.T), model.christoffel_product(reference_rates), model.gravity, friction,
                 e, de, r[4:6], passivity_gains)
    if kind == "passivity":
        return ex.passivity_torque(*arguments)
    return ex.sliding_mode_torque(*arguments, s[_SETTING["k_s1"]:_SETTING["phi"] + 1])


def law_derivative(variant):
    """dx/dt of the closed loop under a variant's law: ``(x, r, p_plant, p_model, s) -> dx``.

    The law's torque is formed with the model's dynamics at the measured state; the plant's
    accelerations by the variant: "general" from the plant's own dynamics, "friction" and "payload"
    from the model's (the plant equals it but for friction, and for the payload's point mass).
    """
    law, base = split_variant(variant)
    if law == DEFAULT_LAW:
        return DERIVATIVES[base]

    def derivative(x, r, p_plant, p_model, s):
        qa, dqa = x[0:2], x[2:4]
        model = ModelSide(qa, dqa, p_model)
        tau = law_torque(law, x, r, model, s)
        eps = s[_SETTING["coulomb_smoothing"]]
        if base == "general":
            ddqa = accelerations(qa, dqa, tau, p_plant, eps)
        else:
            mass, bias = model.mass, model.bias
            if base == "payload":
                jac_p, rate_p, gravity = point_mass_terms(model.cq, model.sq, model.dq, model.jac, model.hp, p_model)
                dm = p_plant[PARAMETERS.index("m_payload")] - p_model[PARAMETERS.index("m_payload")]
                mass = mass + dm * ca.mtimes(jac_p.T, jac_p)
                bias = bias + dm * ca.mtimes(jac_p.T, rate_p - gravity)
            friction = ex.active_friction(dqa, plant_friction_parameters(p_plant, p_model), eps)
            ddqa = solve2(mass, tau - bias - friction)
        return ca.vertcat(dqa, ddqa, r[0:2] - qa)

    return derivative


class _PerVariant(Mapping):
    """A mapping of variant names to functions built on first use (``"passivity/friction"`` -> its step)."""

    def __init__(self, build, built, check):
        self._build, self._built, self._check = build, dict(built), check

    def __getitem__(self, key):
        if key not in self._built:
            try:
                self._check(key)
            except ValueError as error:
                raise KeyError(str(error)) from None
            self._built[key] = self._build(key)
        return self._built[key]

    def __iter__(self):
        return iter(tuple(self._built))

    def __len__(self):
        return len(self._built)


#: Shampine and Reichelt's L-stable Rosenbrock coefficient (MATLAB's ode23s): W = I - h ROSENBROCK_D J.
ROSENBROCK_D = 1.0 / (2.0 + 2.0 ** 0.5)


def _linearly_implicit(derivative, x, r_start, r_mid, r_end, p_plant, p_model, s, dt):
    """One step of the second-order L-stable Rosenbrock method of ode23s (its stages at t and t + h/2).

    For the laws that leave the plant's Coulomb friction d tanh(v / eps) acting at the measured
    velocity, whose closed loop is stiff wherever a joint velocity is near zero (lambda ~ d / (eps M)):
    W = I - h d J with the exact Jacobian J = df/dx, and the time derivative f_t through the
    reference, dr/dt = (dqd, ddqd, dddqd) with dddqd the difference of ddqd over the step.  The
    state's structure x = (qa, dqa, z), dx = (dqa, ddqa, qd - qa) reduces each solve with W to a
    2 x 2 one.
    """
    y, r, plant, model, settings = (ca.SX.sym(n, k) for n, k in (("y", 6), ("r", 6), ("p_plant", N_PARAMETERS),
                                                                   ("p_model", N_PARAMETERS), ("s", N_SETTINGS)))
    f = derivative(y, r, plant, model, settings)
    ddqa = f[2:4]
    blocks = ca.Function("linearly_implicit_blocks", [y, r, plant, model, settings],
                         [f, ca.jacobian(ddqa, y[0:2]), ca.jacobian(ddqa, y[2:4]), ca.jacobian(ddqa, y[4:6]),
                          ca.jacobian(f, r)])
    f0, a, b, c, f_r = blocks(x, r_start, p_plant, p_model, s)
    g = dt * ROSENBROCK_D
    reduced = ca.SX.eye(2) - g * b - g * g * a + g * g * g * c

    def solve(rhs):
        """W^-1 rhs, W = I - g J, J = [[0, I, 0], [a, b, c], [-I, 0, 0]], by block elimination."""
        rhs1, rhs2, rhs3 = rhs[0:2], rhs[2:4], rhs[4:6]
        k2 = solve2(reduced, rhs2 + g * ca.mtimes(a, rhs1) + g * ca.mtimes(c, rhs3) - g * g * ca.mtimes(c, rhs1))
        k1 = rhs1 + g * k2
        return ca.vertcat(k1, k2, rhs3 - g * k1)

    rate = ca.vertcat(r_start[2:6], (r_end[4:6] - r_start[4:6]) / dt)
    k1 = solve(f0 + g * ca.mtimes(f_r, rate))
    f1 = derivative(x + dt / 2 * k1, r_mid, p_plant, p_model, s)
    k2 = solve(f1 - k1) + k1
    return x + dt * k2


def step_method(law):
    """The one-step method of a law's roll-outs: "rk4", or "rosenbrock2" (`_linearly_implicit`) for the
    laws that leave the plant's Coulomb friction acting at the measured velocity (feedforward, and any
    kind without friction compensation)."""
    kind, friction_compensation, _ = parse_law(law)
    return "rosenbrock2" if kind == "feedforward" or not friction_compensation else "rk4"


def _step_expression(variant, x, r3, p, p_model, s, dt):
    """x after one step of dt of a variant's closed loop, by its law's method (`step_method`)."""
    method = _linearly_implicit if step_method(split_variant(variant)[0]) == "rosenbrock2" else _rk4
    return method(law_derivative(variant), x, r3[0:6], r3[6:12], r3[12:18], p, p_model, s, dt)


def _variant_step(variant):
    suffix = function_suffix(variant)
    x, r3, p, p_model, s, dt = (ca.SX.sym(n, k) for n, k in (("x", 6), ("r3", 18), ("p_plant", N_PARAMETERS),
                                                               ("p_model", N_PARAMETERS), ("s", N_SETTINGS),
                                                               ("dt", 1)))
    prefix = "rk4_step" if step_method(split_variant(variant)[0]) == "rk4" else "rosenbrock_step"
    return ca.Function(f"{prefix}{suffix}", [x, r3, p, p_model, s, dt],
                       [_step_expression(variant, x, r3, p, p_model, s, dt)],
                       ["x", "r3", "p_plant", "p_model", "s", "dt"], ["x_next"], _cse)


@functools.lru_cache(maxsize=None)
def _law_functions(law):
    derivative = law_derivative(variant_name(law))
    x, r, p, p_model, s = (ca.SX.sym(n, k) for n, k in (("x", 6), ("r", 6), ("p_plant", N_PARAMETERS),
                                                         ("p_model", N_PARAMETERS), ("s", N_SETTINGS)))
    suffix = function_suffix(variant_name(law))
    tau = law_torque(law, x, r, ModelSide(x[0:2], x[2:4], p_model), s)
    loop = ca.Function(f"closed_loop{suffix}", [x, r, p, p_model, s], [derivative(x, r, p, p_model, s)],
                       ["x", "r", "p_plant", "p_model", "s"], ["dx"], _cse)
    outputs = ca.Function(f"closed_loop_outputs{suffix}", [x, r, p, p_model, s],
                          [ca.vertcat(r[0:2] - x[0:2], passive_state(x[0:2], x[2:4], p)[5], tau)],
                          ["x", "r", "p_plant", "p_model", "s"], ["y"], _cse)
    return loop, outputs


#: The step of every variant of every law (`step_method`), built on first use: ``LAW_STEPS["passivity/friction"]``.
LAW_STEPS = _PerVariant(_variant_step, RK4_STEPS, split_variant)
#: Per law, its closed loop ``(x, r, p_plant, p_model, s) -> dx`` and its outputs (e1 e2 xp yp tau1 tau2).
LAW_CLOSED_LOOPS = _PerVariant(lambda law: _law_functions(law)[0], {DEFAULT_LAW: closed_loop}, parse_law)
LAW_OUTPUTS = _PerVariant(lambda law: _law_functions(law)[1], {DEFAULT_LAW: closed_loop_outputs}, parse_law)


def _check_variant(variant):
    split_variant(variant)


def _checked_schedule(n_steps, variant, substeps):
    """(n_steps, substeps as a tuple) of a roll-out, checked; substeps default to one step per interval."""
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    _check_variant(variant)
    n_steps = int(n_steps)
    substeps = (1,) * n_steps if substeps is None else tuple(int(n) for n in substeps)
    if len(substeps) != n_steps or min(substeps) < 1:
        raise ValueError(f"substeps must be {n_steps} whole numbers >= 1, got {substeps!r}")
    return n_steps, substeps


def _equal_runs(substeps):
    """[[count, intervals], ...]: the runs of consecutive intervals with the same number of steps."""
    runs = []
    for n in substeps:
        if runs and runs[-1][0] == n:
            runs[-1][1] += 1
        else:
            runs.append([n, 1])
    return runs


def rk4_rollout(n_steps, variant="general", substeps=None):
    """Fixed-step RK4 roll-out of the closed loop over ``n_steps`` output intervals.

    Parameters
    ----------
    n_steps : int
        Number of output intervals; the roll-out reports ``n_steps + 1`` instants.
    variant : str
        A roll-out variant (`variant_name`): a key of ``VARIANTS``, after a law and "/" for
        a law other than computed torque.  "friction" (``friction_only_derivative``) and
        "payload" (``payload_derivative``) are valid only for plants that equal
        the model but for the variant's parameters (the other plant entries are
        not read); "general" takes any plant.
    substeps : sequence of int, optional
        RK4 steps of dt / substeps[k] in output interval k (default: one step of dt each).

    Returns
    -------
    casadi.Function
        ``(x0[6], r[6 x (2 F + 1)], p_plant, p_model, s, dt) -> (x[6 x (n + 1)], y[6 x (n + 1)])``
        with F = sum(substeps) the number of steps, r the reference at their stage
        times (t_0, t_0 + h_0/2, t_0 + h_0, ...) and y = (e1, e2, xp, yp, tau1,
        tau2) at every output instant.
    """
    n_steps, substeps = _checked_schedule(n_steps, variant, substeps)
    n_fine = sum(substeps)
    outputs = LAW_OUTPUTS[split_variant(variant)[0]]
    x0, p_plant = ca.MX.sym("x0", 6), ca.MX.sym("p_plant", N_PARAMETERS)
    p_model, s, dt = ca.MX.sym("p_model", N_PARAMETERS), ca.MX.sym("s", N_SETTINGS), ca.MX.sym("dt")
    r = ca.MX.sym("r", 6, 2 * n_fine + 1)
    stages = ca.vertcat(r[:, 0:2 * n_fine:2], r[:, 1:2 * n_fine:2], r[:, 2:2 * n_fine + 1:2])
    one_step = all(n == 1 for n in substeps)
    # Runs of intervals with the same count: one mapaccum of steps dt / n each, its states at the intervals'
    # ends taken by a regular slice (no index lists: the polish's library stays as small as one step's).
    if one_step:
        steps = LAW_STEPS[variant].mapaccum("rk4_steps", n_steps)
        x_all = ca.horzcat(x0, steps(x0, stages, p_plant, p_model, s, dt))
        y_all = outputs.map(n_steps + 1)(x_all, r[:, 0:2 * n_steps + 1:2], p_plant, p_model, s)
        name = f"rk4_rollout{function_suffix(variant)}_{n_steps}"
        return ca.Function(name, [x0, r, p_plant, p_model, s, dt], [x_all, y_all],
                           ["x0", "r", "p_plant", "p_model", "s", "dt"], ["x", "y"])
    runs = _equal_runs(substeps)
    x, first, states, references = x0, 0, [x0], [r[:, 0]]
    for n, m in runs:
        steps = LAW_STEPS[variant].mapaccum(f"rk4_steps_{n}x{m}", n * m)
        x_run = steps(x, stages[:, first:first + n * m], p_plant, p_model, s, dt / n if n > 1 else dt)
        states.append(x_run[:, n - 1::n])
        references.append(r[:, 2 * (first + n):2 * (first + n * m) + 1:2 * n])
        x, first = x_run[:, -1], first + n * m
    x_all = ca.horzcat(*states)
    y_all = outputs.map(n_steps + 1)(x_all, ca.horzcat(*references), p_plant, p_model, s)
    schedule = hashlib.sha256(repr(substeps).encode()).hexdigest()[:12]
    name = f"rk4_rollout{function_suffix(variant)}_{n_steps}_s{schedule}"
    return ca.Function(name, [x0, r, p_plant, p_model, s, dt], [x_all, y_all],
                       ["x0", "r", "p_plant", "p_model", "s", "dt"], ["x", "y"])


def horizon_rollout(n_steps, variant="general", substeps=None):
    """The state after the first ``horizon`` steps of ``rk4_rollout``'s schedule, the steps past it held.

    The polish maximises an output at one instant k: the steps past k cannot change it, and held
    (a ``casadi.Function.conditional`` per step, evaluated with its derivatives only on the branch
    taken) they cost next to nothing.  Up to the horizon the arithmetic is that of ``rk4_rollout``.

    Returns
    -------
    casadi.Function
        ``(x0, r, p_plant, p_model, s, dt, horizon) -> x[6]`` with ``horizon`` the number of steps
        taken (``sum(substeps[:k])`` for the state at instant k).
    """
    n_steps, substeps = _checked_schedule(n_steps, variant, substeps)
    n_fine = sum(substeps)
    step = LAW_STEPS[variant]
    x, r3, p, p_model, s, dt = (ca.MX.sym(n, k) for n, k in (("x", 6), ("r3", 18), ("p_plant", N_PARAMETERS),
                                                               ("p_model", N_PARAMETERS), ("s", N_SETTINGS),
                                                               ("dt", 1)))
    hold = ca.Function("hold", [x, r3, p, p_model, s, dt], [x])
    step_or_hold = ca.Function.conditional(f"{step.name()}_or_hold", [step], hold)
    held = ca.MX.sym("held")
    stepped = ca.Function(f"{step.name()}_until", [x, r3, p, p_model, s, dt, held],
                          [step_or_hold(held, x, r3, p, p_model, s, dt)])
    x0, p_plant = ca.MX.sym("x0", 6), ca.MX.sym("p_plant", N_PARAMETERS)
    p_model_, s_, dt_, horizon = (ca.MX.sym(n, k) for n, k in (("p_model", N_PARAMETERS), ("s", N_SETTINGS),
                                                              ("dt", 1), ("horizon", 1)))
    r = ca.MX.sym("r", 6, 2 * n_fine + 1)
    stages = ca.vertcat(r[:, 0:2 * n_fine:2], r[:, 1:2 * n_fine:2], r[:, 2:2 * n_fine + 1:2])
    beyond = ca.DM(list(range(n_fine))).T >= horizon  # 1 x n_fine: 1 where the step is held
    runs = _equal_runs(substeps)
    state, first = x0, 0
    for n, m in runs:
        steps = stepped.mapaccum(f"{step.name()}_until_{n}x{m}", n * m)
        x_run = steps(state, stages[:, first:first + n * m], p_plant, p_model_, s_, dt_ / n if n > 1 else dt_,
                      beyond[:, first:first + n * m])
        state, first = x_run[:, -1], first + n * m
    schedule = "" if all(n == 1 for n in substeps) else "_s" + hashlib.sha256(repr(substeps).encode()).hexdigest()[:12]
    return ca.Function(f"horizon_rollout{function_suffix(variant)}_{n_steps}{schedule}",
                       [x0, r, p_plant, p_model_, s_, dt_, horizon], [state],
                       ["x0", "r", "p_plant", "p_model", "s", "dt", "horizon"], ["x"])


def rk4_sensitivity_rollout(n_steps, n_directions, variant="general"):
    """RK4 roll-out with forward sensitivities of its outputs along parameter directions.

    The derivative of the discrete RK4 map itself (not of the ODE): the state's
    sensitivities S_k are carried through each step by forward-mode automatic
    differentiation of the step, so the outputs' derivatives are exact for the
    simulated trajectory.

    Parameters
    ----------
    n_steps : int
    n_directions : int
        Number of directions (columns of ``directions``), e.g. one per uncertain parameter.
    variant : str
        As in ``rk4_rollout``; the directions must lie in the variant's parameters.

    Returns
    -------
    casadi.Function
        ``(x0, r, p_plant, p_model, s, dt, directions[n_parameters x n_directions]) -> (y, dy)``
        with y 6 x (n + 1) and dy (6 n_directions) x (n + 1): per instant, the
        6 x n_directions derivative matrix stacked column by column.
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    _check_variant(variant)
    n_steps, m = int(n_steps), int(n_directions)
    outputs = LAW_OUTPUTS[split_variant(variant)[0]]
    x, sens, r3 = ca.SX.sym("x", 6), ca.SX.sym("S", 6, m), ca.SX.sym("r3", 18)
    p, p_model, s, dt = (ca.SX.sym("p_plant", N_PARAMETERS), ca.SX.sym("p_model", N_PARAMETERS),
                         ca.SX.sym("s", N_SETTINGS), ca.SX.sym("dt"))
    directions = ca.SX.sym("directions", N_PARAMETERS, m)
    x_next = _step_expression(variant, x, r3, p, p_model, s, dt)
    sens_next = ca.jtimes(x_next, x, sens) + ca.jtimes(x_next, p, directions)
    step = ca.Function("rk4_sensitivity_step", [x, sens, r3, p, p_model, s, dt, directions], [x_next, sens_next],
                       _cse)
    r = ca.SX.sym("r", 6)
    y = outputs(x, r, p, p_model, s)
    dy = ca.jtimes(y, x, sens) + ca.jtimes(y, p, directions)
    output = ca.Function("rk4_sensitivity_output", [x, sens, r, p, p_model, s, directions], [y, ca.vec(dy)], _cse)

    x0, p_plant_mx = ca.MX.sym("x0", 6), ca.MX.sym("p_plant", N_PARAMETERS)
    p_model_mx, s_mx, dt_mx = ca.MX.sym("p_model", N_PARAMETERS), ca.MX.sym("s", N_SETTINGS), ca.MX.sym("dt")
    directions_mx = ca.MX.sym("directions", N_PARAMETERS, m)
    r_all = ca.MX.sym("r", 6, 2 * n_steps + 1)
    stages = ca.vertcat(r_all[:, 0:2 * n_steps:2], r_all[:, 1:2 * n_steps:2], r_all[:, 2:2 * n_steps + 1:2])
    x_traj, s_traj = step.mapaccum("rk4_sensitivity_steps", n_steps, 2)(
        x0, ca.MX.zeros(6, m), stages, p_plant_mx, p_model_mx, s_mx, dt_mx, directions_mx)
    x_all = ca.horzcat(x0, x_traj)
    s_all = ca.horzcat(ca.MX.zeros(6, m), s_traj)
    y_all, dy_all = output.map(n_steps + 1)(x_all, s_all, r_all[:, 0:2 * n_steps + 1:2], p_plant_mx, p_model_mx,
                                            s_mx, directions_mx)
    name = f"rk4_sensitivity{function_suffix(variant)}_{n_steps}_{m}"
    return ca.Function(name, [x0, r_all, p_plant_mx, p_model_mx, s_mx, dt_mx, directions_mx], [y_all, dy_all],
                       ["x0", "r", "p_plant", "p_model", "s", "dt", "directions"], ["y", "dy"])


def batched_rollout(rollout, n_batch, parallelization="serial", n_threads=1):
    """Map a roll-out over ``n_batch`` plant parameter vectors (one per column).

    The initial state, reference, model parameters, settings and step are
    shared; ``p_plant`` is ``n_parameters x n_batch`` and the outputs are the
    per-vector results stacked horizontally.
    """
    if parallelization == "serial":
        return rollout.map(f"{rollout.name()}_x{n_batch}", "serial", n_batch, [0, 1, 3, 4, 5], [])
    return rollout.map(f"{rollout.name()}_x{n_batch}", parallelization, n_batch, [0, 1, 3, 4, 5], [],
                       {"max_num_threads": n_threads} if parallelization == "thread" else {})


def cvodes_integrator(t_grid, abstol=1e-12, reltol=1e-10, law=DEFAULT_LAW):
    """Adaptive CVODES integrator of the closed loop, for verification.

    The reference enters through a time-dependent parameter: the caller's
    reference function is sampled as the integrator's input ``r``.  Here the
    reference is itself an expression of t, passed as a ``casadi.Function``.

    Parameters
    ----------
    t_grid : sequence of float
        Output times (the first is the start time).
    abstol, reltol : float
        CVODES tolerances.
    law : str
        The control law (`law_name`).

    Returns
    -------
    callable
        ``make(reference) -> casadi.Function`` where ``reference`` maps t to the
        6-vector r(t); the result maps (x0, p_plant, p_model, s) to x on t_grid.
    """
    t_grid = [float(t) for t in t_grid]

    def make(reference):
        x, t = ca.MX.sym("x", 6), ca.MX.sym("t")
        p_plant, p_model, s = (ca.MX.sym(n, k) for n, k in
                               (("p_plant", N_PARAMETERS), ("p_model", N_PARAMETERS), ("s", N_SETTINGS)))
        params = ca.vertcat(p_plant, p_model, s)
        dae = {"x": x, "t": t, "p": params,
               "ode": LAW_CLOSED_LOOPS[law](x, reference(t), p_plant, p_model, s)}
        opts = {"abstol": abstol, "reltol": reltol, "max_num_steps": 200000}
        integrator = ca.integrator("closed_loop_cvodes", "cvodes", dae, t_grid[0], t_grid[1:], opts)
        x0 = ca.MX.sym("x0", 6)
        out = integrator(x0=x0, p=params)["xf"]
        return ca.Function("closed_loop_cvodes_run", [x0, p_plant, p_model, s],
                           [ca.horzcat(x0, out)], ["x0", "p_plant", "p_model", "s"], ["x"])

    return make
