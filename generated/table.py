# Written by `make derive` from derive/; do not edit by hand.
"""Table I of the five-bar and the names of the generated functions' vectors, without CasADi.

``generated.fivebar`` re-exports every name; this module lets the toolkit read
parameter names, paper values and units without loading CasADi.
"""

from types import MappingProxyType

TABLE_I = (
    ('l1_1', 0.244, 'm', 'length of the proximal link, chain 1'),
    ('l1_2', 0.244, 'm', 'length of the proximal link, chain 2'),
    ('l2_1', 0.244, 'm', 'length of the distal link, chain 1'),
    ('l2_2', 0.244, 'm', 'length of the distal link, chain 2'),
    ('m1_1', 1.2, 'kg', 'mass of the proximal link, chain 1'),
    ('m1_2', 1.2, 'kg', 'mass of the proximal link, chain 2'),
    ('m2_1', 1.0, 'kg', 'mass of the distal link, chain 1'),
    ('m2_2', 1.0, 'kg', 'mass of the distal link, chain 2'),
    ('r1_1', 0.12, 'm', 'joint A_1 to the centre of mass of the proximal link'),
    ('r1_2', 0.12, 'm', 'joint A_2 to the centre of mass of the proximal link'),
    ('r2_1', 0.12, 'm', 'joint B_1 to the centre of mass of the distal link'),
    ('r2_2', 0.12, 'm', 'joint B_2 to the centre of mass of the distal link'),
    ('I1_1', 0.01, 'kg m^2', 'inertia of the proximal link about its centre of mass, chain 1'),
    ('I1_2', 0.01, 'kg m^2', 'inertia of the proximal link about its centre of mass, chain 2'),
    ('I2_1', 0.005, 'kg m^2', 'inertia of the distal link about its centre of mass, chain 1'),
    ('I2_2', 0.005, 'kg m^2', 'inertia of the distal link about its centre of mass, chain 2'),
    ('xa_1', -0.25, 'm', 'x coordinate of the active joint A_1'),
    ('xa_2', 0.25, 'm', 'x coordinate of the active joint A_2'),
    ('v1', 100.0, 'N m s/rad', 'viscous friction of active joint 1'),
    ('v2', 100.0, 'N m s/rad', 'viscous friction of active joint 2'),
    ('d1', 50.0, 'N m', 'Coulomb friction of active joint 1'),
    ('d2', 50.0, 'N m', 'Coulomb friction of active joint 2'),
    ('m_payload', 0.0, 'kg', 'point mass carried at the end effector P'),
    ('g_x', 0.0, 'm/s^2', 'gravity in the plane of the robot, x component'),
    ('g_y', 0.0, 'm/s^2', 'gravity in the plane of the robot, y component (-9.81 in a vertical plane)'),
)

PARAMETERS = tuple(row[0] for row in TABLE_I)
PAPER = MappingProxyType({row[0]: row[1] for row in TABLE_I})
UNITS = MappingProxyType({row[0]: row[2] for row in TABLE_I})
DESCRIPTIONS = MappingProxyType({row[0]: row[3] for row in TABLE_I})
N_PARAMETERS = len(PARAMETERS)
STATE = ("qa1", "qa2", "dqa1", "dqa2", "ie1", "ie2")
REFERENCE = ("qd1", "qd2", "dqd1", "dqd2", "ddqd1", "ddqd2")
SETTINGS = ("k_p", "k_d", "k_i", "feedforward", "coulomb_smoothing")
OUTPUTS = ("e1", "e2", "xp", "yp", "tau1", "tau2")
