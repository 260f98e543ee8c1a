"""Kinematics of the five-bar: loop closure, closed-form forward and inverse
kinematics, the passive-joint Jacobian J, Psi = [I; J] and singularity measures.

Joint coordinates are theta = (theta_a1, theta_a2, theta_p1, theta_p2); the
passive angles are absolute (measured from the x axis).  The assembly mode is
the one of docs/model.md: P lies below the line B1 B2.  The working mode: B1 lies
to the left of the line A1 -> P, B2 to the right of the line A2 -> P.
"""

import sympy as sp

from derive.parameters import SYMBOLS

S = SYMBOLS

#: Active and passive joint angles as plain symbols (for code generation).
qa = sp.Matrix(sp.symbols("qa1 qa2", real=True))
qp = sp.Matrix(sp.symbols("qp1 qp2", real=True))
dqa = sp.Matrix(sp.symbols("dqa1 dqa2", real=True))
dqp = sp.Matrix(sp.symbols("dqp1 dqp2", real=True))
#: End-effector coordinates P = (x_P, y_P).
xy = sp.Matrix(sp.symbols("xp yp", real=True))

q = sp.Matrix.vstack(qa, qp)
dq = sp.Matrix.vstack(dqa, dqp)

#: Elbow sign of each chain in the working mode: theta_ai = phi_i + sigma_i acos(...).
WORKING_MODE_ELBOW = (1, -1)


def elbow_point(chain, angle=None):
    """Position of the passive joint B_i for the active angle of chain i."""
    angle = qa[chain - 1] if angle is None else angle
    return sp.Matrix([S[f"xa_{chain}"] + S[f"l1_{chain}"] * sp.cos(angle),
                      S[f"l1_{chain}"] * sp.sin(angle)])


def loop_closure():
    """Loop-closure constraint h(theta) = 0 of Eq. 10 (P reached by both chains)."""
    return sp.Matrix([
        S["l1_1"] * sp.cos(qa[0]) + S["l2_1"] * sp.cos(qp[0]) + S["xa_1"]
        - S["l1_2"] * sp.cos(qa[1]) - S["l2_2"] * sp.cos(qp[1]) - S["xa_2"],
        S["l1_1"] * sp.sin(qa[0]) + S["l2_1"] * sp.sin(qp[0])
        - S["l1_2"] * sp.sin(qa[1]) - S["l2_2"] * sp.sin(qp[1]),
    ])


def constraint_jacobians():
    """Return (dh/dtheta_p, dh/dtheta_a), both 2x2."""
    h = loop_closure()
    return h.jacobian(qp), h.jacobian(qa)


def constraint_jacobian_rates():
    """Time derivatives of (dh/dtheta_p, dh/dtheta_a) along theta' = (dqa, dqp)."""
    hp, ha = constraint_jacobians()

    def rate(m):
        return sp.Matrix(m.shape[0], m.shape[1],
                         lambda i, j: sum(sp.diff(m[i, j], q[k]) * dq[k] for k in range(4)))

    return rate(hp), rate(ha)


def end_effector_of_chain(chain):
    """P computed along chain i from theta_ai and theta_pi."""
    return elbow_point(chain) + S[f"l2_{chain}"] * sp.Matrix([sp.cos(qp[chain - 1]),
                                                             sp.sin(qp[chain - 1])])


def forward_kinematics():
    """Closed-form forward kinematics in the assembly mode of docs/model.md.

    Returns
    -------
    (sympy.Matrix, sympy.Matrix)
        The absolute passive angles (theta_p1, theta_p2) and P = (x_P, y_P) as
        functions of the active angles and the parameters.  The expressions are
        real only where P is reachable (|B1 B2| within the distal links' reach).
    """
    b1, b2 = elbow_point(1), elbow_point(2)
    d = b2 - b1
    dist_sq = d[0] ** 2 + d[1] ** 2
    dist = sp.sqrt(dist_sq)
    along = (S["l2_1"] ** 2 - S["l2_2"] ** 2 + dist_sq) / (2 * dist)
    height = sp.sqrt(S["l2_1"] ** 2 - along ** 2)
    # (d_y, -d_x) is d turned clockwise: P below the line B1 -> B2.
    p = b1 + (along / dist) * d + (height / dist) * sp.Matrix([d[1], -d[0]])
    angles = sp.Matrix([sp.atan2(p[1] - b1[1], p[0] - b1[0]),
                        sp.atan2(p[1] - b2[1], p[0] - b2[0])])
    return angles, p


def inverse_kinematics():
    """Closed-form inverse kinematics P -> (theta_a1, theta_a2), working mode of docs/model.md.

    Returns
    -------
    (sympy.Matrix, sympy.Matrix)
        The active angles, and the cosines c_i whose arc-cosine they use; the
        point is reachable by chain i exactly where |c_i| <= 1.
    """
    angles, cosines = [], []
    for chain, sigma in zip((1, 2), WORKING_MODE_ELBOW):
        rho = xy - sp.Matrix([S[f"xa_{chain}"], 0])
        reach_sq = rho[0] ** 2 + rho[1] ** 2
        l1, l2 = S[f"l1_{chain}"], S[f"l2_{chain}"]
        c = (l1 ** 2 + reach_sq - l2 ** 2) / (2 * l1 * sp.sqrt(reach_sq))
        angles.append(sp.atan2(rho[1], rho[0]) + sigma * sp.acos(c))
        cosines.append(c)
    return sp.Matrix(angles), sp.Matrix(cosines)


def singularity_measures():
    """Signed, dimensionless distances to singularity; all positive in the working mode.

    Returns
    -------
    sympy.Matrix
        ``[sin(theta_p1 - theta_p2), sin(theta_a1 - theta_p1), sin(theta_p2 - theta_a2)]``.
        The first is det(dh/dtheta_p) / (l2_1 l2_2): zero where the distal links
        align (parallel-type singularity).  The others vanish where chain i is
        stretched or folded (serial-type); their signs are the elbow modes.
    """
    return sp.Matrix([sp.sin(qp[0] - qp[1]),
                      sp.sin(qa[0] - qp[0]),
                      sp.sin(qp[1] - qa[1])])


def psi(jacobian):
    """Psi = d theta / d theta_a = [I; J] (4x2) for a given 2x2 J."""
    return sp.Matrix.vstack(sp.eye(2), jacobian)


def psi_rate(jacobian_rate):
    """d/dt Psi = [0; d/dt J] (4x2)."""
    return sp.Matrix.vstack(sp.zeros(2, 2), jacobian_rate)


#: cos and sin of every joint angle, as symbols: the generated code computes the
#: passive ones algebraically from P (no atan2, sin or cos in the dynamics).
cos_q = sp.Matrix(sp.symbols("c_qa1 c_qa2 c_qp1 c_qp2", real=True))
sin_q = sp.Matrix(sp.symbols("s_qa1 s_qa2 s_qp1 s_qp2", real=True))


def in_trig_symbols(expr):
    """Rewrite an expression of the angles q in the symbols ``cos_q``, ``sin_q``.

    Sines and cosines of sums and differences are expanded first; an angle
    left outside a sine or cosine is an error.
    """
    expanded = sp.expand_trig(sp.sympify(expr))
    mapping = {}
    for angle, c, s in zip(q, cos_q, sin_q):
        mapping[sp.cos(angle)] = c
        mapping[sp.sin(angle)] = s
    result = expanded.xreplace(mapping)
    leftover = result.free_symbols & set(q)
    if leftover:
        raise ValueError(f"angles outside sin/cos remain: {sorted(map(str, leftover))}")
    return result


def forward_kinematics_trig():
    """Forward kinematics as cos/sin of the passive angles and P (no atan2).

    Returns
    -------
    (sympy.Matrix, sympy.Matrix, sympy.Matrix)
        cos(theta_p), sin(theta_p) and P, in ``cos_q[:2]``, ``sin_q[:2]`` and the parameters.
    """
    _, p = forward_kinematics()
    p = p.applyfunc(in_trig_symbols)
    cos_p, sin_p = [], []
    for chain in (1, 2):
        b = elbow_point(chain).applyfunc(in_trig_symbols)
        cos_p.append((p[0] - b[0]) / S[f"l2_{chain}"])
        sin_p.append((p[1] - b[1]) / S[f"l2_{chain}"])
    return sp.Matrix(cos_p), sp.Matrix(sin_p), p


def constraint_bias():
    """(d/dt dh/dtheta) theta': the velocity-quadratic part of h'' = 0.

    With it, theta_p'' = J theta_a'' + gamma and gamma = -(dh/dtheta_p)^-1 times
    this vector; gamma equals (dJ/dt) theta_a'.
    """
    dhp, dha = constraint_jacobian_rates()
    return (dhp * dqp + dha * dqa).applyfunc(sp.expand)
