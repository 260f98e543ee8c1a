# Written by `make derive` from derive/; do not edit by hand.
"""CSE'd expressions of the five-bar model, printed from derive/ by sympy."""

from casadi import (acos, atan2, blockcat, cos, fmax, fmin, if_else, sign, sin,  # noqa: F401
                    sqrt, tanh, vertcat)


def _coulomb_sign(velocity, eps):
    """tanh(velocity / eps) for eps > 0, sign(velocity) for eps = 0."""
    return if_else(eps > 0, tanh(velocity / fmax(eps, 1e-300)), sign(velocity))


def _saturation(value):
    """value clipped to [-1, 1]."""
    return fmin(fmax(value, -1), 1)


def forward_kinematics(qa, p):
    """Absolute passive angles and P from the active angles (assembly mode of docs/model.md)."""
    qa1 = qa[0]
    qa2 = qa[1]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    xa_1 = p[16]
    xa_2 = p[17]
    x0 = l1_1*sin(qa1)
    x1 = -l1_2*sin(qa2) + x0
    x2 = -x1
    x3 = l1_1*cos(qa1) + xa_1
    x4 = -l1_2*cos(qa2) + x3 - xa_2
    x5 = -x4
    x6 = x2**2 + x5**2
    x7 = 1/x6
    x8 = l2_1**2
    x9 = -l2_2**2 + x6 + x8
    x10 = (1/2)*x7*x9
    x11 = sqrt(-1/4*x7*x9**2 + x8)/sqrt(x6)
    x12 = x10*x2 + x11*x4
    x13 = x10*x5 + x11*x2
    return (vertcat(atan2(x12, x13), atan2(x1 + x12, x13 + x4)), vertcat(x13 + x3, x0 + x12))


def forward_kinematics_trig(cqa, sqa, p):
    """cos and sin of the passive angles, and P, from cos and sin of the active ones."""
    c_qa1 = cqa[0]
    c_qa2 = cqa[1]
    s_qa1 = sqa[0]
    s_qa2 = sqa[1]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    xa_1 = p[16]
    xa_2 = p[17]
    x0 = 1/l2_1
    x1 = c_qa1*l1_1 + xa_1
    x2 = -c_qa2*l1_2 + x1 - xa_2
    x3 = -x2
    x4 = l1_1*s_qa1
    x5 = -l1_2*s_qa2 + x4
    x6 = -x5
    x7 = x3**2 + x6**2
    x8 = 1/x7
    x9 = l2_1**2
    x10 = -l2_2**2 + x7 + x9
    x11 = (1/2)*x10*x8
    x12 = sqrt(-1/4*x10**2*x8 + x9)/sqrt(x7)
    x13 = x11*x3 + x12*x6
    x14 = 1/l2_2
    x15 = x11*x6 + x12*x2
    return (vertcat(x0*x13, x14*(x13 + x2)), vertcat(x0*x15, x14*(x15 + x5)), vertcat(x1 + x13, x15 + x4))


def inverse_kinematics(xy, p):
    """Active angles of P (working mode of docs/model.md), cosines c_i of their arc-cosines."""
    xp = xy[0]
    yp = xy[1]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    xa_1 = p[16]
    xa_2 = p[17]
    x0 = -xp
    x1 = -x0 - xa_1
    x2 = yp**2
    x3 = x1**2 + x2
    x4 = (1/2)*(l1_1**2 - l2_1**2 + x3)/(l1_1*sqrt(x3))
    x5 = -x0 - xa_2
    x6 = x2 + x5**2
    x7 = (1/2)*(l1_2**2 - l2_2**2 + x6)/(l1_2*sqrt(x6))
    return (vertcat(acos(x4) + atan2(yp, x1), -acos(x7) + atan2(yp, x5)), vertcat(x4, x7))


def loop_closure(q, p):
    """Loop-closure residual h(theta) of Eq. 10."""
    qa1 = q[0]
    qa2 = q[1]
    qp1 = q[2]
    qp2 = q[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    xa_1 = p[16]
    xa_2 = p[17]
    return vertcat(l1_1*cos(qa1) - l1_2*cos(qa2) + l2_1*cos(qp1) - l2_2*cos(qp2) + xa_1 - xa_2, l1_1*sin(qa1) - l1_2*sin(qa2) + l2_1*sin(qp1) - l2_2*sin(qp2))


def constraint_jacobians(cq, sq, p):
    """dh/dtheta_p and dh/dtheta_a."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    return (blockcat([[-l2_1*s_qp1, l2_2*s_qp2], [c_qp1*l2_1, -c_qp2*l2_2]]), blockcat([[-l1_1*s_qa1, l1_2*s_qa2], [c_qa1*l1_1, -c_qa2*l1_2]]))


def constraint_jacobian_rates(cq, sq, dq, p):
    """Time derivatives of dh/dtheta_p and dh/dtheta_a."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    dqa1 = dq[0]
    dqa2 = dq[1]
    dqp1 = dq[2]
    dqp2 = dq[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    x0 = dqp1*l2_1
    x1 = dqp2*l2_2
    x2 = dqa1*l1_1
    x3 = dqa2*l1_2
    return (blockcat([[-c_qp1*x0, c_qp2*x1], [-s_qp1*x0, s_qp2*x1]]), blockcat([[-c_qa1*x2, c_qa2*x3], [-s_qa1*x2, s_qa2*x3]]))


def singularity_measures(cq, sq):
    """sin(qp1 - qp2), sin(qa1 - qp1), sin(qp2 - qa2): positive in the working mode."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    return vertcat(-c_qp1*s_qp2 + c_qp2*s_qp1, -c_qa1*s_qp1 + c_qp1*s_qa1, c_qa2*s_qp2 - c_qp2*s_qa2)


def coupled_dynamics(cq, sq, dq, p):
    """The 4x4 M and C of Eq. 7, order (qa1, qa2, qp1, qp2), payload in chain 1's block."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    dqa1 = dq[0]
    dqa2 = dq[1]
    dqp1 = dq[2]
    dqp2 = dq[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m1_1 = p[4]
    m1_2 = p[5]
    m2_1 = p[6]
    m2_2 = p[7]
    r1_1 = p[8]
    r1_2 = p[9]
    r2_1 = p[10]
    r2_2 = p[11]
    I1_1 = p[12]
    I1_2 = p[13]
    I2_1 = p[14]
    I2_2 = p[15]
    m_payload = p[22]
    x0 = l1_1**2
    x1 = l1_1*(l2_1*m_payload + m2_1*r2_1)
    x2 = x1*(c_qa1*c_qp1 + s_qa1*s_qp1)
    x3 = l1_2*m2_2*r2_2
    x4 = x3*(c_qa2*c_qp2 + s_qa2*s_qp2)
    x5 = x1*(-c_qa1*s_qp1 + c_qp1*s_qa1)
    x6 = x3*(-c_qa2*s_qp2 + c_qp2*s_qa2)
    return (blockcat([[I1_1 + m1_1*r1_1**2 + m2_1*x0 + m_payload*x0, 0, x2, 0], [0, I1_2 + l1_2**2*m2_2 + m1_2*r1_2**2, 0, x4], [x2, 0, I2_1 + l2_1**2*m_payload + m2_1*r2_1**2, 0], [0, x4, 0, I2_2 + m2_2*r2_2**2]]), blockcat([[0, 0, dqp1*x5, 0], [0, 0, 0, dqp2*x6], [-dqa1*x5, 0, 0, 0], [0, -dqa2*x6, 0, 0]]))


def coupled_gravity(cq, sq, p):
    """The 4-vector G = dV/dtheta, order (qa1, qa2, qp1, qp2), payload on chain 1."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m1_1 = p[4]
    m1_2 = p[5]
    m2_1 = p[6]
    m2_2 = p[7]
    r1_1 = p[8]
    r1_2 = p[9]
    r2_1 = p[10]
    r2_2 = p[11]
    m_payload = p[22]
    g_x = p[23]
    g_y = p[24]
    return vertcat(-(c_qa1*g_y - g_x*s_qa1)*(l1_1*m2_1 + l1_1*m_payload + m1_1*r1_1), -(c_qa2*g_y - g_x*s_qa2)*(l1_2*m2_2 + m1_2*r1_2), -(c_qp1*g_y - g_x*s_qp1)*(l2_1*m_payload + m2_1*r2_1), -m2_2*r2_2*(c_qp2*g_y - g_x*s_qp2))


def reduced_gravity(cq, sq, jac, p):
    """G_t = Psi^T G (Eq. 14 extended) for a given J."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    J11 = jac[0]
    J12 = jac[1]
    J21 = jac[2]
    J22 = jac[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m1_1 = p[4]
    m1_2 = p[5]
    m2_1 = p[6]
    m2_2 = p[7]
    r1_1 = p[8]
    r1_2 = p[9]
    r2_1 = p[10]
    r2_2 = p[11]
    m_payload = p[22]
    g_x = p[23]
    g_y = p[24]
    x0 = m2_2*r2_2*(c_qp2*g_y - g_x*s_qp2)
    x1 = (c_qp1*g_y - g_x*s_qp1)*(l2_1*m_payload + m2_1*r2_1)
    return vertcat(-J11*x1 - J21*x0 - (c_qa1*g_y - g_x*s_qa1)*(l1_1*m2_1 + l1_1*m_payload + m1_1*r1_1), -J12*x1 - J22*x0 - (c_qa2*g_y - g_x*s_qa2)*(l1_2*m2_2 + m1_2*r1_2))


def reduced_dynamics(cq, sq, dq, jac, jac_rate, p):
    """M_t and C_t of Eq. 14 for given J and dJ/dt (dq holds dqp = J dqa)."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    dqa1 = dq[0]
    dqa2 = dq[1]
    dqp1 = dq[2]
    dqp2 = dq[3]
    J11 = jac[0]
    J12 = jac[1]
    J21 = jac[2]
    J22 = jac[3]
    dJ11 = jac_rate[0]
    dJ12 = jac_rate[1]
    dJ21 = jac_rate[2]
    dJ22 = jac_rate[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m1_1 = p[4]
    m1_2 = p[5]
    m2_1 = p[6]
    m2_2 = p[7]
    r1_1 = p[8]
    r1_2 = p[9]
    r2_1 = p[10]
    r2_2 = p[11]
    I1_1 = p[12]
    I1_2 = p[13]
    I2_1 = p[14]
    I2_2 = p[15]
    m_payload = p[22]
    x0 = J11**2
    x1 = J21**2
    x2 = l1_1**2
    x3 = l2_1**2*m_payload
    x4 = m2_1*r2_1**2
    x5 = m2_2*r2_2**2
    x6 = l2_1*m_payload
    x7 = J11*x6
    x8 = l1_1*(c_qa1*c_qp1 + s_qa1*s_qp1)
    x9 = 2*x8
    x10 = m2_1*r2_1
    x11 = J11*x10
    x12 = I2_1*J11
    x13 = I2_2*J21
    x14 = J11*J12
    x15 = J21*x5
    x16 = J12*x8
    x17 = l1_2*m2_2*r2_2
    x18 = x17*(c_qa2*c_qp2 + s_qa2*s_qp2)
    x19 = J12*x12 + J21*x18 + J22*x13 + J22*x15 + x10*x16 + x14*x3 + x14*x4 + x16*x6
    x20 = J12**2
    x21 = J22**2
    x22 = J11*dJ11
    x23 = dJ11*x8
    x24 = l1_1*(-c_qa1*s_qp1 + c_qp1*s_qa1)
    x25 = dqp1*x24
    x26 = dqa1*x24
    x27 = J11*dJ12
    x28 = dJ12*x8
    x29 = J12*x25
    x30 = x17*(-c_qa2*s_qp2 + c_qp2*s_qa2)
    x31 = J21*x30
    x32 = I2_1*J12
    x33 = I2_2*J22
    x34 = J12*dJ11
    x35 = J22*x5
    x36 = J12*x26
    x37 = J12*dJ12
    x38 = J22*x30
    return (blockcat([[I1_1 + I2_1*x0 + I2_2*x1 + m1_1*r1_1**2 + m2_1*x2 + m_payload*x2 + x0*x3 + x0*x4 + x1*x5 + x11*x9 + x7*x9, x19], [x19, I1_2 + I2_1*x20 + I2_2*x21 + 2*J22*x18 + l1_2**2*m2_2 + m1_2*r1_2**2 + x20*x3 + x20*x4 + x21*x5]]), blockcat([[dJ11*x12 + dJ21*x13 + dJ21*x15 + x10*x23 + x11*x25 - x11*x26 + x22*x3 + x22*x4 + x23*x6 + x25*x7 - x26*x7, dJ12*x12 + dJ22*x13 + dJ22*x15 - dqa2*x31 + x10*x28 + x10*x29 + x27*x3 + x27*x4 + x28*x6 + x29*x6], [dJ11*x32 + dJ21*x18 + dJ21*x33 + dJ21*x35 + dqp2*x31 - x10*x36 + x3*x34 + x34*x4 - x36*x6, dJ12*x32 + dJ22*x18 + dJ22*x33 + dJ22*x35 - dqa2*x38 + dqp2*x38 + x3*x37 + x37*x4]]))


def constraint_bias(cq, sq, dq, p):
    """(d/dt dh/dtheta) theta': gamma = -(dh/dtheta_p)^-1 times this."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    dqa1 = dq[0]
    dqa2 = dq[1]
    dqp1 = dq[2]
    dqp2 = dq[3]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    l2_2 = p[3]
    x0 = dqa1**2*l1_1
    x1 = dqp1**2*l2_1
    x2 = dqa2**2
    x3 = dqp2**2
    return vertcat(-c_qa1*x0 + c_qa2*l1_2*x2 - c_qp1*x1 + c_qp2*l2_2*x3, l1_2*s_qa2*x2 + l2_2*s_qp2*x3 - s_qa1*x0 - s_qp1*x1)


def payload_chain_constants(p):
    """Chain 1's gamma of Eq. 6 with the payload, and m_payload l1_1^2."""
    l1_1 = p[0]
    l2_1 = p[2]
    m2_1 = p[6]
    r2_1 = p[10]
    m_payload = p[22]
    return vertcat(l1_1*l2_1*m_payload + l1_1*m2_1*r2_1, l1_1**2*m_payload)


def reduced_mass(cq, sq, jac, coupling, p):
    """M_t = Psi^T M Psi (Eq. 14) for a given J and chain 1's constants."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    J11 = jac[0]
    J12 = jac[1]
    J21 = jac[2]
    J22 = jac[3]
    gamma_c = coupling[0]
    alpha_c = coupling[1]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m1_1 = p[4]
    m1_2 = p[5]
    m2_1 = p[6]
    m2_2 = p[7]
    r1_1 = p[8]
    r1_2 = p[9]
    r2_1 = p[10]
    r2_2 = p[11]
    I1_1 = p[12]
    I1_2 = p[13]
    I2_1 = p[14]
    I2_2 = p[15]
    m_payload = p[22]
    x0 = gamma_c*(c_qa1*c_qp1 + s_qa1*s_qp1)
    x1 = I2_2 + m2_2*r2_2**2
    x2 = I2_1 + l2_1**2*m_payload + m2_1*r2_1**2
    x3 = J11*x2
    x4 = x0 + x3
    x5 = J22*x1
    x6 = l1_2*m2_2*r2_2*(c_qa2*c_qp2 + s_qa2*s_qp2)
    x7 = x5 + x6
    return blockcat([[I1_1 + J11*x0 + J11*x4 + J21**2*x1 + alpha_c + l1_1**2*m2_1 + m1_1*r1_1**2, J12*x4 + J21*x5 + J21*x6], [J12*x0 + J12*x3 + J21*x7, I1_2 + J12**2*x2 + J22*x6 + J22*x7 + l1_2**2*m2_2 + m1_2*r1_2**2]])


def reduced_bias_terms(cq, sq, dq, jac, gamma, coupling, p):
    """C_t dqa + G_t = Psi^T (M [0; gamma] + C dq + G), gamma = (dJ/dt) dqa."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    dqa1 = dq[0]
    dqa2 = dq[1]
    dqp1 = dq[2]
    dqp2 = dq[3]
    J11 = jac[0]
    J12 = jac[1]
    J21 = jac[2]
    J22 = jac[3]
    gamma1 = gamma[0]
    gamma2 = gamma[1]
    gamma_c = coupling[0]
    l1_1 = p[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m1_1 = p[4]
    m1_2 = p[5]
    m2_1 = p[6]
    m2_2 = p[7]
    r1_1 = p[8]
    r1_2 = p[9]
    r2_1 = p[10]
    r2_2 = p[11]
    I2_1 = p[14]
    I2_2 = p[15]
    m_payload = p[22]
    g_x = p[23]
    g_y = p[24]
    x0 = gamma_c*(-c_qa1*s_qp1 + c_qp1*s_qa1)
    x1 = l1_2*m2_2
    x2 = r2_2*x1
    x3 = x2*(-c_qa2*s_qp2 + c_qp2*s_qa2)
    x4 = -dqa2**2*x3 + gamma2*(I2_2 + m2_2*r2_2**2) - m2_2*r2_2*(c_qp2*g_y - g_x*s_qp2)
    x5 = -dqa1**2*x0 + gamma1*(I2_1 + l2_1**2*m_payload + m2_1*r2_1**2) - (c_qp1*g_y - g_x*s_qp1)*(l2_1*m_payload + m2_1*r2_1)
    return vertcat(J11*x5 + J21*x4 + dqp1**2*x0 + gamma1*gamma_c*(c_qa1*c_qp1 + s_qa1*s_qp1) - (c_qa1*g_y - g_x*s_qa1)*(l1_1*m2_1 + l1_1*m_payload + m1_1*r1_1), J12*x5 + J22*x4 + dqp2**2*x3 + gamma2*x2*(c_qa2*c_qp2 + s_qa2*s_qp2) - (c_qa2*g_y - g_x*s_qa2)*(m1_2*r1_2 + x1))


def active_friction(dqa, p, eps):
    """f_a of Eq. 8 with the Coulomb sign smoothed as tanh(v / eps)."""
    dqa1 = dqa[0]
    dqa2 = dqa[1]
    v1 = p[18]
    v2 = p[19]
    d1 = p[20]
    d2 = p[21]
    eps = eps[0]
    return vertcat(d1*_coulomb_sign(dqa1, eps) + dqa1*v1, d2*_coulomb_sign(dqa2, eps) + dqa2*v2)


def control_torque(mass_model, coriolis_model, gravity_model, friction_model, e, de, ie, ddqd, dqa, gains):
    """Computed torque + PID (Eqs. 15-17) from the model's M_t, C_t, G_t and f_a."""
    Mh11 = mass_model[0]
    Mh12 = mass_model[1]
    Mh21 = mass_model[2]
    Mh22 = mass_model[3]
    Ch11 = coriolis_model[0]
    Ch12 = coriolis_model[1]
    Ch21 = coriolis_model[2]
    Ch22 = coriolis_model[3]
    Gh1 = gravity_model[0]
    Gh2 = gravity_model[1]
    fh1 = friction_model[0]
    fh2 = friction_model[1]
    e1 = e[0]
    e2 = e[1]
    de1 = de[0]
    de2 = de[1]
    ie1 = ie[0]
    ie2 = ie[1]
    ddqd1 = ddqd[0]
    ddqd2 = ddqd[1]
    dqa1 = dqa[0]
    dqa2 = dqa[1]
    k_p = gains[0]
    k_d = gains[1]
    k_i = gains[2]
    feedforward = gains[3]
    x0 = ddqd1*feedforward + de1*k_d + e1*k_p + ie1*k_i
    x1 = ddqd2*feedforward + de2*k_d + e2*k_p + ie2*k_i
    return vertcat(Ch11*dqa1 + Ch12*dqa2 + Gh1 + Mh11*x0 + Mh12*x1 + fh1, Ch21*dqa1 + Ch22*dqa2 + Gh2 + Mh21*x0 + Mh22*x1 + fh2)


def pid_gains(omega_r, xi):
    """k_P, k_D, k_I from xi and omega_r (poles of (s + w)(s^2 + 2 xi w s + w^2))."""
    omega_r = omega_r[0]
    xi = xi[0]
    x0 = 2*xi + 1
    return vertcat(omega_r**2*x0, omega_r*x0, omega_r**3)


def reduced_velocity_terms(cq, sq, dq, jac, gamma, coupling, p):
    """Q = C_t dqa = Psi^T (M [0; gamma] + C dq), gamma = (dJ/dt) dqa."""
    c_qa1 = cq[0]
    c_qa2 = cq[1]
    c_qp1 = cq[2]
    c_qp2 = cq[3]
    s_qa1 = sq[0]
    s_qa2 = sq[1]
    s_qp1 = sq[2]
    s_qp2 = sq[3]
    dqa1 = dq[0]
    dqa2 = dq[1]
    dqp1 = dq[2]
    dqp2 = dq[3]
    J11 = jac[0]
    J12 = jac[1]
    J21 = jac[2]
    J22 = jac[3]
    gamma1 = gamma[0]
    gamma2 = gamma[1]
    gamma_c = coupling[0]
    l1_2 = p[1]
    l2_1 = p[2]
    m2_1 = p[6]
    m2_2 = p[7]
    r2_1 = p[10]
    r2_2 = p[11]
    I2_1 = p[14]
    I2_2 = p[15]
    m_payload = p[22]
    x0 = gamma_c*(-c_qa1*s_qp1 + c_qp1*s_qa1)
    x1 = l1_2*m2_2*r2_2
    x2 = x1*(-c_qa2*s_qp2 + c_qp2*s_qa2)
    x3 = -dqa2**2*x2 + gamma2*(I2_2 + m2_2*r2_2**2)
    x4 = -dqa1**2*x0 + gamma1*(I2_1 + l2_1**2*m_payload + m2_1*r2_1**2)
    return vertcat(J11*x4 + J21*x3 + dqp1**2*x0 + gamma1*gamma_c*(c_qa1*c_qp1 + s_qa1*s_qp1), J12*x4 + J22*x3 + dqp2**2*x2 + gamma2*x1*(c_qa2*c_qp2 + s_qa2*s_qp2))


def feedforward_torque(mass_reference, bias_reference, friction_reference, e, de, ie, ddqd, gains):
    """The model's inverse dynamics along the reference with the PID scaled by M^(theta_d)."""
    Mr11 = mass_reference[0]
    Mr12 = mass_reference[1]
    Mr21 = mass_reference[2]
    Mr22 = mass_reference[3]
    hr1 = bias_reference[0]
    hr2 = bias_reference[1]
    fr1 = friction_reference[0]
    fr2 = friction_reference[1]
    e1 = e[0]
    e2 = e[1]
    de1 = de[0]
    de2 = de[1]
    ie1 = ie[0]
    ie2 = ie[1]
    ddqd1 = ddqd[0]
    ddqd2 = ddqd[1]
    k_p = gains[0]
    k_d = gains[1]
    k_i = gains[2]
    x0 = ddqd1 + de1*k_d + e1*k_p + ie1*k_i
    x1 = ddqd2 + de2*k_d + e2*k_p + ie2*k_i
    return vertcat(Mr11*x0 + Mr12*x1 + fr1 + hr1, Mr21*x0 + Mr22*x1 + fr2 + hr2)


def pid_torque(joint_inertia, gravity_model, friction_model, e, de, ie, gains):
    """Decentralised joint PID D (K_P e + K_D e' + K_I z) + G^ + f^."""
    D1 = joint_inertia[0]
    D2 = joint_inertia[1]
    Gh1 = gravity_model[0]
    Gh2 = gravity_model[1]
    fh1 = friction_model[0]
    fh2 = friction_model[1]
    e1 = e[0]
    e2 = e[1]
    de1 = de[0]
    de2 = de[1]
    ie1 = ie[0]
    ie2 = ie[1]
    k_p = gains[0]
    k_d = gains[1]
    k_i = gains[2]
    return vertcat(D1*(de1*k_d + e1*k_p + ie1*k_i) + Gh1 + fh1, D2*(de2*k_d + e2*k_p + ie2*k_i) + Gh2 + fh2)


def passivity_reference(dqd, e, de, slope):
    """theta_r' = theta_d' + lambda e and s = e' + lambda e (Slotine-Li)."""
    dqd1 = dqd[0]
    dqd2 = dqd[1]
    e1 = e[0]
    e2 = e[1]
    de1 = de[0]
    de2 = de[1]
    lambda_s = slope[0]
    x0 = e1*lambda_s
    x1 = e2*lambda_s
    return (vertcat(dqd1 + x0, dqd2 + x1), vertcat(de1 + x0, de2 + x1))


def christoffel_product(q_sum, q_difference):
    """C^(theta, theta') theta_r' from Q(theta' + theta_r') and Q(theta' - theta_r')."""
    Qp1 = q_sum[0]
    Qp2 = q_sum[1]
    Qm1 = q_difference[0]
    Qm2 = q_difference[1]
    return vertcat(-1/4*Qm1 + (1/4)*Qp1, -1/4*Qm2 + (1/4)*Qp2)


def passivity_torque(mass_model, christoffel, gravity_model, friction_model, e, de, ddqd, passivity_gains):
    """Slotine-Li: M^ theta_r'' + C^ theta_r' + G^ + f^ + K M^ s."""
    Mh11 = mass_model[0]
    Mh12 = mass_model[1]
    Mh21 = mass_model[2]
    Mh22 = mass_model[3]
    c1 = christoffel[0]
    c2 = christoffel[1]
    Gh1 = gravity_model[0]
    Gh2 = gravity_model[1]
    fh1 = friction_model[0]
    fh2 = friction_model[1]
    e1 = e[0]
    e2 = e[1]
    de1 = de[0]
    de2 = de[1]
    ddqd1 = ddqd[0]
    ddqd2 = ddqd[1]
    lambda_s = passivity_gains[0]
    k_s_damping = passivity_gains[1]
    x0 = ddqd1 + de1*lambda_s + k_s_damping*(de1 + e1*lambda_s)
    x1 = ddqd2 + de2*lambda_s + k_s_damping*(de2 + e2*lambda_s)
    return vertcat(Gh1 + Mh11*x0 + Mh12*x1 + c1 + fh1, Gh2 + Mh21*x0 + Mh22*x1 + c2 + fh2)


def sliding_mode_torque(mass_model, christoffel, gravity_model, friction_model, e, de, ddqd, passivity_gains, switching):
    """Slotine-Li plus k_s sat(s / phi) per joint."""
    Mh11 = mass_model[0]
    Mh12 = mass_model[1]
    Mh21 = mass_model[2]
    Mh22 = mass_model[3]
    c1 = christoffel[0]
    c2 = christoffel[1]
    Gh1 = gravity_model[0]
    Gh2 = gravity_model[1]
    fh1 = friction_model[0]
    fh2 = friction_model[1]
    e1 = e[0]
    e2 = e[1]
    de1 = de[0]
    de2 = de[1]
    ddqd1 = ddqd[0]
    ddqd2 = ddqd[1]
    lambda_s = passivity_gains[0]
    k_s_damping = passivity_gains[1]
    k_s1 = switching[0]
    k_s2 = switching[1]
    phi = switching[2]
    x0 = 1/phi
    x1 = de1 + e1*lambda_s
    x2 = ddqd1 + de1*lambda_s + k_s_damping*x1
    x3 = de2 + e2*lambda_s
    x4 = ddqd2 + de2*lambda_s + k_s_damping*x3
    return vertcat(Gh1 + Mh11*x2 + Mh12*x4 + c1 + fh1 + k_s1*_saturation(x0*x1), Gh2 + Mh21*x2 + Mh22*x4 + c2 + fh2 + k_s2*_saturation(x0*x3))
