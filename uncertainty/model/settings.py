"""Settings of a scenario: the controller's gains, the time grid with its numerical choices, the analysis' search."""

import math
from dataclasses import dataclass

import numpy as np

#: Uncertified bounds polished by IPOPT at most, unless told otherwise (``fivebar analyze --polish-budget``).
POLISH_BUDGET = 20
#: The outputs an analysis bounds unless told otherwise: the joint errors, their sum (Eq. 24) and the end
#: effector's position.
OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
#: Every output an analysis can bound: ``OUTPUTS`` and the controller's joint torques (N m).
KNOWN_OUTPUTS = OUTPUTS + ("tau1", "tau2")


@dataclass(frozen=True)
class ControllerSettings:
    """Computed torque + PID (Eqs. 15-17).

    Parameters
    ----------
    omega_r : float
        Closed-loop pole (rad/s).
    xi : float
        Damping of the second-order factor.
    acceleration_feedforward : bool
        Add theta_a^d'' to w_c (False: Eq. 17 as printed, the paper preset).
    """

    omega_r: float = 70.0
    xi: float = 1.0
    acceleration_feedforward: bool = False

    def __post_init__(self):
        for name in ("omega_r", "xi"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ValueError(f"controller {name} must be a positive number, got {value!r}")
        if not isinstance(self.acceleration_feedforward, bool):
            raise TypeError(f"controller acceleration_feedforward must be true or false, "
                            f"got {self.acceleration_feedforward!r}")

    def gains(self):
        """(k_P, k_D, k_I) from omega_r and xi."""
        from generated import fivebar  # CasADi: loaded when a closed loop is built, not when settings are read

        return tuple(float(g) for g in np.asarray(fivebar.pid_gains(self.omega_r, self.xi)).ravel())


#: The most RK4 substeps per output interval (``SimulationSettings.substeps``, and what ``"auto"`` may choose).
MAX_SUBSTEPS = 64
#: The default of ``SimulationSettings.integration_tolerance``: the largest discretisation error of a reported
#: bound, as a fraction of its output's peak width.
INTEGRATION_TOLERANCE = 2e-4


@dataclass(frozen=True)
class SimulationSettings:
    """Time grid and numerical choices.

    Parameters
    ----------
    duration : float
        Simulated time (s); a whole multiple of ``dt``.
    dt : float
        Output and reference interval (s): outputs are reported every ``dt``.
    coulomb_smoothing : float
        eps of sign(v) ~ tanh(v / eps) (rad/s); 0 for the exact sign.
    singularity_margin : float
        Least admissible singularity measure along the reference (a sine).
    substeps : int or "auto"
        RK4 steps per output interval: ``"auto"`` (the default), chosen per
        interval from the measured discretisation error
        (``uncertainty.simulation.step_control``), or a whole number from 1 (one
        step of ``dt``, the scheme before substeps) to ``MAX_SUBSTEPS``, the same
        in every interval.  Whatever the choice, the discretisation error is
        estimated and reported.  ``"auto"`` needs ``coulomb_smoothing > 0``.
    integration_tolerance : float
        With ``"auto"``, the largest discretisation error allowed, as a fraction
        of each output's peak width (of a run's peak |e| for one run).
    """

    duration: float = 2.0
    dt: float = 1e-3
    coulomb_smoothing: float = 0.01
    singularity_margin: float = 0.1
    substeps: object = "auto"
    integration_tolerance: float = INTEGRATION_TOLERANCE

    def __post_init__(self):
        for name in ("duration", "dt"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        n = round(self.duration / self.dt)
        if abs(n * self.dt - self.duration) > 1e-9 * self.duration:
            raise ValueError(f"duration {self.duration!r} s is not a whole multiple of dt {self.dt!r} s")
        if not (isinstance(self.coulomb_smoothing, (int, float)) and math.isfinite(self.coulomb_smoothing)
                and self.coulomb_smoothing >= 0):
            raise ValueError(f"coulomb_smoothing must be >= 0, got {self.coulomb_smoothing!r}")
        if not (isinstance(self.singularity_margin, (int, float)) and 0 <= self.singularity_margin < 1):
            raise ValueError(f"singularity_margin must be in [0, 1), got {self.singularity_margin!r}")
        if self.substeps != "auto" and (isinstance(self.substeps, bool) or not isinstance(self.substeps, int)
                                        or not 1 <= self.substeps <= MAX_SUBSTEPS):
            raise ValueError(f"integration substeps must be \"auto\" or a whole number from 1 to {MAX_SUBSTEPS}, "
                             f"got {self.substeps!r}")
        tolerance = self.integration_tolerance
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not math.isfinite(tolerance) \
                or not 0 < tolerance < 1:
            raise ValueError(f"integration tolerance must be a number in (0, 1), got {tolerance!r}")
        if self.substeps == "auto" and self.coulomb_smoothing == 0:
            raise ValueError("integration substeps = \"auto\" needs coulomb_smoothing > 0: with the exact sign the "
                             "closed loop is discontinuous and no step size converges; set integration substeps to "
                             "a whole number (its error is then only reported) or coulomb_smoothing > 0")

    @property
    def n_steps(self):
        """Number of RK4 steps."""
        return round(self.duration / self.dt)

    @property
    def stage_times(self):
        """The RK4 stage times k dt / 2, k = 0..2 n_steps, of one step per interval (``schedule_stage_times``)."""
        return np.arange(2 * self.n_steps + 1) * (self.dt / 2)

    def fixed_schedule(self):
        """Substeps per output interval when ``substeps`` is a whole number; ``None`` for ``"auto"``."""
        return None if self.substeps == "auto" else np.full(self.n_steps, self.substeps, dtype=np.int64)

    @property
    def times(self):
        """The output instants t_k = k dt, k = 0..n_steps."""
        return np.arange(self.n_steps + 1) * self.dt


@dataclass(frozen=True)
class AnalysisSettings:
    """How the fuzzy response is computed (Eq. 22 by alpha-level optimisation)."""

    outputs: tuple = OUTPUTS
    seed: int = 0
    population_per_variable: int = 10
    generations: int = 100
    #: DE stops once this many generations in a row have moved no bound by more
    #: than ``uncertainty.search.analysis.STALL_TOLERANCE`` of its peak (0: all generations).
    stall_generations: int = 10
    crossover: float = 0.8
    mutation: float = 0.8
    polish: bool = True
