"""The control laws past computed torque: feed-forward, joint PID, passivity (Slotine-Li), sliding mode.

Each law is the torque tau_a in terms of the MODEL's quantities, given as
symbols that the generated code fills in with the controller's own parameter
vector (its payload and gravity included), as ``derive.closed_loop`` does for
computed torque.  Notation: e = theta_d - theta_a, e' its rate, z = int e dt;
M^, h^ = C^ theta_a' + G^ and f^(v) = v^ v + d^ tanh(v / eps) are the model's
reduced inertia, Coriolis-and-gravity and friction (Eq. 14, Eq. 8).

- ``feedforward``: the model's inverse dynamics along the reference, the
  loop gains scaled by the model's inertia there,
  tau = M^(theta_d) (theta_d'' + K_P e + K_D e' + K_I z) + h^(theta_d, theta_d') + f^(theta_d').
- ``pid``: decentralised joint PID, tau = D (K_P e + K_D e' + K_I z) + G^(theta) + f^(theta'),
  D = diag(M^(theta_d(0))).
- ``passivity``: theta_r' = theta_d' + lambda e, theta_r'' = theta_d'' + lambda e', s = e' + lambda e,
  tau = M^ theta_r'' + C^(theta, theta') theta_r' + G^ + f^(theta') + K M^ s with K = 2 xi omega_r
  and C^ the Christoffel matrix of M^.
- ``sliding_mode``: the passivity law plus k_s sat(s / phi), joint by joint.

The compensations that a law drops (``friction_compensation = false`` in every
law, ``gravity_compensation = false`` in ``pid``) are zero vectors passed for
f^ and G^ by the generated code.

The Christoffel matrix enters the passivity laws only through the product
c = C^(theta, theta') theta_r'.  Its symbols of the first kind,
Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2, are symmetric in
(j, k), so Gamma(a, b)_i = sum_jk Gamma_ijk a_k b_j is a symmetric bilinear
form whose diagonal Gamma(v, v) is the velocity term Q(v) = C_t(theta, v) v of
the reduced dynamics (unique, whatever factorisation C_t of Eq. 14 has).  By
polarisation, Gamma(a, b) = (Q(a + b) - Q(a - b)) / 4: the product is exact
from two evaluations of the velocity terms, and ``christoffel_product`` is
that identity.  With it, M^' - 2 C^ is skew-symmetric, the property the
passivity law's stability proof rests on (checked in the tests against the
Christoffel matrix formed by automatic differentiation of M^).
"""

import sympy as sp

from derive import closed_loop as ctl

KINDS = ("computed_torque", "feedforward", "pid", "passivity", "sliding_mode")

#: Model-side quantities as symbols, filled in by the generated code.
mass_reference = sp.Matrix(2, 2, sp.symbols("Mr11 Mr12 Mr21 Mr22", real=True))
bias_reference = sp.Matrix(sp.symbols("hr1 hr2", real=True))
friction_reference = sp.Matrix(sp.symbols("fr1 fr2", real=True))
joint_inertia = sp.Matrix(sp.symbols("D1 D2", positive=True))
christoffel = sp.Matrix(sp.symbols("c1 c2", real=True))
velocity_terms_sum = sp.Matrix(sp.symbols("Qp1 Qp2", real=True))
velocity_terms_difference = sp.Matrix(sp.symbols("Qm1 Qm2", real=True))
reference_velocity = sp.Matrix(sp.symbols("dqd1 dqd2", real=True))

#: lambda (1/s), the gain K of the sliding variable (1/s), k_s per joint (N m), phi (rad/s).
slope, damping = sp.symbols("lambda_s k_s_damping", positive=True)
switching_gain = sp.Matrix(sp.symbols("k_s1 k_s2", nonnegative=True))
boundary_layer = sp.Symbol("phi", positive=True)


def saturation(value):
    """sat(x) = x clipped to [-1, 1] (printed as CasADi's fmin and fmax)."""
    return sp.Function("saturation")(value)


def pid_error_terms():
    """K_P e + K_D e' + K_I z, the PID part the feed-forward and joint PID laws share."""
    return ctl.k_p * ctl.error + ctl.k_d * ctl.error_rate + ctl.k_i * ctl.error_integral


def feedforward_torque():
    """tau = M^(theta_d) (theta_d'' + K_P e + K_D e' + K_I z) + h^(theta_d, theta_d') + f^(theta_d')."""
    return mass_reference * (ctl.reference_acceleration + pid_error_terms()) + bias_reference + friction_reference


def pid_torque():
    """tau = D (K_P e + K_D e' + K_I z) + G^(theta) + f^(theta'), D the diagonal of M^(theta_d(0))."""
    return sp.diag(*joint_inertia) * pid_error_terms() + ctl.gravity_model + ctl.friction_model


def passivity_reference():
    """theta_r' = theta_d' + lambda e and the sliding variable s = e' + lambda e (Slotine-Li)."""
    return reference_velocity + slope * ctl.error, ctl.error_rate + slope * ctl.error


def passivity_torque():
    """tau = M^ theta_r'' + c + G^ + f^ + K M^ s, theta_r'' = theta_d'' + lambda e', c = C^ theta_r'."""
    _, sliding = passivity_reference()
    reference_rate = ctl.reference_acceleration + slope * ctl.error_rate
    return (ctl.mass_model * (reference_rate + damping * sliding) + christoffel + ctl.gravity_model
            + ctl.friction_model)


def sliding_mode_torque():
    """The passivity law plus k_s sat(s / phi) per joint."""
    _, sliding = passivity_reference()
    switching = sp.Matrix([switching_gain[i] * saturation(sliding[i] / boundary_layer) for i in range(2)])
    return passivity_torque() + switching


def christoffel_product():
    """C^(theta, theta') theta_r' = (Q(theta' + theta_r') - Q(theta' - theta_r')) / 4 (polarisation, see above)."""
    return (velocity_terms_sum - velocity_terms_difference) / 4
