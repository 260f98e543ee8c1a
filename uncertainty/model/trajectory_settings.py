"""The ``[trajectory]`` table of a scenario: one parser per trajectory kind, and their registry.

``KINDS`` names every kind: its class, its keys and its parser.  Keys shared by
every kind (``duration``, ``dt``, ``singularity_margin``) belong to the
simulation and are read by ``uncertainty.model.scenario``; the rest of the table goes
to the kind's parser.  Every error is a
``uncertainty.model.trajectories.TrajectorySettingError`` whose ``key`` is relative
to the table (``radius``, ``points[2]``, ``file``; empty for the path as a
whole), which ``uncertainty.model.scenario`` reports as ``trajectory.<key>: ...``.
A new kind is one class (``uncertainty.model.trajectories``), one parser and one
entry of ``KINDS`` here, plus its tests.
"""

import pathlib
from dataclasses import dataclass, replace

import numpy as np

from uncertainty.model import workspace
from uncertainty.model.trajectories import (
    Line,
    Samples,
    SamplesFileError,
    TrajectorySettingError,
    ViaPoints,
    finite_number,
    read_samples,
)
from uncertainty.model.trajectory import Circle, TrajectoryError, check_reachable, sample_reference

#: Keys of ``[trajectory]`` that every kind accepts (all but ``kind`` are simulation settings).
SHARED_KEYS = ("kind", "duration", "dt", "singularity_margin")
DEFAULT_KIND = "circle"


@dataclass(frozen=True)
class Context:
    """What a kind's parser checks its settings against.

    Attributes
    ----------
    robot : numpy.ndarray
        The nominal (model) parameters, whose geometry reaches the points.
    duration : float
        Simulated time (s); every motion must end by then.
    singularity_margin : float
        Least admissible singularity measure at every point.
    base_dir : pathlib.Path or None
        Directory that relative file names start from (None: the current directory).
    circle : Circle
        The preset's circle, which the circle keys change.
    """

    robot: np.ndarray
    duration: float
    singularity_margin: float
    base_dir: pathlib.Path = None
    circle: Circle = Circle()


@dataclass(frozen=True)
class Kind:
    """One trajectory kind of the ``[trajectory]`` table."""

    name: str
    trajectory_class: type
    keys: tuple
    required: tuple
    parse: object  # callable (table, Context) -> Trajectory

    @property
    def allowed(self):
        """Every key a table of this kind may have."""
        return tuple(sorted(SHARED_KEYS + self.keys))


def _positive(key, value):
    value = finite_number(key, value)
    if value <= 0:
        raise TrajectorySettingError(key, f"must be positive, got {value!r}")
    return value


def _list(key, value, what):
    if not isinstance(value, (list, tuple)):
        raise TrajectorySettingError(key, f"expected a list of {what}, got {type(value).__name__} {value!r}")
    return value


def _reachable(key, point, context):
    """Refuse a point out of reach, out of the working mode or within the singularity margin."""
    try:
        workspace.inverse_kinematics(point, context.robot, context.singularity_margin)
    except workspace.WorkspaceError as error:
        raise TrajectorySettingError(key, str(error), geometric=True) from None


def _ends_by_duration(key, motion_time, context):
    if motion_time > context.duration:
        raise TrajectorySettingError(key, f"the motion must end by trajectory.duration = {context.duration:g} s, "
                                          f"got {motion_time:g} s")


def parse_circle(table, context):
    """``kind = "circle"``: centre, radius, period, direction, start_angle (the preset's where not given)."""
    changes = {}
    if "centre" in table:
        centre = _list("centre", table["centre"], "two numbers")
        if len(centre) != 2:
            raise TrajectorySettingError("centre", f"expected a list of two numbers, got {centre!r}")
        changes["centre"] = tuple(finite_number(f"centre[{i}]", v) for i, v in enumerate(centre))
    for key in ("radius", "period"):
        if key in table:
            changes[key] = _positive(key, table[key])
    if "direction" in table:
        direction = table["direction"]
        if direction not in ("counter-clockwise", "clockwise"):
            raise TrajectorySettingError("direction", f"expected \"counter-clockwise\" or \"clockwise\", "
                                                      f"got {direction!r}")
        changes["direction"] = 1 if direction == "counter-clockwise" else -1
    if "start_angle" in table:
        changes["start_angle"] = finite_number("start_angle", table["start_angle"])
    return replace(context.circle, **changes)


def parse_line(table, context):
    """``kind = "line"``: start, end, motion_time; profile (default quintic), blend_time (trapezoidal only)."""
    profile = table.get("profile", "quintic")
    if not isinstance(profile, str):
        raise TrajectorySettingError("profile", f"expected a string, got {type(profile).__name__} {profile!r}")
    line = Line(table["start"], table["end"], table["motion_time"], profile, table.get("blend_time"))
    _ends_by_duration("motion_time", line.motion_time, context)
    for key in ("start", "end"):
        _reachable(key, getattr(line, key), context)
    return line


def parse_via_points(table, context):
    """``kind = "via_points"``: points (list of [x, y]) and times (first 0, strictly increasing)."""
    points = _list("points", table["points"], "points [x, y]")
    times = _list("times", table["times"], "times")
    path = ViaPoints(points, times)
    _ends_by_duration(f"times[{len(path.times) - 1}]", path.motion_time, context)
    for i, point in enumerate(path.points):
        _reachable(f"points[{i}]", point, context)
    return path


def parse_samples(table, context):
    """``kind = "samples"``: file, a CSV file ``t,x,y`` (relative to the scenario file's directory)."""
    name = table["file"]
    if not isinstance(name, str) or not name:
        raise TrajectorySettingError("file", f"expected a file name, got {type(name).__name__} {name!r}")
    path = pathlib.Path(name)
    if not path.is_absolute() and context.base_dir is not None:
        path = pathlib.Path(context.base_dir) / path
    try:
        samples = read_samples(path)
    except SamplesFileError as error:
        raise TrajectorySettingError("file", str(error)) from None
    last_row = len(samples.t) + 1
    if samples.motion_time > context.duration:
        raise TrajectorySettingError("file", f"{path}, row {last_row}: the samples end at t = "
                                             f"{samples.motion_time:g} s, after trajectory.duration = "
                                             f"{context.duration:g} s")
    xy = np.array(samples.xy)
    try:
        check_reachable(np.array(samples.t), xy, context.robot, context.singularity_margin)
    except TrajectoryError:
        for row, point in enumerate(xy, start=2):
            try:
                workspace.inverse_kinematics(point, context.robot, context.singularity_margin)
            except workspace.WorkspaceError as error:
                raise TrajectorySettingError("file", f"{path}, row {row}: {error}", geometric=True) from None
        raise  # pragma: no cover (both checks refuse the same points)
    return samples


KINDS = {kind.name: kind for kind in (
    Kind("circle", Circle, ("centre", "radius", "period", "direction", "start_angle"), (), parse_circle),
    Kind("line", Line, ("start", "end", "motion_time", "profile", "blend_time"), ("start", "end", "motion_time"),
         parse_line),
    Kind("via_points", ViaPoints, ("points", "times"), ("points", "times"), parse_via_points),
    Kind("samples", Samples, ("file",), ("file",), parse_samples),
)}


def kind_of(table):
    """The ``Kind`` a ``[trajectory]`` table asks for, once its keys are checked.

    Raises
    ------
    TrajectorySettingError
        For a table that is not a table, an unknown kind, a key the kind does
        not have (naming the kinds that have it) or a required key missing.
    """
    if not isinstance(table, dict):
        raise TrajectorySettingError("", f"expected a table, got {type(table).__name__} {table!r}")
    name = table.get("kind", DEFAULT_KIND)
    if not isinstance(name, str):
        raise TrajectorySettingError("kind", f"expected a string, got {type(name).__name__} {name!r}")
    if name not in KINDS:
        raise TrajectorySettingError("kind", f"unknown kind {name!r}; known: {', '.join(sorted(KINDS))}")
    kind = KINDS[name]
    for key in sorted(table):
        if key in kind.allowed:
            continue
        owners = [other.name for other in KINDS.values() if key in other.keys]
        if owners:
            kinds = " and ".join(f'"{owner}"' for owner in owners)
            raise TrajectorySettingError(key, f"not a key of kind \"{name}\" (a key of kind {kinds}); "
                                              f"allowed: {', '.join(kind.allowed)}")
        raise TrajectorySettingError(key, f"unknown key; allowed: {', '.join(kind.allowed)}")
    for key in kind.required:
        if key not in table:
            raise TrajectorySettingError(key, f"missing; kind \"{name}\" needs {', '.join(kind.required)}")
    return kind


def parse(table, context):
    """The trajectory of a ``[trajectory]`` table (shared keys aside), its points checked.

    Parameters
    ----------
    table : dict
        The table as read from TOML.
    context : Context

    Returns
    -------
    uncertainty.model.trajectory.Trajectory

    Raises
    ------
    TrajectorySettingError
        Naming the key (relative to the table).
    """
    kind = kind_of(table)
    return kind.parse({key: value for key, value in table.items() if key not in SHARED_KEYS}, context)


def check_path(trajectory, robot, simulation):
    """Refuse a path any RK4 stage point of which is unreachable or within the singularity margin.

    This is the simulator's own check (``uncertainty.model.trajectory.sample_reference``
    at every stage time), run once when the scenario is read so that a bad path
    fails before anything is computed or written; the error names the time and
    the point, with the empty key (the trajectory as a whole).
    """
    try:
        sample_reference(trajectory, robot, simulation.stage_times, simulation.singularity_margin)
    except TrajectoryError as error:
        reason = str(error).removeprefix("trajectory: ")
        raise TrajectorySettingError("", reason, geometric=True) from None
