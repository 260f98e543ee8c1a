"""Reference trajectories: a path of P in time, and the joint references it implies.

A trajectory is anything with ``position(t)`` returning P(t) as a CasADi
expression of the symbol t (a 2-vector), and ``describe()`` returning its
settings (with ``"kind"``) for reporting.  The joint references theta_a^d(t)
follow from the inverse kinematics of the MODEL geometry, with exact first and
second derivatives by CasADi's automatic differentiation.  The paper's
`Circle` lives here; the other kinds (line, via points, samples) in
``uncertainty.model.trajectories``, their scenario parsers in
``uncertainty.model.trajectory_settings``.

CasADi and SciPy are imported inside the functions that use them, so that reading a scenario
(and refusing a bad one) does not load them.
"""

import abc
import math
from dataclasses import dataclass

import numpy as np

from uncertainty.model import workspace


class TrajectoryError(workspace.WorkspaceError):
    """A trajectory point that is unreachable, leaves the working mode or nears a singularity."""


class Trajectory(abc.ABC):
    """Interface of a reference path of the end effector."""

    @abc.abstractmethod
    def position(self, t):
        """P(t) as a CasADi expression (2-vector) of the scalar symbol ``t``."""

    def describe(self):
        """A dict of the settings that define the trajectory (for meta data)."""
        return {"kind": type(self).__name__}


@dataclass(frozen=True)
class Circle(Trajectory):
    """A circle at constant angular speed (the paper's Fig. 6).

    Parameters
    ----------
    centre : tuple of float
        Centre (m).
    radius : float
        Radius (m), positive.
    period : float
        Time of one lap (s), positive.
    direction : {1, -1}
        1 counter-clockwise, -1 clockwise.
    start_angle : float
        Polar angle of P(0) about the centre (rad).
    """

    centre: tuple = (0.0, 0.1)
    radius: float = 0.05
    period: float = 2.0
    direction: int = 1
    start_angle: float = 0.0

    def __post_init__(self):
        if len(self.centre) != 2 or not all(math.isfinite(float(c)) for c in self.centre):
            raise ValueError(f"centre must be two finite numbers, got {self.centre!r}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius must be positive, got {self.radius!r}")
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period must be positive, got {self.period!r}")
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be 1 (counter-clockwise) or -1 (clockwise), got {self.direction!r}")
        if not math.isfinite(self.start_angle):
            raise ValueError(f"start_angle must be finite, got {self.start_angle!r}")

    def position(self, t):
        import casadi as ca
        angle = self.start_angle + self.direction * 2 * math.pi * t / self.period
        return ca.vertcat(self.centre[0] + self.radius * ca.cos(angle),
                          self.centre[1] + self.radius * ca.sin(angle))

    def describe(self):
        return {"kind": "circle", "centre": list(self.centre), "radius": self.radius, "period": self.period,
                "direction": self.direction, "start_angle": self.start_angle}


def reference_function(trajectory, model_parameters):
    """CasADi function t -> (r(t), P(t)) with r = (qd, dqd, ddqd) by automatic differentiation."""
    import casadi as ca

    from generated import fivebar
    t = ca.SX.sym("t")
    xy = trajectory.position(t)
    qd = fivebar.inverse_kinematics(xy, ca.DM(model_parameters))
    dqd = ca.jacobian(qd, t)
    ddqd = ca.jacobian(dqd, t)
    return ca.Function("reference", [t], [ca.vertcat(qd, dqd, ddqd), xy], ["t"], ["r", "xy"])


def check_reachable(times, xy, model_parameters, singularity_margin):
    """Refuse the first point that is unreachable, leaves the working mode or nears a singularity.

    Parameters
    ----------
    times : ndarray (n,)
    xy : ndarray (n, 2)
        Points P(t) of the path.
    model_parameters : ndarray
        Geometry used by the inverse kinematics.
    singularity_margin : float
        Least admissible value of every singularity measure (dimensionless sines).

    Raises
    ------
    TrajectoryError
        With the time, the point and what went wrong.
    """
    import casadi as ca

    from generated import fivebar
    p = ca.DM(model_parameters)
    n = len(times)
    cosines = np.asarray(fivebar.inverse_kinematics_cosines.map(n)(xy.T, p)).T
    qa = np.asarray(fivebar.inverse_kinematics.map(n)(xy.T, p)).T
    measures = np.asarray(fivebar.singularity_measures.map(n)(qa.T, p)).T
    xy_back = np.asarray(fivebar.forward_kinematics.map(n)(qa.T, p)[1]).T
    ok = (np.all(np.abs(cosines) <= 1.0, axis=1) & np.all(measures >= singularity_margin, axis=1)
          & np.all(measures > 0, axis=1) & np.all(np.abs(xy_back - xy) <= 1e-9, axis=1))
    if not np.all(ok):
        k = int(np.argmin(ok))
        try:
            workspace.inverse_kinematics(xy[k], model_parameters, singularity_margin, f"at t = {times[k]:.6g} s")
        except workspace.WorkspaceError as error:
            raise TrajectoryError(f"trajectory: {error}") from None
        raise TrajectoryError(f"trajectory: refused at t = {times[k]:.6g} s")  # pragma: no cover


def sample_reference(trajectory, model_parameters, stage_times, singularity_margin):
    """Joint references at the RK4 stage times, checked point by point.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        r of shape (6, n) (qd, dqd, ddqd) and P of shape (2, n).
    """
    stage_times = np.asarray(stage_times, dtype=float)
    function = reference_function(trajectory, model_parameters).map(len(stage_times))
    r, xy = (np.asarray(a) for a in function(stage_times[None, :]))
    check_reachable(stage_times, xy.T, model_parameters, singularity_margin)
    if not np.all(np.isfinite(r)):
        k = int(np.argmax(~np.all(np.isfinite(r), axis=0)))
        raise TrajectoryError(f"trajectory: non-finite joint reference at t = {stage_times[k]:.6g} s")
    return r, xy
