"""Settings of a scenario: the controller's gains, the time grid with its numerical choices, the analysis' search."""

import math
from dataclasses import dataclass

import numpy as np

from generated import table

#: Uncertified bounds polished by IPOPT at most, unless told otherwise (``fivebar analyze --polish-budget``).
POLISH_BUDGET = 20
#: The outputs an analysis bounds unless told otherwise: the joint errors, their sum (Eq. 24) and the end
#: effector's position.
OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
#: Every output an analysis can bound: ``OUTPUTS`` and the controller's joint torques (N m).
KNOWN_OUTPUTS = OUTPUTS + ("tau1", "tau2")


#: Keys every controller kind reads.
COMMON_CONTROLLER_KEYS = ("kind", "omega_r", "xi", "friction_compensation")
#: The keys of each kind besides ``COMMON_CONTROLLER_KEYS``.
_OWN_KEYS = {"computed_torque": ("acceleration_feedforward",), "pid": ("gravity_compensation",),
             "sliding_mode": ("switching_gain", "boundary_layer")}
KIND_KEYS = {kind: _OWN_KEYS.get(kind, ()) for kind in table.KINDS}
#: The default switching gain k_s (N m, per joint) and boundary layer phi (rad/s) of ``sliding_mode``.
SWITCHING_GAIN = 10.0
BOUNDARY_LAYER = 0.5


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"controller {name} must be a positive number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ControllerSettings:
    """The control law and its gains: computed torque + PID (Eqs. 15-17) or one of the other kinds.

    Parameters
    ----------
    kind : str
        One of ``generated.table.KINDS`` (docs/controllers.md): "computed_torque" (Eqs. 15-17, the
        paper's), "feedforward", "pid", "passivity" (Slotine-Li), "sliding_mode".
    omega_r : float
        Closed-loop pole (rad/s); the PID gains (K_P, K_D, K_I) and, for the passivity laws, lambda = omega_r.
    xi : float
        Damping of the second-order factor; the passivity laws' K = 2 xi omega_r.
    acceleration_feedforward : bool
        ``computed_torque``: add theta_a^d'' to w_c (False: Eq. 17 as printed, the paper preset).
    friction_compensation : bool
        Whether the law adds the model's friction f^ (every kind).
    gravity_compensation : bool
        ``pid``: whether the law adds the model's G^(theta).
    switching_gain : float or (float, float)
        ``sliding_mode``: k_s (N m), one value for both joints or one per joint.
    boundary_layer : float
        ``sliding_mode``: phi (rad/s) of sat(s / phi).

    Raises
    ------
    ValueError
        For an unknown kind, a non-positive gain, or a key of another kind set away from its default.
    """

    kind: str = "computed_torque"
    omega_r: float = 70.0
    xi: float = 1.0
    acceleration_feedforward: bool = False
    friction_compensation: bool = True
    gravity_compensation: bool = True
    switching_gain: tuple = (SWITCHING_GAIN, SWITCHING_GAIN)
    boundary_layer: float = BOUNDARY_LAYER

    def __post_init__(self):
        if self.kind not in KIND_KEYS:
            raise ValueError(f"controller kind must be one of {', '.join(map(repr, KIND_KEYS))}, got {self.kind!r}")
        for name in ("omega_r", "xi", "boundary_layer"):
            _positive(name, getattr(self, name))
        for name in ("acceleration_feedforward", "friction_compensation", "gravity_compensation"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"controller {name} must be true or false, got {getattr(self, name)!r}")
        gain = self.switching_gain
        gains = tuple(gain) if isinstance(gain, (tuple, list)) else (gain, gain)
        if len(gains) != 2:
            raise ValueError(f"controller switching_gain must be one number or two, got {gain!r}")
        object.__setattr__(self, "switching_gain", tuple(_positive("switching_gain", g) for g in gains))
        defaults = ControllerSettings.__dataclass_fields__
        for kind, keys in KIND_KEYS.items():
            for key in keys:
                if kind != self.kind and getattr(self, key) != defaults[key].default:
                    raise ValueError(f"controller {key} is a key of the {kind!r} kind, not of {self.kind!r}")

    @property
    def compensates_measured_friction(self):
        """Whether the law cancels the model's friction at the measured velocity (then only the plant's
        difference from the model acts near v = 0; otherwise the plant's whole Coulomb friction)."""
        return self.friction_compensation and self.kind != "feedforward"

    @property
    def law(self):
        """The name of the control law the roll-outs run (``generated.table.law_name``)."""
        return table.law_name(self.kind, self.friction_compensation, self.gravity_compensation)

    def gains(self):
        """(k_P, k_D, k_I) from omega_r and xi."""
        from generated import fivebar  # CasADi: loaded when a closed loop is built, not when settings are read

        return tuple(float(g) for g in np.asarray(fivebar.pid_gains(self.omega_r, self.xi)).ravel())

    def keys(self):
        """The keys this kind reads, in the order of ``[controller]``: the common ones, then the kind's."""
        return COMMON_CONTROLLER_KEYS + KIND_KEYS[self.kind]

    def describe(self):
        """The kind's keys and values (for meta.json and a study's coordinates)."""
        return {key: (list(getattr(self, key)) if key == "switching_gain" else getattr(self, key))
                for key in self.keys()}


#: The one-step methods of the roll-outs (``generated.fivebar.step_method``), as the reports name them.
STEP_METHODS = {"rk4": "RK4", "rosenbrock2": "Rosenbrock (ode23s, L-stable, order 2)"}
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
    #: SLSQP from the incumbent of every bound of e1, e2, x_P, y_P that the certification leaves uncertified
    #: (``uncertainty.search.every_bound``): True, False, or "auto" (the default): only where the local
    #: refinement used all its rounds without settling (``uncertainty.search.every_bound.stage_runs``).
    polish_every_bound: bool | str = "auto"
