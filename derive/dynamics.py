"""Dynamics of the five-bar by Lagrange's equations (Eqs. 1-14), with a payload and gravity.

Each chain's Lagrangian L_i = T_i - V_i is built from the centre-of-mass
positions of Sec. II-A and passed through sympy.physics.mechanics.LagrangesMethod;
M_i is its mass matrix, C_i the Christoffel form of its velocity terms (the form
printed as Eq. 6) and G_i = dV_i/dtheta its gravity vector (what is left of the
equations at zero velocity and acceleration).  The chains are assembled into
the 4x4 M, C and the 4-vector G of Eq. 7 in the order
theta = (theta_a1, theta_a2, theta_p1, theta_p2), and reduced to the active
joints by M_t = Psi^T M Psi, C_t = Psi^T M dPsi/dt + Psi^T C Psi, G_t = Psi^T G
(Eq. 14 extended): M_t theta_a'' + C_t theta_a' + G_t + f_a = tau_a.

The payload is a point mass m_payload at P.  P is the end of the distal link of
both chains; the payload is assigned to chain 1 (``PAYLOAD_CHAIN``), at
x_P = x_a1 + l1_1 cos(theta_a1) + l2_1 cos(theta_p1) (and y_P likewise).  Where
the loop closure h(theta) = 0 holds, this is P, and its velocity is P' whatever
chain it is computed along, so the reduced M_t, C_t theta_a' and G_t are exact
on the constraint manifold; off it (the 4x4 M, C, G) they carry the payload in
chain 1's block only.  Gravity (g_x, g_y) lies in the plane of the robot; the
potential of a body of mass m at r is -m g . r.

The integrators' blocks take two constants of the payload's chain as symbols
(``coupling``), computed once per parameter vector: Eq. 6's gamma,
l1_1 (m2_1 r2_1 + m_payload l2_1), and the payload's share m_payload l1_1^2 of
alpha.  The payload then costs a few additions, and with m_payload = 0 (and
g = 0, where the terms of G vanish) the blocks compute what they computed
before the payload and gravity existed, to the bit.
"""

from functools import lru_cache

import sympy as sp
from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

from derive import kinematics as kin
from derive.parameters import chain_symbols, coulomb_smoothing, payload_symbols

t = dynamicsymbols._t

#: The chain whose distal link carries the payload in the per-chain Lagrangians.
PAYLOAD_CHAIN = 1

#: Entries of J and dJ/dt as symbols: the generated code computes them by 2x2 solves.
J = sp.Matrix(2, 2, sp.symbols("J11 J12 J21 J22", real=True))
dJ = sp.Matrix(2, 2, sp.symbols("dJ11 dJ12 dJ21 dJ22", real=True))


def chain_bodies(chain):
    """The bodies of chain i: its two links and, on ``PAYLOAD_CHAIN``, the payload.

    Returns
    -------
    (list of (sympy.Expr, sympy.Expr, sympy.Matrix, sympy.Expr), (Function, Function))
        Per body its mass, its inertia about its centre of mass, the absolute
        position of that centre and its angle (the payload is a point: inertia 0),
        in the dynamic symbols theta_ai(t), theta_pi(t); and those symbols.
    """
    s = chain_symbols(chain)
    theta_a, theta_p = dynamicsymbols(f"theta_a{chain} theta_p{chain}")
    along_a = sp.Matrix([sp.cos(theta_a), sp.sin(theta_a)])
    along_p = sp.Matrix([sp.cos(theta_p), sp.sin(theta_p)])
    joint_a = sp.Matrix([s["xa"], 0])
    bodies = [(s["m1"], s["I1"], joint_a + s["r1"] * along_a, theta_a),
              (s["m2"], s["I2"], joint_a + s["l1"] * along_a + s["r2"] * along_p, theta_p)]
    if chain == PAYLOAD_CHAIN:
        payload = payload_symbols()["m_payload"]
        bodies.append((payload, sp.S.Zero, joint_a + s["l1"] * along_a + s["l2"] * along_p, theta_p))
    return bodies, (theta_a, theta_p)


def chain_energies(chain):
    """Kinetic and potential energy of chain i (the payload included on ``PAYLOAD_CHAIN``).

    Returns
    -------
    (sympy.Expr, sympy.Expr, (Function, Function))
        T_i, V_i = -sum m g . r_c over the chain's bodies, and the dynamic
        symbols theta_ai(t), theta_pi(t) they are written in.
    """
    bodies, coordinates = chain_bodies(chain)
    gravity = payload_symbols()["g"]
    kinetic, potential = sp.S.Zero, sp.S.Zero
    for mass, inertia, position, angle in bodies:
        velocity = position.diff(t)
        kinetic += (inertia * angle.diff(t) ** 2 + mass * (velocity.T * velocity)[0, 0]) / 2
        potential -= mass * (gravity.T * position)[0, 0]
    return kinetic, potential, coordinates


def chain_lagrangian(chain):
    """The Lagrangian L_i = T_i - V_i of chain i.

    Returns
    -------
    (sympy.Expr, (Function, Function))
        L_i in the dynamic symbols theta_ai(t), theta_pi(t), and those symbols.
    """
    kinetic, potential, coordinates = chain_energies(chain)
    return kinetic - potential, coordinates


def christoffel_coriolis(mass, coords, rates):
    """C with C_kj = sum_i Gamma_ijk rate_i, Gamma from the mass matrix."""
    n = len(coords)
    return sp.Matrix(n, n, lambda k, j: sp.Rational(1, 2) * sum(
        (sp.diff(mass[k, j], coords[i]) + sp.diff(mass[k, i], coords[j])
         - sp.diff(mass[i, j], coords[k])) * rates[i] for i in range(n)))


@lru_cache(maxsize=None)
def chain_dynamics(chain):
    """M_i, C_i (Eq. 6, with the payload on ``PAYLOAD_CHAIN``) and G_i for chain i, in (theta_ai, theta_pi).

    Returns
    -------
    dict
        ``mass``, ``coriolis`` and ``gravity`` in the plain symbols of
        ``derive.kinematics``, and ``lagrange_rhs``: the Euler-Lagrange
        left-hand side d/dt dL/dtheta' - dL/dtheta from LagrangesMethod, in the
        same symbols with ``ddqa_i, ddqp_i`` (``accelerations``) for the
        accelerations; it equals mass * acc + coriolis * rates + gravity.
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
    lagrange_rhs = equations.applyfunc(to_plain)
    at_rest = {symbol: 0 for symbol in acc + rates}
    gravity = lagrange_rhs.subs(at_rest).applyfunc(sp.factor)
    return {"mass": mass, "coriolis": coriolis, "gravity": gravity,
            "lagrange_rhs": lagrange_rhs, "accelerations": acc}


#: Two constants of ``PAYLOAD_CHAIN``'s Eq. 6 as symbols (see `payload_chain_constants`):
#: gamma with the payload, and the payload's share m_payload l1^2 of alpha.
coupling = sp.Matrix(sp.symbols("gamma_c alpha_c", real=True))


def payload_chain_constants():
    """The values of ``coupling``: gamma = l1 (m2 r2 + m_payload l2) and m_payload l1^2 of ``PAYLOAD_CHAIN``.

    gamma is written as the sum l1 m2 r2 + l1 l2 m_payload, so that with
    m_payload = 0 it is l1 m2 r2 to the bit, the product the blocks computed
    before the payload existed.
    """
    s = chain_symbols(PAYLOAD_CHAIN)
    payload = payload_symbols()["m_payload"]
    return sp.Matrix([s["l1"] * s["m2"] * s["r2"] + s["l1"] * s["l2"] * payload, payload * s["l1"] ** 2])


def opaque_coupling(expr):
    """Write ``PAYLOAD_CHAIN``'s l1 (m2 r2 + m_payload l2) and m_payload l1^2 as the symbols ``coupling``."""
    s = chain_symbols(PAYLOAD_CHAIN)
    payload = payload_symbols()["m_payload"]
    factored = s["l1"] * (s["l2"] * payload + s["m2"] * s["r2"])
    return sp.sympify(expr).subs(factored, coupling[0]).subs(payload * s["l1"] ** 2, coupling[1])


@lru_cache(maxsize=None)
def coupled_dynamics(coupling_symbol=False):
    """The 4x4 M(theta) and C(theta, theta') of Eq. 7, order (a1, a2, p1, p2).

    Parameters
    ----------
    coupling_symbol : bool
        Write ``PAYLOAD_CHAIN``'s gamma and payload share of alpha as the symbols ``coupling``.
    """
    index = ((0, 2), (1, 3))
    mass, coriolis = sp.zeros(4, 4), sp.zeros(4, 4)
    for chain in (1, 2):
        d = chain_dynamics(chain)
        rows = index[chain - 1]
        for r in range(2):
            for c in range(2):
                mass[rows[r], rows[c]] = d["mass"][r, c]
                coriolis[rows[r], rows[c]] = d["coriolis"][r, c]
    if coupling_symbol:
        mass, coriolis = mass.applyfunc(opaque_coupling), coriolis.applyfunc(opaque_coupling)
    return mass, coriolis


@lru_cache(maxsize=None)
def coupled_gravity():
    """The 4-vector G(theta) = dV/dtheta, order (a1, a2, p1, p2), assembled as M and C are."""
    index = ((0, 2), (1, 3))
    gravity = sp.zeros(4, 1)
    for chain in (1, 2):
        for r, row in enumerate(index[chain - 1]):
            gravity[row] = chain_dynamics(chain)["gravity"][r]
    return gravity


def reduced_gravity(jacobian=J):
    """G_t = Psi^T G (Eq. 14 extended) for a given J."""
    return kin.psi(jacobian).T * coupled_gravity()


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


def reduced_mass(jacobian=J, coupling_symbol=False):
    """M_t = Psi^T M Psi (Eq. 14), unexpanded; ``coupling_symbol`` as in `coupled_dynamics`."""
    mass, _ = coupled_dynamics(coupling_symbol)
    psi = kin.psi(jacobian)
    return psi.T * mass * psi


def reduced_velocity_terms(jacobian=J, bias=gamma, coupling_symbol=False):
    """C_t theta_a' = Psi^T (M [0; gamma] + C theta'), with gamma = (dJ/dt) theta_a'.

    Equal to ``reduced_dynamics()[1] * dqa`` where theta_p' = J theta_a', at a
    fraction of the cost: the integrators use this form.  ``coupling_symbol``
    as in `coupled_dynamics`.
    """
    mass, coriolis = coupled_dynamics(coupling_symbol)
    psi = kin.psi(jacobian)
    return psi.T * (mass * sp.Matrix.vstack(sp.zeros(2, 1), bias) + coriolis * kin.dq)


def reduced_bias_terms(jacobian=J, bias=gamma, coupling_symbol=False):
    """C_t theta_a' + G_t = Psi^T (M [0; gamma] + C theta' + G), with gamma = (dJ/dt) theta_a'.

    `reduced_velocity_terms` and `reduced_gravity` with one product by Psi^T:
    what the integrators subtract from the torque.
    """
    mass, coriolis = coupled_dynamics(coupling_symbol)
    psi = kin.psi(jacobian)
    return psi.T * (mass * sp.Matrix.vstack(sp.zeros(2, 1), bias) + coriolis * kin.dq + coupled_gravity())


def coulomb_sign(velocity):
    """The sign in the Coulomb term: tanh(v / eps), or sign(v) where eps = 0."""
    return sp.Function("coulomb_sign")(velocity, coulomb_smoothing)


def active_friction():
    """f_a of Eq. 8: v_i theta_ai' + d_i sign(theta_ai'), sign smoothed by eps."""
    return sp.Matrix([chain_symbols(c)["v"] * kin.dqa[c - 1]
                      + chain_symbols(c)["d"] * coulomb_sign(kin.dqa[c - 1]) for c in (1, 2)])
