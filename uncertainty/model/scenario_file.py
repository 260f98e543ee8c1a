"""A scenario from nested settings (a TOML file's tables) or a file: one small parser per table.

``from_dict`` starts from the preset the settings name and reads each table
with its own parser, every key checked: an unknown key, a wrong type or an
impossible value raises ``ScenarioError`` naming the key.  The trajectory is
read last and checked point by point against the workspace, so that every key
is refused before anything is computed.
"""

import math
import pathlib
from dataclasses import replace

import numpy as np
import tomllib

from uncertainty.model import trajectory_settings
from uncertainty.model.fuzzy_settings import parse_fuzzy_parameters
from uncertainty.model.inputs import InfeasibleScenarioError, ScenarioError, read_input_file
from uncertainty.model.parameters import INDEX, PARAMETERS
from uncertainty.model.scenario import Scenario, percent, preset
from uncertainty.model.settings import (
    COMMON_CONTROLLER_KEYS,
    KIND_KEYS,
    KNOWN_OUTPUTS,
    MAX_SUBSTEPS,
    ControllerSettings,
)
from uncertainty.model.trajectories import TrajectorySettingError
from uncertainty.model.trajectory import Circle

TOP_LEVEL = ("preset", "robot", "trajectory", "controller", "friction", "integration", "fuzzy", "analysis")
CONTROLLER_KEYS = COMMON_CONTROLLER_KEYS + tuple(key for keys in KIND_KEYS.values() for key in keys)
FRICTION_KEYS = ("v", "d", "coulomb_smoothing")
INTEGRATION_KEYS = ("substeps", "tolerance")
FUZZY_KEYS = ("alpha_levels", "dispersion", "parameters")
ANALYSIS_KEYS = ("outputs", "seed", "population_per_variable", "generations", "stall_generations", "crossover",
                 "mutation", "polish", "polish_every_bound")
#: Parameters that must be positive, and those that must not be negative.
POSITIVE = ("l1_1", "l1_2", "l2_1", "l2_2", "m1_1", "m1_2", "m2_1", "m2_2", "I1_1", "I1_2", "I2_1", "I2_2")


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


def _trajectory_error(error):
    """The ``ScenarioError`` of a trajectory setting error (its key is relative to ``[trajectory]``); an
    ``InfeasibleScenarioError`` when the path is well-formed but out of the robot's reach."""
    kind = InfeasibleScenarioError if error.geometric else ScenarioError
    return kind(f"trajectory.{error.key}: {error.reason}" if error.key else f"trajectory: {error.reason}")


def _robot(table, robot, set_by):
    """``[robot]``: crisp values of any parameter, written into ``robot``; ``set_by`` records each key."""
    for key, value in _table("robot", table, PARAMETERS).items():
        robot[INDEX[key]] = _number(f"robot.{key}", value)
        set_by[key] = f"robot.{key}"


def _friction(friction, robot, set_by):
    """``[friction] v, d``: the coefficients of both active joints, written into ``robot``."""
    for group in ("v", "d"):
        if group in friction:
            for i, value in enumerate(_pair(f"friction.{group}", friction[group])):
                name = f"{group}{i + 1}"
                if name in set_by:
                    raise ScenarioError(f"friction.{group}: {name} is also set by {set_by[name]}")
                robot[INDEX[name]] = value
                set_by[name] = f"friction.{group}"


def _fuzzy_numbers(fuzzy, robot, set_by, base):
    """``[fuzzy.parameters]``: fuzzy numbers of any shape; their nominal is the model's value unless set."""
    if "parameters" not in fuzzy:
        return dict(base.fuzzy_parameters)
    numbers = parse_fuzzy_parameters(fuzzy["parameters"], PARAMETERS)
    for name, number in numbers.items():
        if name not in set_by:
            robot[INDEX[name]] = number.nominal
    return numbers


def _check_robot(robot, set_by):
    """The signs of the model's parameters, naming the key that set a bad one."""
    for key in POSITIVE:
        if robot[INDEX[key]] <= 0:
            raise ScenarioError(f"robot.{key}: must be positive, got {robot[INDEX[key]]!r}")
    if robot[INDEX["m_payload"]] < 0:
        raise ScenarioError(f"{set_by.get('m_payload', 'robot.m_payload')}: must not be negative, "
                            f"got {robot[INDEX['m_payload']]!r}")
    for key in ("v1", "v2", "d1", "d2"):
        if robot[INDEX[key]] < 0:
            raise ScenarioError(f"friction {key}: must not be negative, got {robot[INDEX[key]]!r}")


def _integration(table):
    """``[integration]``: the RK4 substeps per output interval and the tolerance of ``"auto"``, as changes of
    ``SimulationSettings`` (``_simulation`` applies them)."""
    table = _table("integration", table, INTEGRATION_KEYS)
    changes = {}
    if "substeps" in table:
        value = table["substeps"]
        if value != "auto" and (isinstance(value, bool) or not isinstance(value, int)
                                or not 1 <= value <= MAX_SUBSTEPS):
            raise ScenarioError(f"integration.substeps: expected \"auto\" or a whole number from 1 to "
                                f"{MAX_SUBSTEPS}, got {type(value).__name__} {value!r}")
        changes["substeps"] = value
    if "tolerance" in table:
        value = _number("integration.tolerance", table["tolerance"])
        if not 0 < value < 1:
            raise ScenarioError(f"integration.tolerance: must lie in (0, 1) (a fraction of each output's peak "
                                f"width), got {value!r}")
        changes["integration_tolerance"] = value
    return changes


def _check_auto_substeps(changes, base):
    """``integration.substeps = "auto"`` needs ``friction.coulomb_smoothing > 0``; the error names the key the
    file set (the other coming from the preset) and both keys."""
    substeps = changes.get("substeps", base.simulation.substeps)
    smoothing = changes.get("coulomb_smoothing", base.simulation.coulomb_smoothing)
    if substeps != "auto" or smoothing != 0:
        return
    key = "friction.coulomb_smoothing" if "substeps" not in changes else "integration.substeps"
    raise ScenarioError(f"{key}: integration.substeps = \"auto\" needs friction.coulomb_smoothing > 0 (with the "
                        f"exact sign, coulomb_smoothing = 0, the closed loop is discontinuous and no step size "
                        f"converges); set integration.substeps to a whole number from 1 to {MAX_SUBSTEPS} (its "
                        f"discretisation error is then only reported) or friction.coulomb_smoothing > 0")


def _simulation(trajectory_table, friction, integration, base):
    """The time grid (``trajectory.duration``, ``dt``, ``singularity_margin``), ``friction.coulomb_smoothing``
    and the changes of ``[integration]`` (``_integration``), over the base's."""
    changes = dict(integration)
    for key in ("duration", "dt"):
        if key in trajectory_table:
            changes[key] = _number(f"trajectory.{key}", trajectory_table[key], positive=True)
    if "singularity_margin" in trajectory_table:
        margin = _number("trajectory.singularity_margin", trajectory_table["singularity_margin"], nonnegative=True)
        if margin >= 1:
            raise ScenarioError(f"trajectory.singularity_margin: must be below 1 (a sine), got {margin!r}")
        changes["singularity_margin"] = margin
    if "coulomb_smoothing" in friction:
        changes["coulomb_smoothing"] = _number("friction.coulomb_smoothing", friction["coulomb_smoothing"],
                                               nonnegative=True)
    _check_auto_substeps(changes, base)
    try:
        return replace(base.simulation, **changes)
    except ValueError as error:
        raise ScenarioError(f"trajectory.duration: {error}") from None


def _controller(table, base):
    """``[controller]``: the kind, its pole and damping, the compensations and the kind's own keys."""
    if not isinstance(table, dict):
        raise ScenarioError(f"controller: expected a table, got {type(table).__name__} {table!r}")
    kind = table.get("kind", base.controller.kind)
    if not isinstance(kind, str) or kind not in KIND_KEYS:
        raise ScenarioError(f"controller.kind: unknown kind {kind!r}; known: {', '.join(KIND_KEYS)}")
    allowed = COMMON_CONTROLLER_KEYS + KIND_KEYS[kind]
    for key in sorted(set(table) - set(allowed)):
        owner = next((name for name, keys in KIND_KEYS.items() if key in keys), None)
        if owner is None:
            raise ScenarioError(f"controller.{key}: unknown key; allowed: {', '.join(sorted(allowed))}")
        raise ScenarioError(f"controller.{key}: a key of the {owner!r} kind, not of {kind!r} "
                            f"(its keys: {', '.join(allowed)})")
    # The common keys carry over from the base; a kind's own keys too, unless the kind changes (their defaults).
    current = base.controller
    values = {key: getattr(current, key)
              for key in COMMON_CONTROLLER_KEYS[1:] + (KIND_KEYS[kind] if kind == current.kind else ())}
    for key in ("omega_r", "xi", "boundary_layer"):
        if key in table:
            values[key] = _number(f"controller.{key}", table[key], positive=True)
    for key in ("acceleration_feedforward", "friction_compensation", "gravity_compensation"):
        if key in table:
            values[key] = _boolean(f"controller.{key}", table[key])
    if "switching_gain" in table:
        gain = table["switching_gain"]
        gains = gain if isinstance(gain, list) else [gain]
        if len(gains) not in (1, 2):
            raise ScenarioError(f"controller.switching_gain: one number (both joints) or two, got {gain!r}")
        gains = [_number(f"controller.switching_gain[{i}]", g, positive=True) for i, g in enumerate(gains)]
        values["switching_gain"] = gains[0] if len(gains) == 1 else tuple(gains)  # one gain: both joints
    return ControllerSettings(kind=kind, **values)


def _alpha_levels(fuzzy, base):
    """``fuzzy.alpha_levels``: strictly increasing, in [0, 1]."""
    if "alpha_levels" not in fuzzy:
        return base.alpha_levels
    levels = fuzzy["alpha_levels"]
    if not isinstance(levels, list) or not levels:
        raise ScenarioError(f"fuzzy.alpha_levels: expected a non-empty list of numbers, got {levels!r}")
    levels = [_number(f"fuzzy.alpha_levels[{i}]", v) for i, v in enumerate(levels)]
    for i, v in enumerate(levels):
        if not 0 <= v <= 1:
            raise ScenarioError(f"fuzzy.alpha_levels[{i}]: an alpha-level must lie in [0, 1], got {v!r}")
    if any(b <= a for a, b in zip(levels, levels[1:])):
        raise ScenarioError(f"fuzzy.alpha_levels: must be strictly increasing, got {levels!r}")
    return tuple(levels)


def _dispersion(fuzzy, fuzzy_numbers, base):
    """``[fuzzy.dispersion]``: percentages (Eq. 23).

    The preset's dispersions stay unless the file gives its own; those of
    parameters given a fuzzy number in the file give way to it.
    """
    if "dispersion" not in fuzzy:
        return {name: value for name, value in base.dispersion.items() if name not in fuzzy_numbers}
    dispersion = {}
    for key, value in _table("fuzzy.dispersion", fuzzy["dispersion"], PARAMETERS).items():
        dispersion[key] = percent(f"fuzzy.dispersion.{key}", value)
        if key in fuzzy_numbers:
            raise ScenarioError(f"fuzzy.parameters.{key}: also given by fuzzy.dispersion.{key}; give each "
                                f"parameter one fuzzy number")
    return dispersion


def _outputs(outputs):
    if not isinstance(outputs, list) or not outputs or not all(isinstance(o, str) for o in outputs):
        raise ScenarioError(f"analysis.outputs: expected a non-empty list of names, got {outputs!r}")
    for output in outputs:
        if output not in KNOWN_OUTPUTS:
            raise ScenarioError(f"analysis.outputs: unknown output {output!r}; known: {', '.join(KNOWN_OUTPUTS)}")
    if len(set(outputs)) != len(outputs):
        raise ScenarioError(f"analysis.outputs: repeated output in {outputs!r}")
    return tuple(outputs)


def _analysis(table, base):
    """``[analysis]``: the outputs, the seed and the settings of the global search."""
    table = _table("analysis", table, ANALYSIS_KEYS)
    changes = {}
    if "outputs" in table:
        changes["outputs"] = _outputs(table["outputs"])
    if "seed" in table:
        changes["seed"] = _integer("analysis.seed", table["seed"], 0)
    for key in ("population_per_variable", "generations"):
        if key in table:
            changes[key] = _integer(f"analysis.{key}", table[key], 1)
    if "stall_generations" in table:
        changes["stall_generations"] = _integer("analysis.stall_generations", table["stall_generations"], 0)
    if "crossover" in table:
        value = _number("analysis.crossover", table["crossover"])
        if not 0 <= value <= 1:
            raise ScenarioError(f"analysis.crossover: must lie in [0, 1], got {value!r}")
        changes["crossover"] = value
    if "mutation" in table:
        value = _number("analysis.mutation", table["mutation"])
        if not 0 < value <= 2:
            raise ScenarioError(f"analysis.mutation: must lie in (0, 2], got {value!r}")
        changes["mutation"] = value
    if "polish" in table:
        changes["polish"] = _boolean("analysis.polish", table["polish"])
    if "polish_every_bound" in table:
        value = table["polish_every_bound"]
        if value != "auto" and not isinstance(value, bool):
            raise ScenarioError(f"analysis.polish_every_bound: expected true, false or \"auto\", got "
                                f"{type(value).__name__} {value!r}")
        changes["polish_every_bound"] = value
    return replace(base.analysis, **changes)


def _trajectory(table, robot, simulation, base_dir, base):
    """``[trajectory]`` of any kind, checked at every RK4 stage time against the workspace."""
    default_circle = base.trajectory if isinstance(base.trajectory, Circle) else Circle()
    context = trajectory_settings.Context(robot, simulation.duration, simulation.singularity_margin,
                                          None if base_dir is None else pathlib.Path(base_dir), default_circle)
    try:
        trajectory = trajectory_settings.parse(table, context)
        trajectory_settings.check_path(trajectory, robot, simulation)
    except TrajectorySettingError as error:
        raise _trajectory_error(error) from None
    return trajectory


def from_dict(settings, base_dir=None):
    """Build a scenario from nested settings (the structure of the TOML file).

    Parameters
    ----------
    settings : dict
        ``preset`` (default ``"paper"``) and any of the tables ``robot``,
        ``trajectory``, ``controller``, ``friction``, ``integration``, ``fuzzy``
        (with ``dispersion`` and ``parameters``) and ``analysis``.  A parameter given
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
    base = preset(name)
    robot = np.array(base.robot, dtype=float)
    set_by = {}
    _robot(settings.get("robot", {}), robot, set_by)
    friction = _table("friction", settings.get("friction", {}), FRICTION_KEYS)
    _friction(friction, robot, set_by)
    fuzzy = _table("fuzzy", settings.get("fuzzy", {}), FUZZY_KEYS)
    fuzzy_numbers = _fuzzy_numbers(fuzzy, robot, set_by, base)
    _check_robot(robot, set_by)

    trajectory_table = settings.get("trajectory", {})
    try:
        trajectory_settings.kind_of(trajectory_table)
    except TrajectorySettingError as error:
        raise _trajectory_error(error) from None
    integration = _integration(settings.get("integration", {}))
    simulation = _simulation(trajectory_table, friction, integration, base)
    controller = _controller(settings.get("controller", {}), base)
    alpha_levels = _alpha_levels(fuzzy, base)
    dispersion = _dispersion(fuzzy, fuzzy_numbers, base)
    analysis = _analysis(settings.get("analysis", {}), base)
    trajectory = _trajectory(trajectory_table, robot, simulation, base_dir, base)
    return Scenario(robot=robot, trajectory=trajectory, controller=controller, simulation=simulation,
                    alpha_levels=alpha_levels, dispersion=dispersion, analysis=analysis,
                    fuzzy_parameters=fuzzy_numbers)


def load(path):
    """Read a scenario TOML file.

    A missing or unreadable file, invalid TOML and bad keys raise ``ScenarioError``
    (the first two naming the path).  Relative file names in it (``trajectory.file``)
    start from the file's directory.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Scenario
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
