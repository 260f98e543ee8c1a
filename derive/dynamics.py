"""Dynamics of the five-bar by Lagrange's equations (Eqs. 1-14).

Each chain's Lagrangian is built from the centre-of-mass positions of Sec. II-A
and passed through sympy.physics.mechanics.LagrangesMethod; M_i is its mass
matrix and C_i the Christoffel form of its velocity terms (the form printed as
Eq. 6).  The chains are assembled into the 4x4 M and C of Eq. 7 in the order
theta = (theta_a1, theta_a2, theta_p1, theta_p2), and reduced to the active
joints by M_t = Psi^T M Psi, C_t = Psi^T M dPsi/dt + Psi^T C Psi (Eq. 14).
"""

from functools import lru_cache

import sympy as sp
from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

from derive import kinematics as kin
from derive.parameters import chain_symbols, coulomb_smoothing

t = dynamicsymbols._t

#: Entries of J and dJ/dt as symbols: the generated code computes them by 2x2 solves.
J = sp.Matrix(2, 2, sp.symbols("J11 J12 J21 J22", real=True))
dJ = sp.Matrix(2, 2, sp.symbols("dJ11 dJ12 dJ21 dJ22", real=True))


def chain_lagrangian(chain):
    """Kinetic energy (= Lagrangian, no gravity in the plane) of chain i.

    Returns
    -------
    (sympy.Expr, (Function, Function))
        L_i in the dynamic symbols theta_ai(t), theta_pi(t), and those symbols.
    """
    s = chain_symbols(chain)
    theta_a, theta_p = dynamicsymbols(f"theta_a{chain} theta_p{chain}")
    x_c1, y_c1 = s["r1"] * sp.cos(theta_a), s["r1"] * sp.sin(theta_a)
    x_c2 = s["l1"] * sp.cos(theta_a) + s["r2"] * sp.cos(theta_p)
    y_c2 = s["l1"] * sp.sin(theta_a) + s["r2"] * sp.sin(theta_p)
    k1 = (s["I1"] * theta_a.diff(t) ** 2
          + s["m1"] * (x_c1.diff(t) ** 2 + y_c1.diff(t) ** 2)) / 2
    k2 = (s["I2"] * theta_p.diff(t) ** 2
          + s["m2"] * (x_c2.diff(t) ** 2 + y_c2.diff(t) ** 2)) / 2
    return k1 + k2, (theta_a, theta_p)


def christoffel_coriolis(mass, coords, rates):
    """C with C_kj = sum_i Gamma_ijk rate_i, Gamma from the mass matrix."""
    n = len(coords)
    return sp.Matrix(n, n, lambda k, j: sp.Rational(1, 2) * sum(
        (sp.diff(mass[k, j], coords[i]) + sp.diff(mass[k, i], coords[j])
         - sp.diff(mass[i, j], coords[k])) * rates[i] for i in range(n)))


@lru_cache(maxsize=None)
def chain_dynamics(chain):
    """M_i and C_i of Eq. 6 for chain i, in (theta_ai, theta_pi).

    Returns
    -------
    dict
        ``mass`` and ``coriolis`` in the plain symbols of ``derive.kinematics``,
        and ``lagrange_rhs``: the Euler-Lagrange left-hand side
        d/dt dL/dtheta' - dL/dtheta from LagrangesMethod, in the same symbols
        with ``ddqa_i, ddqp_i`` for the accelerations.
    """
    lagrangian, (theta_a, theta_p) = chain_lagrangian(chain)
    method = LagrangesMethod(lagrangian, [theta_a, theta_p])
    equations = method.form_lagranges_equations()
    i = chain - 1
    acc = sp.symbols(f"ddqa{chain} ddqp{chain}", real=True)
    plain = {theta_a.diff(t, 2): acc[0], theta_p.diff(t, 2): acc[1]}
    plain.update({theta_a.diff(t): kin.dqa[i], theta_p.diff(t): kin.dqp[i]})
    plain.update({theta_a: kin.qa[i], theta_p: kin.qp[i]})

    def to_plain(expr):
        return sp.simplify(expr.subs(plain))

    mass = method.mass_matrix.applyfunc(to_plain)
    coords = (kin.qa[i], kin.qp[i])
    rates = (kin.dqa[i], kin.dqp[i])
    coriolis = christoffel_coriolis(mass, coords, rates).applyfunc(sp.simplify)
    return {"mass": mass, "coriolis": coriolis,
            "lagrange_rhs": equations.applyfunc(to_plain), "accelerations": acc}


@lru_cache(maxsize=None)
def coupled_dynamics():
    """The 4x4 M(theta) and C(theta, theta') of Eq. 7, order (a1, a2, p1, p2)."""
    index = ((0, 2), (1, 3))
    mass, coriolis = sp.zeros(4, 4), sp.zeros(4, 4)
    for chain in (1, 2):
        d = chain_dynamics(chain)
        rows = index[chain - 1]
        for r in range(2):
            for c in range(2):
                mass[rows[r], rows[c]] = d["mass"][r, c]
                coriolis[rows[r], rows[c]] = d["coriolis"][r, c]
    return mass, coriolis


def reduced_dynamics(jacobian=J, jacobian_rate=dJ):
    """M_t and C_t of Eq. 14 for a given J and dJ/dt.

    With the default arguments, J and dJ/dt are the symbols ``J``, ``dJ``
    (solved for numerically by the generated code) and C is evaluated at
    theta_p' = ``kinematics.dqp``, which the caller sets to J theta_a'.
    """
    mass, coriolis = coupled_dynamics()
    psi = kin.psi(jacobian)
    psi_rate = kin.psi_rate(jacobian_rate)
    mass_t = (psi.T * mass * psi).applyfunc(sp.expand)
    coriolis_t = (psi.T * mass * psi_rate + psi.T * coriolis * psi).applyfunc(sp.expand)
    return mass_t, coriolis_t


#: gamma = (dJ/dt) theta_a' as symbols (solved for by the generated code).
gamma = sp.Matrix(sp.symbols("gamma1 gamma2", real=True))


def reduced_mass(jacobian=J):
    """M_t = Psi^T M Psi (Eq. 14), unexpanded."""
    mass, _ = coupled_dynamics()
    psi = kin.psi(jacobian)
    return psi.T * mass * psi


def reduced_velocity_terms(jacobian=J, bias=gamma):
    """C_t theta_a' = Psi^T (M [0; gamma] + C theta'), with gamma = (dJ/dt) theta_a'.

    Equal to ``reduced_dynamics()[1] * dqa`` where theta_p' = J theta_a', at a
    fraction of the cost: the integrators use this form.
    """
    mass, coriolis = coupled_dynamics()
    psi = kin.psi(jacobian)
    return psi.T * (mass * sp.Matrix.vstack(sp.zeros(2, 1), bias) + coriolis * kin.dq)


def coulomb_sign(velocity):
    """The sign in the Coulomb term: tanh(v / eps), or sign(v) where eps = 0."""
    return sp.Function("coulomb_sign")(velocity, coulomb_smoothing)


def active_friction():
    """f_a of Eq. 8: v_i theta_ai' + d_i sign(theta_ai'), sign smoothed by eps."""
    return sp.Matrix([chain_symbols(c)["v"] * kin.dqa[c - 1]
                      + chain_symbols(c)["d"] * coulomb_sign(kin.dqa[c - 1]) for c in (1, 2)])
