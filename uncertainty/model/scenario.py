"""Scenarios: a preset, a TOML file or keyword settings, validated key by key.

A scenario fixes the robot (nominal parameters, which the controller uses),
the trajectory, the controller, the friction, the fuzzy parameters and the
analysis.  Every key is checked: an unknown key, a wrong type or an impossible
value raises ``ScenarioError`` naming the key.
"""

import math
import pathlib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from numbers import Real

import numpy as np
import tomllib

from uncertainty.model import trajectory_settings
from uncertainty.model.fuzzy import FuzzyNumber
from uncertainty.model.fuzzy_settings import parse_fuzzy_parameters
from uncertainty.model.parameters import INDEX, PARAMETERS, as_parameter_vector, paper_vector
from uncertainty.model.settings import ControllerSettings, SimulationSettings
from uncertainty.model.trajectories import TrajectorySettingError
from uncertainty.model.trajectory import Circle, Trajectory

OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
PRESETS = ("paper",)


class ScenarioError(ValueError):
    """An invalid scenario setting; the message names the key."""


def file_error(path, error, key=None):
    """A one-line ``ScenarioError`` for an input file that cannot be read.

    Parameters
    ----------
    path : str or os.PathLike
        The file, as the user named it.
    error : OSError
        What opening or reading it raised.
    key : str, optional
        The dotted key that names the file (e.g. ``"trajectory.file"``); the
        message starts with it when given, else with the path.

    Returns
    -------
    ScenarioError
        ``"<key>: <path>: no such file"``, ``"... is a directory, not a file"`` or
        ``"... cannot be read: <reason>"``.
    """
    if isinstance(error, FileNotFoundError):
        reason = "no such file"
    elif isinstance(error, IsADirectoryError):
        reason = "is a directory, not a file"
    else:
        reason = f"cannot be read: {error.strerror or error}"
    prefix = f"{key}: " if key else ""
    return ScenarioError(f"{prefix}{path}: {reason}")


def read_input_file(path, key=None):
    """The bytes of an input file; a missing or unreadable file raises ``ScenarioError`` (``file_error``).

    Parameters
    ----------
    path : str or os.PathLike
    key : str, optional
        The dotted key that names the file, for the message.

    Returns
    -------
    bytes
    """
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except OSError as error:
        raise file_error(path, error, key) from None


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


@dataclass(frozen=True)
class Scenario:
    """Everything an analysis run depends on.

    Attributes
    ----------
    robot : numpy.ndarray
        Nominal parameters (order of ``PARAMETERS``), used by the controller and
        as the centre of every fuzzy parameter.
    trajectory : uncertainty.model.trajectory.Trajectory
        Any kind (``uncertainty.model.trajectory_settings.KINDS``); the paper's circle by default.
    controller : ControllerSettings
    simulation : SimulationSettings
    alpha_levels : tuple of float
        Increasing, in [0, 1].
    dispersion : dict
        Parameter name -> p (percent, ``0 <= p < 100``) of the triangular number
        x (1 - p/100, 1, 1 + p/100) around the robot's value x (Eq. 23).
    analysis : AnalysisSettings
    fuzzy_parameters : dict
        Parameter name -> ``uncertainty.model.fuzzy.FuzzyNumber`` of any shape, in the
        parameter's own unit; the robot's value of that parameter (the
        controller's model and the analysis' nominal point) must lie in the
        number's support.  A name may be in ``dispersion`` or here, not both.

    Notes
    -----
    A parameter is uncertain when its fuzzy number has a support of positive
    width; a dispersion of 0 (or of a parameter whose value is 0) or a crisp
    fuzzy number is allowed and leaves the parameter crisp.  Bad settings raise
    ``ScenarioError`` naming the key (``fuzzy.dispersion.<name>``,
    ``fuzzy.parameters.<name>``, ``robot``).
    """

    robot: np.ndarray = field(default_factory=paper_vector)
    trajectory: Trajectory = field(default_factory=Circle)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    alpha_levels: tuple = (0.0, 0.5, 1.0)
    dispersion: dict = field(default_factory=lambda: {"v1": 5.0, "v2": 5.0, "d1": 5.0, "d2": 5.0})
    analysis: AnalysisSettings = field(default_factory=AnalysisSettings)
    fuzzy_parameters: dict = field(default_factory=dict)

    def __post_init__(self):
        try:
            robot = as_parameter_vector(self.robot, "robot")
        except (TypeError, ValueError) as error:
            raise ScenarioError(f"robot: {error}") from None
        object.__setattr__(self, "robot", robot)
        dispersion = {name: _percent(f"fuzzy.dispersion.{name}", value)
                      for name, value in _parameter_table("fuzzy.dispersion", self.dispersion).items()}
        numbers = _parameter_table("fuzzy.parameters", self.fuzzy_parameters)
        for name, number in numbers.items():
            key = f"fuzzy.parameters.{name}"
            if not isinstance(number, FuzzyNumber):
                hint = " (a dispersion in percent goes in dispersion)" if isinstance(number, Real) else ""
                raise ScenarioError(f"{key}: expected an uncertainty.model.fuzzy.FuzzyNumber, "
                                    f"got {type(number).__name__} {number!r}{hint}")
            if name in dispersion:
                raise ScenarioError(f"{key}: also given by fuzzy.dispersion.{name}; give each parameter one "
                                    f"fuzzy number")
            lower, upper = number.support
            value = float(robot[INDEX[name]])
            if not lower <= value <= upper:
                raise ScenarioError(f"{key}: the robot's (model's) value {value!r} lies outside the support "
                                    f"[{lower!r}, {upper!r}] of its fuzzy number; set robot.{name} inside it "
                                    f"(e.g. to the number's nominal, {number.nominal!r})")
        object.__setattr__(self, "dispersion", dispersion)
        object.__setattr__(self, "fuzzy_parameters", numbers)

    def _all_numbers(self):
        """{name: FuzzyNumber} of every parameter given a dispersion or a fuzzy number, crisp ones included."""
        numbers = {}
        for name in PARAMETERS:
            if name in self.fuzzy_parameters:
                numbers[name] = self.fuzzy_parameters[name]
            elif name in self.dispersion:
                numbers[name] = FuzzyNumber.from_dispersion(float(self.robot[INDEX[name]]), self.dispersion[name])
        return numbers

    def fuzzy_numbers(self):
        """The fuzzy number of every uncertain parameter.

        Returns
        -------
        dict
            Name -> ``FuzzyNumber``, in the order of ``PARAMETERS``: the numbers of
            ``fuzzy_parameters`` as given, and the triangular numbers of
            ``dispersion`` around the robot's value (``FuzzyNumber.from_dispersion``).
            Parameters whose number has a support of zero width are crisp and left out.
        """
        return {name: number for name, number in self._all_numbers().items()
                if number.support[1] > number.support[0]}

    @property
    def uncertain(self):
        """Names of the uncertain parameters (``fuzzy_numbers``), in the order of ``PARAMETERS``."""
        return tuple(self.fuzzy_numbers())

    def require_uncertain(self):
        """``fuzzy_numbers()``, or ``ScenarioError`` when nothing is fuzzy (an analysis needs something).

        Returns
        -------
        dict
            Name -> ``FuzzyNumber`` of the uncertain parameters (at least one).
        """
        numbers = self.fuzzy_numbers()
        if numbers:
            return numbers
        key = "fuzzy.dispersion" if self.dispersion or not self.fuzzy_parameters else "fuzzy.parameters"
        if not self.dispersion and not self.fuzzy_parameters:
            raise ScenarioError(f"{key}: nothing is fuzzy: no parameter has a dispersion or a fuzzy number; "
                                f"an analysis needs at least one uncertain parameter")
        reasons = []
        if self.dispersion:
            zero_values = any(percent > 0 for percent in self.dispersion.values())
            reasons.append("every dispersion is 0" + (" or of a parameter whose value is 0" if zero_values else ""))
        if self.fuzzy_parameters:
            reasons.append("every fuzzy number is crisp")
        listing = [f"{name} = {percent:g} %" + (" of 0" if percent else "")
                   for name, percent in self.dispersion.items()]
        listing += [f"fuzzy.parameters.{name} = {number.nominal!r}"
                    for name, number in self.fuzzy_parameters.items()]
        raise ScenarioError(f"{key}: nothing is fuzzy: {' and '.join(reasons)} ({', '.join(listing)}); an analysis "
                            f"needs at least one parameter whose fuzzy number has a support of positive width")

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
            "fuzzy": {"alpha_levels": list(self.alpha_levels), "dispersion": dict(self.dispersion),
                      "parameters": {name: describe_fuzzy_number(number)
                                     for name, number in self.fuzzy_parameters.items()},
                      "numbers": {name: describe_fuzzy_number(number)
                                  for name, number in self.fuzzy_numbers().items()}},
            "analysis": {"outputs": list(self.analysis.outputs), "seed": self.analysis.seed,
                         "population_per_variable": self.analysis.population_per_variable,
                         "generations": self.analysis.generations,
                         "stall_generations": self.analysis.stall_generations, "crossover": self.analysis.crossover,
                         "mutation": self.analysis.mutation, "polish": self.analysis.polish},
        }


def describe_fuzzy_number(number):
    """A fuzzy number as plain settings: its shape, breakpoints and memberships.

    Parameters
    ----------
    number : uncertainty.model.fuzzy.FuzzyNumber

    Returns
    -------
    dict
        ``{"shape": "triangular" | "trapezoidal" | "piecewise_linear", "points": [...],
        "memberships": [...]}``.
    """
    shapes = {(0.0, 1.0, 0.0): "triangular", (0.0, 1.0, 1.0, 0.0): "trapezoidal"}
    return {"shape": shapes.get(number.memberships, "piecewise_linear"), "points": list(number.points),
            "memberships": list(number.memberships)}


def _parameter_table(key, table):
    """A copy of a mapping from parameter names; ``ScenarioError`` for another type or an unknown name."""
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{key}: expected a mapping of parameter name to value, got "
                            f"{type(table).__name__} {table!r}")
    for name in table:
        if name not in INDEX:
            raise ScenarioError(f"{key}.{name}: unknown key; allowed: {', '.join(sorted(PARAMETERS))}")
    return dict(table)


def _percent(key, value):
    """A dispersion in percent, ``0 <= value < 100``, as a float; ``ScenarioError`` naming ``key`` otherwise."""
    if isinstance(value, FuzzyNumber):
        name = key.rsplit(".", 1)[-1]
        raise ScenarioError(f"{key}: a dispersion is a percentage, got a FuzzyNumber; give fuzzy numbers of any "
                            f"shape in fuzzy_parameters (fuzzy.parameters.{name})")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise ScenarioError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
    percent = float(value)
    if not math.isfinite(percent):
        raise ScenarioError(f"{key}: must be finite, got {value!r}")
    if percent < 0:
        raise ScenarioError(f"{key}: a dispersion must not be negative, got {percent!r}")
    if percent >= 100:
        raise ScenarioError(f"{key}: a dispersion must be below 100 %, got {percent!r}")
    return percent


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
FUZZY_KEYS = ("alpha_levels", "dispersion", "parameters")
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
        ``dispersion`` and ``parameters``) and ``analysis``.  A parameter given
        a fuzzy number in ``fuzzy.parameters`` takes the number's nominal (the
        midpoint of its core) as its model value unless ``robot`` or
        ``friction`` sets it (then that value must lie in the number's support).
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
                set_by[name_i] = f"friction.{group}"
    fuzzy = _table("fuzzy", settings.get("fuzzy", {}), FUZZY_KEYS)
    fuzzy_numbers = dict(scenario.fuzzy_parameters)
    if "parameters" in fuzzy:
        fuzzy_numbers = parse_fuzzy_parameters(fuzzy["parameters"], PARAMETERS)
        for name, number in fuzzy_numbers.items():
            # The controller's model takes the number's nominal (its core's midpoint) unless set.
            if name not in set_by:
                robot[INDEX[name]] = number.nominal
    for key in ("l1_1", "l1_2", "l2_1", "l2_2", "m1_1", "m1_2", "m2_1", "m2_2", "I1_1", "I1_2", "I2_1", "I2_2"):
        if robot[INDEX[key]] <= 0:
            raise ScenarioError(f"robot.{key}: must be positive, got {robot[INDEX[key]]!r}")
    for key in ("m_payload",):  # a parameter of the model with a payload
        if key in INDEX and robot[INDEX[key]] < 0:
            raise ScenarioError(f"{set_by.get(key, 'robot.' + key)}: must not be negative, got {robot[INDEX[key]]!r}")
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
    # The preset's dispersions stay unless the file gives its own; those of parameters
    # given a fuzzy number in the file give way to it.
    dispersion = {name: percent for name, percent in scenario.dispersion.items() if name not in fuzzy_numbers}
    if "dispersion" in fuzzy:
        table = _table("fuzzy.dispersion", fuzzy["dispersion"], PARAMETERS)
        dispersion = {}
        for key, value in table.items():
            dispersion[key] = _percent(f"fuzzy.dispersion.{key}", value)
            if key in fuzzy_numbers:
                raise ScenarioError(f"fuzzy.parameters.{key}: also given by fuzzy.dispersion.{key}; give each "
                                    f"parameter one fuzzy number")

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
                    alpha_levels=alpha_levels, dispersion=dispersion, analysis=analysis,
                    fuzzy_parameters=fuzzy_numbers)


def load(path):
    """Read a scenario TOML file.

    A missing or unreadable file, invalid TOML and bad keys raise ``ScenarioError``
    (the first two naming the path).  Relative file names in it (``trajectory.file``)
    start from the file's directory.
    """
    path = pathlib.Path(path)
    data = read_input_file(path)
    try:
        settings = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{path}: not valid TOML: not UTF-8 text (byte {error.start})") from None
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: not valid TOML: {error}") from None
    return from_dict(settings, base_dir=path.parent)
