"""Scenarios: a preset, a TOML file or keyword settings, validated key by key.

A scenario fixes the robot (nominal parameters, which the controller uses),
the trajectory, the controller, the friction, the fuzzy parameters and the
analysis.  Every key is checked: an unknown key, a wrong type or an impossible
value raises ``ScenarioError`` naming the key.
"""

import math
import pathlib
from dataclasses import dataclass, field, replace

import numpy as np
import tomllib

from uncertainty import trajectory_settings
from uncertainty.parameters import INDEX, PARAMETERS, paper_vector
from uncertainty.simulate import ControllerSettings, SimulationSettings, Simulator
from uncertainty.trajectories import TrajectorySettingError
from uncertainty.trajectory import Circle, Trajectory

OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
PRESETS = ("paper",)


class ScenarioError(ValueError):
    """An invalid scenario setting; the message names the key."""


@dataclass(frozen=True)
class AnalysisSettings:
    """How the fuzzy response is computed (Eq. 22 by alpha-level optimisation)."""

    outputs: tuple = OUTPUTS
    seed: int = 0
    population_per_variable: int = 10
    generations: int = 100
    #: DE stops once this many generations in a row have moved no bound by more
    #: than ``uncertainty.analysis.STALL_TOLERANCE`` of its peak (0: all generations).
    stall_generations: int = 10
    crossover: float = 0.8
    mutation: float = 0.8
    polish: bool = True


@dataclass(frozen=True)
class Scenario:
    """Everything an analysis run depends on.

    Attributes
    ----------
    robot : numpy.ndarray
        Nominal parameters (order of ``PARAMETERS``), used by the controller and
        as the centre of every fuzzy parameter.
    trajectory : uncertainty.trajectory.Trajectory
        Any kind (``uncertainty.trajectory_settings.KINDS``); the paper's circle by default.
    controller : ControllerSettings
    simulation : SimulationSettings
    alpha_levels : tuple of float
        Increasing, in [0, 1].
    dispersion : dict
        Parameter name -> p (percent) of the triangular number x (1 - p/100, 1, 1 + p/100).
    analysis : AnalysisSettings
    """

    robot: np.ndarray = field(default_factory=paper_vector)
    trajectory: Trajectory = field(default_factory=Circle)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    alpha_levels: tuple = (0.0, 0.5, 1.0)
    dispersion: dict = field(default_factory=lambda: {"v1": 5.0, "v2": 5.0, "d1": 5.0, "d2": 5.0})
    analysis: AnalysisSettings = field(default_factory=AnalysisSettings)

    def simulator(self):
        """The closed loop of this scenario (the trajectory is checked here)."""
        return Simulator(self.trajectory, self.robot, self.controller, self.simulation)

    @property
    def uncertain(self):
        """Names of the fuzzy parameters, in the order of ``PARAMETERS``."""
        return tuple(name for name in PARAMETERS if name in self.dispersion)

    def to_dict(self):
        """Plain settings (for meta.json)."""
        return {
            "robot": dict(zip(PARAMETERS, np.asarray(self.robot).tolist())),
            "trajectory": self.trajectory.describe(),
            "controller": {"omega_r": self.controller.omega_r, "xi": self.controller.xi,
                           "acceleration_feedforward": self.controller.acceleration_feedforward},
            "simulation": {"duration": self.simulation.duration, "dt": self.simulation.dt,
                           "coulomb_smoothing": self.simulation.coulomb_smoothing,
                           "singularity_margin": self.simulation.singularity_margin},
            "fuzzy": {"alpha_levels": list(self.alpha_levels), "dispersion": dict(self.dispersion)},
            "analysis": {"outputs": list(self.analysis.outputs), "seed": self.analysis.seed,
                         "population_per_variable": self.analysis.population_per_variable,
                         "generations": self.analysis.generations,
                         "stall_generations": self.analysis.stall_generations, "crossover": self.analysis.crossover,
                         "mutation": self.analysis.mutation, "polish": self.analysis.polish},
        }


def preset(name="paper"):
    """The named preset; only ``"paper"`` (PRESET.md) exists."""
    if name not in PRESETS:
        raise ScenarioError(f"preset: unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return Scenario()


def _number(key, value, positive=False, nonnegative=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{key}: must be finite, got {value!r}")
    if positive and value <= 0:
        raise ScenarioError(f"{key}: must be positive, got {value!r}")
    if nonnegative and value < 0:
        raise ScenarioError(f"{key}: must not be negative, got {value!r}")
    return value


def _integer(key, value, minimum):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"{key}: expected an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ScenarioError(f"{key}: must be at least {minimum}, got {value!r}")
    return value


def _boolean(key, value):
    if not isinstance(value, bool):
        raise ScenarioError(f"{key}: expected true or false, got {type(value).__name__} {value!r}")
    return value


def _pair(key, value):
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ScenarioError(f"{key}: expected a list of two numbers, got {value!r}")
    return tuple(_number(f"{key}[{i}]", v) for i, v in enumerate(value))


def _table(key, value, allowed):
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {type(value).__name__} {value!r}")
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise ScenarioError(f"{key}.{unknown[0]}: unknown key; allowed: {', '.join(sorted(allowed))}")
    return value


TOP_LEVEL = ("preset", "robot", "trajectory", "controller", "friction", "fuzzy", "analysis")
CONTROLLER_KEYS = ("omega_r", "xi", "acceleration_feedforward")
FRICTION_KEYS = ("v", "d", "coulomb_smoothing")
FUZZY_KEYS = ("alpha_levels", "dispersion")
ANALYSIS_KEYS = ("outputs", "seed", "population_per_variable", "generations", "stall_generations", "crossover",
                 "mutation", "polish")


def _trajectory_error(error):
    """The ``ScenarioError`` of a trajectory setting error (its key is relative to ``[trajectory]``)."""
    return ScenarioError(f"trajectory.{error.key}: {error.reason}" if error.key else f"trajectory: {error.reason}")


def from_dict(settings, base_dir=None):
    """Build a scenario from nested settings (the structure of the TOML file).

    Parameters
    ----------
    settings : dict
        ``preset`` (default ``"paper"``) and any of the tables ``robot``,
        ``trajectory``, ``controller``, ``friction``, ``fuzzy`` (with
        ``dispersion``) and ``analysis``.
    base_dir : str or pathlib.Path, optional
        Directory that relative file names (``trajectory.file``) start from;
        default the current directory.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the key; the trajectory is checked point by point (at every
        RK4 stage time) against the workspace and the singularity margin.
    """
    _table("scenario", settings, TOP_LEVEL)
    name = settings.get("preset", "paper")
    if not isinstance(name, str):
        raise ScenarioError(f"preset: expected a string, got {name!r}")
    scenario = preset(name)
    robot = np.array(scenario.robot, dtype=float)
    set_by = {}

    for key, value in _table("robot", settings.get("robot", {}), PARAMETERS).items():
        robot[INDEX[key]] = _number(f"robot.{key}", value)
        set_by[key] = f"robot.{key}"

    friction = _table("friction", settings.get("friction", {}), FRICTION_KEYS)
    for group in ("v", "d"):
        if group in friction:
            for i, value in enumerate(_pair(f"friction.{group}", friction[group])):
                name_i = f"{group}{i + 1}"
                if name_i in set_by:
                    raise ScenarioError(f"friction.{group}: {name_i} is also set by {set_by[name_i]}")
                robot[INDEX[name_i]] = value
    for key in ("l1_1", "l1_2", "l2_1", "l2_2", "m1_1", "m1_2", "m2_1", "m2_2", "I1_1", "I1_2", "I2_1", "I2_2"):
        if robot[INDEX[key]] <= 0:
            raise ScenarioError(f"robot.{key}: must be positive, got {robot[INDEX[key]]!r}")
    for key in ("v1", "v2", "d1", "d2"):
        if robot[INDEX[key]] < 0:
            raise ScenarioError(f"friction {key}: must not be negative, got {robot[INDEX[key]]!r}")

    trajectory_table = settings.get("trajectory", {})
    try:
        trajectory_settings.kind_of(trajectory_table)
    except TrajectorySettingError as error:
        raise _trajectory_error(error) from None

    simulation = scenario.simulation
    simulation_changes = {}
    for key in ("duration", "dt"):
        if key in trajectory_table:
            simulation_changes[key] = _number(f"trajectory.{key}", trajectory_table[key], positive=True)
    if "singularity_margin" in trajectory_table:
        margin = _number("trajectory.singularity_margin", trajectory_table["singularity_margin"],
                         nonnegative=True)
        if margin >= 1:
            raise ScenarioError(f"trajectory.singularity_margin: must be below 1 (a sine), got {margin!r}")
        simulation_changes["singularity_margin"] = margin
    if "coulomb_smoothing" in friction:
        simulation_changes["coulomb_smoothing"] = _number("friction.coulomb_smoothing",
                                                          friction["coulomb_smoothing"], nonnegative=True)
    try:
        simulation = replace(simulation, **simulation_changes)
    except ValueError as error:
        raise ScenarioError(f"trajectory.duration: {error}") from None
    default_circle = scenario.trajectory if isinstance(scenario.trajectory, Circle) else Circle()
    context = trajectory_settings.Context(robot, simulation.duration, simulation.singularity_margin,
                                          None if base_dir is None else pathlib.Path(base_dir), default_circle)
    try:
        trajectory = trajectory_settings.parse(trajectory_table, context)
        trajectory_settings.check_path(trajectory, robot, simulation)
    except TrajectorySettingError as error:
        raise _trajectory_error(error) from None

    controller_settings = _table("controller", settings.get("controller", {}), CONTROLLER_KEYS)
    controller_changes = {}
    for key in ("omega_r", "xi"):
        if key in controller_settings:
            controller_changes[key] = _number(f"controller.{key}", controller_settings[key], positive=True)
    if "acceleration_feedforward" in controller_settings:
        controller_changes["acceleration_feedforward"] = _boolean(
            "controller.acceleration_feedforward", controller_settings["acceleration_feedforward"])
    controller = replace(scenario.controller, **controller_changes)

    fuzzy = _table("fuzzy", settings.get("fuzzy", {}), FUZZY_KEYS)
    alpha_levels = scenario.alpha_levels
    if "alpha_levels" in fuzzy:
        levels = fuzzy["alpha_levels"]
        if not isinstance(levels, list) or not levels:
            raise ScenarioError(f"fuzzy.alpha_levels: expected a non-empty list of numbers, got {levels!r}")
        levels = [_number(f"fuzzy.alpha_levels[{i}]", v) for i, v in enumerate(levels)]
        for i, v in enumerate(levels):
            if not 0 <= v <= 1:
                raise ScenarioError(f"fuzzy.alpha_levels[{i}]: an alpha-level must lie in [0, 1], got {v!r}")
        if any(b <= a for a, b in zip(levels, levels[1:])):
            raise ScenarioError(f"fuzzy.alpha_levels: must be strictly increasing, got {levels!r}")
        alpha_levels = tuple(levels)
    dispersion = dict(scenario.dispersion)
    if "dispersion" in fuzzy:
        table = _table("fuzzy.dispersion", fuzzy["dispersion"], PARAMETERS)
        dispersion = {}
        for key, value in table.items():
            percent = _number(f"fuzzy.dispersion.{key}", value)
            if percent < 0:
                raise ScenarioError(f"fuzzy.dispersion.{key}: a dispersion must not be negative, got {percent!r}")
            if percent >= 100:
                raise ScenarioError(f"fuzzy.dispersion.{key}: a dispersion must be below 100 %, got {percent!r}")
            dispersion[key] = percent

    analysis_settings = _table("analysis", settings.get("analysis", {}), ANALYSIS_KEYS)
    analysis_changes = {}
    if "outputs" in analysis_settings:
        outputs = analysis_settings["outputs"]
        if not isinstance(outputs, list) or not outputs or not all(isinstance(o, str) for o in outputs):
            raise ScenarioError(f"analysis.outputs: expected a non-empty list of names, got {outputs!r}")
        for o in outputs:
            if o not in OUTPUTS:
                raise ScenarioError(f"analysis.outputs: unknown output {o!r}; known: {', '.join(OUTPUTS)}")
        if len(set(outputs)) != len(outputs):
            raise ScenarioError(f"analysis.outputs: repeated output in {outputs!r}")
        analysis_changes["outputs"] = tuple(outputs)
    if "seed" in analysis_settings:
        analysis_changes["seed"] = _integer("analysis.seed", analysis_settings["seed"], 0)
    for key in ("population_per_variable", "generations"):
        if key in analysis_settings:
            analysis_changes[key] = _integer(f"analysis.{key}", analysis_settings[key], 1)
    if "stall_generations" in analysis_settings:
        analysis_changes["stall_generations"] = _integer("analysis.stall_generations",
                                                         analysis_settings["stall_generations"], 0)
    if "crossover" in analysis_settings:
        value = _number("analysis.crossover", analysis_settings["crossover"])
        if not 0 <= value <= 1:
            raise ScenarioError(f"analysis.crossover: must lie in [0, 1], got {value!r}")
        analysis_changes["crossover"] = value
    if "mutation" in analysis_settings:
        value = _number("analysis.mutation", analysis_settings["mutation"])
        if not 0 < value <= 2:
            raise ScenarioError(f"analysis.mutation: must lie in (0, 2], got {value!r}")
        analysis_changes["mutation"] = value
    if "polish" in analysis_settings:
        analysis_changes["polish"] = _boolean("analysis.polish", analysis_settings["polish"])
    analysis = replace(scenario.analysis, **analysis_changes)

    return Scenario(robot=robot, trajectory=trajectory, controller=controller, simulation=simulation,
                    alpha_levels=alpha_levels, dispersion=dispersion, analysis=analysis)


def load(path):
    """Read a scenario TOML file; syntax errors and bad keys raise ``ScenarioError``.

    Relative file names in it (``trajectory.file``) start from the file's directory.
    """
    path = pathlib.Path(path)
    try:
        with open(path, "rb") as handle:
            settings = tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: not valid TOML: {error}") from None
    except OSError as error:
        raise ScenarioError(f"{path}: cannot be read: {error.strerror or error}") from None
    return from_dict(settings, base_dir=path.parent)
