"""Table I of the paper, as read in docs/model.md, and the symbols of every parameter.

This module is the single source of truth for the physical parameters: their
names, their order in the parameter vector of every generated function, their
units and their paper values.

Naming: quantity, link (1 = proximal, driven at A_i; 2 = distal, joined at P),
then ``_`` and the chain i.  ``I1_2`` is the paper's I_z12 read as link 1 of
chain 2.  Friction keeps the paper's names ``v1 v2 d1 d2``.  Past the paper:
a point mass ``m_payload`` carried at P and the gravity vector ``(g_x, g_y)``
in the plane of the robot; their paper values are 0 (a horizontal robot with
nothing in its hand), and they come last so that the first 22 entries keep
the paper's order.
"""

from collections import OrderedDict

import sympy as sp

#: (name, value, unit, description), in the order of the parameter vector.
TABLE_I = (
    ("l1_1", 0.244, "m", "length of the proximal link, chain 1"),
    ("l1_2", 0.244, "m", "length of the proximal link, chain 2"),
    ("l2_1", 0.244, "m", "length of the distal link, chain 1"),
    ("l2_2", 0.244, "m", "length of the distal link, chain 2"),
    ("m1_1", 1.2, "kg", "mass of the proximal link, chain 1"),
    ("m1_2", 1.2, "kg", "mass of the proximal link, chain 2"),
    ("m2_1", 1.0, "kg", "mass of the distal link, chain 1"),
    ("m2_2", 1.0, "kg", "mass of the distal link, chain 2"),
    ("r1_1", 0.12, "m", "joint A_1 to the centre of mass of the proximal link"),
    ("r1_2", 0.12, "m", "joint A_2 to the centre of mass of the proximal link"),
    ("r2_1", 0.12, "m", "joint B_1 to the centre of mass of the distal link"),
    ("r2_2", 0.12, "m", "joint B_2 to the centre of mass of the distal link"),
    ("I1_1", 0.010, "kg m^2", "inertia of the proximal link about its centre of mass, chain 1"),
    ("I1_2", 0.010, "kg m^2", "inertia of the proximal link about its centre of mass, chain 2"),
    ("I2_1", 0.005, "kg m^2", "inertia of the distal link about its centre of mass, chain 1"),
    ("I2_2", 0.005, "kg m^2", "inertia of the distal link about its centre of mass, chain 2"),
    ("xa_1", -0.25, "m", "x coordinate of the active joint A_1"),
    ("xa_2", 0.25, "m", "x coordinate of the active joint A_2"),
    ("v1", 100.0, "N m s/rad", "viscous friction of active joint 1"),
    ("v2", 100.0, "N m s/rad", "viscous friction of active joint 2"),
    ("d1", 50.0, "N m", "Coulomb friction of active joint 1"),
    ("d2", 50.0, "N m", "Coulomb friction of active joint 2"),
    ("m_payload", 0.0, "kg", "point mass carried at the end effector P"),
    ("g_x", 0.0, "m/s^2", "gravity in the plane of the robot, x component"),
    ("g_y", 0.0, "m/s^2", "gravity in the plane of the robot, y component (-9.81 in a vertical plane)"),
)

PARAMETERS = tuple(row[0] for row in TABLE_I)
PAPER = OrderedDict((row[0], row[1]) for row in TABLE_I)
UNITS = OrderedDict((row[0], row[2]) for row in TABLE_I)
DESCRIPTIONS = OrderedDict((row[0], row[3]) for row in TABLE_I)

#: One real symbol per parameter, in the order of ``PARAMETERS``.
SYMBOLS = OrderedDict((name, sp.Symbol(name, real=True)) for name in PARAMETERS)

#: Smoothing velocity eps of the Coulomb term, tanh(v / eps); 0 means sign(v).
coulomb_smoothing = sp.Symbol("eps", nonnegative=True)


def chain_symbols(chain):
    """Return the symbols of one kinematic chain.

    Parameters
    ----------
    chain : {1, 2}
        Index i of the chain.

    Returns
    -------
    dict
        Keys ``l1 l2 m1 m2 r1 r2 I1 I2 xa v d`` mapped to the chain's symbols.
    """
    if chain not in (1, 2):
        raise ValueError(f"chain must be 1 or 2, got {chain!r}")
    s = SYMBOLS
    keys = ("l1", "l2", "m1", "m2", "r1", "r2", "I1", "I2", "xa")
    out = {key: s[f"{key}_{chain}"] for key in keys}
    out["v"] = s[f"v{chain}"]
    out["d"] = s[f"d{chain}"]
    return out


def payload_symbols():
    """Return the symbols of the payload and of gravity.

    Returns
    -------
    dict
        ``m_payload`` (kg) and ``g`` (the 2-vector (g_x, g_y), m/s^2, a ``sympy.Matrix``).
    """
    return {"m_payload": SYMBOLS["m_payload"], "g": sp.Matrix([SYMBOLS["g_x"], SYMBOLS["g_y"]])}
