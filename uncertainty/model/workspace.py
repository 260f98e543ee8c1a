"""Checked kinematics: errors that say which point or configuration fails, and why.

The generated functions return NaN outside the workspace and say nothing near
singularities; these wrappers refuse such input with a ``WorkspaceError``.

CasADi and SciPy are imported inside the functions that use them, so that reading a scenario
(and refusing a bad one) does not load them.
"""

import numpy as np

from uncertainty.model.parameters import INDEX

#: Names of the entries of ``generated.fivebar.singularity_measures``.
MEASURES = ("parallel (distal links aligned)", "serial, chain 1 (stretched or folded)",
            "serial, chain 2 (stretched or folded)")
DEFAULT_MARGIN = 0.1


class WorkspaceError(ValueError):
    """A point out of reach, a configuration out of the working mode or near a singularity."""


def check_configuration(qa, p, margin=DEFAULT_MARGIN, where=""):
    """Refuse active angles whose configuration is singular, near-singular or out of mode.

    Parameters
    ----------
    qa : array_like (2,)
        Active angles (rad).
    p : array_like (n_parameters,)
        Parameter vector.
    margin : float
        Least admissible singularity measure (sines, see ``MEASURES``).
    where : str
        Text naming the place, for the message (default: the angles).

    Returns
    -------
    numpy.ndarray (3,)
        The singularity measures.
    """
    from generated import fivebar
    qa = np.asarray(qa, dtype=float).ravel()
    where = where or f"at qa = ({qa[0]:.6g}, {qa[1]:.6g}) rad"
    qp, xy = (np.asarray(a).ravel() for a in fivebar.forward_kinematics(qa, p))
    if not np.all(np.isfinite(np.concatenate([qp, xy]))):
        raise WorkspaceError(f"the chains cannot be closed {where}: the elbows B1, B2 are out of the distal "
                             f"links' reach")
    measures = np.asarray(fivebar.singularity_measures(qa, p)).ravel()
    for value, name in zip(measures, MEASURES):
        if value <= 0:
            raise WorkspaceError(f"configuration out of the working mode {where}: {name} measure {value:.3g} <= 0")
        if value < margin:
            raise WorkspaceError(f"too close to a {name} singularity {where}: measure {value:.3g} "
                                 f"< margin {margin:g}")
    return measures


def inverse_kinematics(xy, p, margin=DEFAULT_MARGIN, where=""):
    """Active angles of P in the working mode, or a ``WorkspaceError`` saying why not.

    Parameters
    ----------
    xy : array_like (2,)
        The point P (m).
    p : array_like (n_parameters,)
        Parameter vector.
    margin : float
        Least admissible singularity measure.
    where : str
        Extra text for the message (e.g. the time of a trajectory point).

    Returns
    -------
    numpy.ndarray (2,)
    """
    from generated import fivebar
    xy = np.asarray(xy, dtype=float).ravel()
    where = (where + ", " if where else "at ") + f"P = ({xy[0]:.6g}, {xy[1]:.6g}) m"
    cosines = np.asarray(fivebar.inverse_kinematics_cosines(xy, p)).ravel()
    for chain, c in enumerate(cosines, start=1):
        if not abs(c) <= 1.0:
            raise WorkspaceError(f"unreachable point {where}: out of reach of chain {chain}")
    qa = np.asarray(fivebar.inverse_kinematics(xy, p)).ravel()
    # Measures of the configuration that reaches P itself (whatever its assembly mode).
    p = np.asarray(p, dtype=float).ravel()
    qp = []
    for chain in (1, 2):
        elbow = np.array([p[INDEX[f"xa_{chain}"]], 0.0]) + p[INDEX[f"l1_{chain}"]] * np.array(
            [np.cos(qa[chain - 1]), np.sin(qa[chain - 1])])
        qp.append(np.arctan2(xy[1] - elbow[1], xy[0] - elbow[0]))
    measures = (np.sin(qa[0] - qp[0]), np.sin(qp[1] - qa[1]), np.sin(qp[0] - qp[1]))
    for value, name in zip(measures, (MEASURES[1], MEASURES[2], MEASURES[0])):
        if value < margin and value > 0:
            raise WorkspaceError(f"too close to a {name} singularity {where}: measure {value:.3g} "
                                 f"< margin {margin:g}")
    if measures[2] <= 0:
        raise WorkspaceError(f"the point needs the other assembly mode (P above the line B1 B2) {where}")
    check_configuration(qa, p, margin, where)
    return qa


def forward_kinematics(qa, p, margin=DEFAULT_MARGIN):
    """Passive angles and P of a checked configuration; see ``check_configuration``."""
    from generated import fivebar
    check_configuration(qa, p, margin)
    qp, xy = fivebar.forward_kinematics(qa, p)
    return np.asarray(qp).ravel(), np.asarray(xy).ravel()
