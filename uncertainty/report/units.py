"""Units of the outputs and of the scenario keys a study sweeps, as UDUNITS strings (CF ``units``).

Dimensionless quantities (the damping xi, a sine, an alpha-level, a count) have the unit
``"1"``; keys that are not quantities (a kind, a seed, a flag) have none.
"""

from generated import fivebar

#: Unit of each output.
OUTPUT_UNITS = {"e1": "rad", "e2": "rad", "e_sum": "rad", "xp": "m", "yp": "m", "tau1": "N m", "tau2": "N m"}
DIMENSIONLESS = "1"
#: Units of the dotted scenario keys that are not a parameter's (``setting_unit`` covers those).
SETTING_UNITS = {
    "trajectory.duration": "s", "trajectory.dt": "s", "trajectory.singularity_margin": DIMENSIONLESS,
    "trajectory.centre": "m", "trajectory.radius": "m", "trajectory.period": "s", "trajectory.start_angle": "rad",
    "trajectory.start": "m", "trajectory.end": "m", "trajectory.motion_time": "s", "trajectory.blend_time": "s",
    "trajectory.points": "m", "trajectory.times": "s",
    "controller.omega_r": "rad/s", "controller.xi": DIMENSIONLESS,
    "friction.v": fivebar.UNITS["v1"], "friction.d": fivebar.UNITS["d1"], "friction.coulomb_smoothing": "rad/s",
    "fuzzy.alpha_levels": DIMENSIONLESS, "integration.tolerance": DIMENSIONLESS,
}
#: Display scale and unit of an envelope width in a unit (a width of micro-radians reads better in mrad).
DISPLAY = {"rad": (1e3, "mrad"), "m": (1e3, "mm")}


def setting_unit(key):
    """The unit of a dotted scenario key's value, or None when it is not a quantity or unknown.

    Parameters
    ----------
    key : str
        E.g. ``"robot.l1_1"`` (m, from ``generated.fivebar.UNITS``), ``"fuzzy.dispersion.v1"`` (%),
        ``"fuzzy.parameters.m1_1"`` (the parameter's unit), ``"controller.omega_r"`` (rad/s),
        ``"controller.xi"`` (``"1"``, dimensionless).

    Returns
    -------
    str or None

    Examples
    --------
    >>> setting_unit("robot.v1"), setting_unit("controller.xi"), setting_unit("analysis.seed")
    ('N m s/rad', '1', None)
    """
    table, _, name = key.rpartition(".")
    if table in ("robot", "fuzzy.parameters"):
        return fivebar.UNITS.get(name)
    if table == "fuzzy.dispersion":
        return "%" if name in fivebar.UNITS else None
    return SETTING_UNITS.get(key)


def axis_unit(unit):
    """The text of a unit in an axis label: "dimensionless" for ``"1"``, the unit itself otherwise."""
    return "dimensionless" if unit == DIMENSIONLESS else unit
