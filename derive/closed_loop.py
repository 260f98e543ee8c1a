"""Computed-torque control with a PID outer loop (Eqs. 15-17).

The inner loop uses the MODEL's reduced dynamics (M_t, C_t, G_t and friction
evaluated with the model parameter vector, e.g. the nominal one, its payload
and its gravity); the plant runs on its own parameter vector.  The outer loop
(Eq. 17) is

    w = K_P e + K_D e' + K_I int(e) dt  [+ theta_a^d'' with acceleration feed-forward],

and the torque is tau_a = M_t_hat w + C_t_hat theta_a' + G_t_hat + f_a_hat
(Eq. 15 with gravity compensation).  Where the plant equals the model, the
plant's M_t theta_a'' + C_t theta_a' + G_t + f_a = tau_a gives theta_a'' = w.
"""

import sympy as sp

#: Model-side reduced matrices and friction, as symbols filled in by the caller.
mass_model = sp.Matrix(2, 2, sp.symbols("Mh11 Mh12 Mh21 Mh22", real=True))
coriolis_model = sp.Matrix(2, 2, sp.symbols("Ch11 Ch12 Ch21 Ch22", real=True))
friction_model = sp.Matrix(sp.symbols("fh1 fh2", real=True))
gravity_model = sp.Matrix(sp.symbols("Gh1 Gh2", real=True))

error = sp.Matrix(sp.symbols("e1 e2", real=True))
error_rate = sp.Matrix(sp.symbols("de1 de2", real=True))
error_integral = sp.Matrix(sp.symbols("ie1 ie2", real=True))
reference_acceleration = sp.Matrix(sp.symbols("ddqd1 ddqd2", real=True))
velocity = sp.Matrix(sp.symbols("dqa1 dqa2", real=True))

k_p, k_d, k_i = sp.symbols("k_p k_d k_i", real=True)
#: 1 with acceleration feed-forward, 0 for Eq. 17 as printed.
feedforward = sp.Symbol("feedforward", real=True)
omega_r, xi = sp.symbols("omega_r xi", positive=True)


def pid_gains():
    """Gains placing the closed-loop poles at (s + w_r)(s^2 + 2 xi w_r s + w_r^2).

    Returns
    -------
    (sympy.Expr, sympy.Expr, sympy.Expr)
        k_P = (1 + 2 xi) w_r^2, k_D = (1 + 2 xi) w_r, k_I = w_r^3 (Sec. II-D).
    """
    return (1 + 2 * xi) * omega_r ** 2, (1 + 2 * xi) * omega_r, omega_r ** 3


def outer_loop():
    """The new input w_c of Eq. 17 (with the optional feed-forward term)."""
    return (k_p * error + k_d * error_rate + k_i * error_integral
            + feedforward * reference_acceleration)


def control_torque():
    """tau_a = M_t_hat w_c + C_t_hat theta_a' + G_t_hat + f_a_hat (Eq. 15 with gravity compensation)."""
    return mass_model * outer_loop() + coriolis_model * velocity + gravity_model + friction_model
