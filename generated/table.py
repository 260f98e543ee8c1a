# Written by `make derive` from derive/; do not edit by hand.
"""Table I of the five-bar, the names of the generated functions' vectors and of the control laws, without CasADi.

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
#: The settings vector s: Eqs. 15-17's, then lambda and k_damping = 2 xi omega_r (passivity, sliding mode),
#: k_s1 k_s2 phi (sliding mode) and the joint inertias D1 D2 (pid).
SETTINGS = ("k_p", "k_d", "k_i", "feedforward", "coulomb_smoothing", "lambda", "k_damping", "k_s1", "k_s2", "phi",
            "D1", "D2")
OUTPUTS = ("e1", "e2", "xp", "yp", "tau1", "tau2")

#: The controller kinds, computed torque (Eqs. 15-17) first.
KINDS = ("computed_torque", "feedforward", "pid", "passivity", "sliding_mode")
#: Computed torque with friction compensation (Eqs. 15-17), the law of the paper.
DEFAULT_LAW = "computed_torque"


def law_name(kind=DEFAULT_LAW, friction_compensation=True, gravity_compensation=True):
    """The name of a control law: its kind and the compensations it drops ("pid-nofriction-nogravity").

    Parameters
    ----------
    kind : str
        One of ``KINDS``.
    friction_compensation : bool
        Whether the law adds the model's friction f^ (every kind).
    gravity_compensation : bool
        Whether the law adds the model's G^ (``pid`` only: the other kinds' models hold it).
    """
    if kind not in KINDS:
        raise ValueError(f"controller kind must be one of {', '.join(map(repr, KINDS))}, got {kind!r}")
    if not gravity_compensation and kind != "pid":
        raise ValueError(f"gravity_compensation is a key of the 'pid' kind, not of {kind!r}")
    return kind + ("" if friction_compensation else "-nofriction") + ("" if gravity_compensation else "-nogravity")


def parse_law(law):
    """(kind, friction_compensation, gravity_compensation) of a law's name (`law_name`)."""
    kind, *dropped = str(law).split("-")
    flags = {"nofriction", "nogravity"}
    if kind not in KINDS or len(set(dropped)) != len(dropped) or not set(dropped) <= flags \
            or law_name(kind, "nofriction" not in dropped, "nogravity" not in dropped) != law:
        raise ValueError(f"not a control law's name: {law!r} (a kind of {', '.join(KINDS)}, "
                         "then -nofriction, then -nogravity for pid)")
    return kind, "nofriction" not in dropped, "nogravity" not in dropped
