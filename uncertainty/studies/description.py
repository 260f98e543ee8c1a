"""Studies: a base scenario and the cases that change it, every case validated before any runs.

A study file (TOML)::

    base = "scenario.toml"     # a scenario file, relative to the study file; or the tables of a
                               # scenario inline under [base]; the paper preset when neither is given
    [sweep]                    # dotted scenario keys and their values: every combination is a case,
    "controller.omega_r" = [40, 70, 100]           # the first key varying slowest
    "fuzzy.dispersion.v1" = [2, 5, 10]

    [linked]                   # optional: keys that take the value of a swept key in every case
    "fuzzy.dispersion.v2" = "fuzzy.dispersion.v1"

or, instead of ``[sweep]``, a list of cases, each a table of dotted keys::

    [[cases]]
    "controller.omega_r" = 40
    [[cases]]
    "controller.omega_r" = 100
    "friction.v" = [110, 100]

Every override sets one leaf of the scenario's tables (``controller.omega_r``
is ``[controller] omega_r``); a nested table (``[sweep.controller]
omega_r = [...]``) means the same as its dotted keys.  An override of
``fuzzy.dispersion.<name>`` changes that one dispersion of the base and keeps
the others (also when the base takes its dispersions from the preset).

Cases are numbered from 0 in the order of the sweep (or of ``[[cases]]``),
as along the ``case`` dimension of ``study.nc``.  Every case is checked with
``uncertainty.model.scenario_file.from_dict`` (and must have something fuzzy) when the
study is read; a bad case raises ``ScenarioError`` naming the case, its swept
values and the key.  All cases must share the time grid, the alpha-levels and
the outputs, so that their bounds stack into one array.
"""

import dataclasses
import hashlib
import itertools
import json
import pathlib
from collections.abc import Mapping

import numpy as np
import tomllib

from uncertainty.model import inputs, scenario_file
from uncertainty.model import scenario as scenario_module
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import ScenarioError
from uncertainty.model.settings import KIND_KEYS

STUDY_KEYS = ("base", "sweep", "cases", "linked")


@dataclasses.dataclass(frozen=True)
class Case:
    """One analysis of a study.

    Attributes
    ----------
    index : int
        Position in the study (from 0), the coordinate along ``case``.
    coordinates : dict
        Dotted key -> value, for every key of ``Study.keys`` (the value the case
        gives it, or for a key of ``[[cases]]`` that it does not set, the base's).
    overrides : dict
        Dotted key -> value set on the base scenario (linked keys included).
    settings : dict
        The scenario settings of the case (``uncertainty.model.scenario_file.from_dict``'s input).
    scenario : uncertainty.model.scenario.Scenario
    """

    index: int
    coordinates: dict
    overrides: dict
    settings: dict
    scenario: object

    def describe(self):
        """``"controller.omega_r = 40, fuzzy.dispersion.v1 = 5"``: the case's coordinates as text."""
        return ", ".join(f"{key} = {format_value(value)}" for key, value in self.coordinates.items())

    @property
    def label(self):
        """``"case 3 (controller.omega_r = 40, ...)"``: how messages name the case."""
        described = self.describe()
        return f"case {self.index} ({described})" if described else f"case {self.index}"


@dataclasses.dataclass(frozen=True)
class Study:
    """A validated study: its cases and where they come from.

    Attributes
    ----------
    cases : tuple of Case
    keys : tuple of str
        The swept dotted keys (``[sweep]``) or every key some ``[[cases]]`` entry
        sets, in the order of the file: the coordinates of ``case``.
    layout : {"sweep", "cases"}
    linked : dict
        Dotted key -> the swept key whose value it takes.
    base : dict
        The base scenario's settings.
    base_file : str or None
        The base scenario file, when the study names one.
    source : str or None
        The study file, when read from one.
    """

    cases: tuple
    keys: tuple
    layout: str
    linked: dict
    base: dict
    base_file: str = None
    source: str = None

    def __len__(self):
        return len(self.cases)


def format_value(value):
    """A setting's value as it is written in TOML (``40``, ``0.5``, ``"clockwise"``, ``[100, 110]``, ``true``)."""
    return json.dumps(value, default=_plain)


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not a plain value: {type(value).__name__}")


def canonical(value):
    """Everything a value holds as plain JSON data, exactly (floats by their shortest exact repr).

    Dataclasses become ``{"__type__": name, field: ...}`` over the fields that
    take part in their comparison (so derived caches are left out), arrays their
    dtype, shape and entries; used to fingerprint a scenario.

    Raises
    ------
    TypeError
        For a value of another kind (so that nothing is fingerprinted by its id).
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {field.name: canonical(getattr(value, field.name))
                  for field in dataclasses.fields(value) if field.compare}
        return {"__type__": f"{type(value).__module__}.{type(value).__qualname__}", **fields}
    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": list(value.shape), "data": canonical(value.ravel().tolist())}
    if isinstance(value, np.generic):
        return canonical(value.item())
    if isinstance(value, Mapping):
        return {str(key): canonical(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [canonical(item) for item in value]
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return repr(value)  # exact, and keeps -0.0, nan and inf apart
    raise TypeError(f"cannot fingerprint a {type(value).__name__}: {value!r}")


def value_text(value):
    """A value's canonical JSON text (``canonical``): two values are the same setting when their texts are equal."""
    return json.dumps(canonical(value), sort_keys=True)


def first_repeat(values):
    """(value, first position, repeated position) of the first value given twice in a list, or None."""
    seen = {}
    for position, value in enumerate(values):
        text = value_text(value)
        if text in seen:
            return value, seen[text], position
        seen[text] = position
    return None


def scenario_digest(scenario):
    """SHA-256 (hex) of everything a scenario holds (``canonical``): equal digests, equal analyses."""
    text = json.dumps(canonical(scenario), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def quoted_key(table, key):
    """How a dotted key of a study table is written in TOML: ``sweep."controller.omega_r"``."""
    return f'{table}."{key}"'


def dotted_leaves(table, where, prefix=""):
    """(dotted key, value) of every leaf of a table, nested tables joined with dots."""
    leaves = []
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if not isinstance(key, str) or not key or any(not part for part in dotted.split(".")):
            raise ScenarioError(f"{quoted_key(where, dotted)}: not a dotted scenario key (empty part)")
        if isinstance(value, Mapping):
            leaves += dotted_leaves(value, where, dotted)
        else:
            leaves.append((dotted, value))
    seen = set()
    for dotted, _ in leaves:
        if dotted in seen:
            raise ScenarioError(f"{quoted_key(where, dotted)}: given twice (as a dotted key and in a nested table)")
        seen.add(dotted)
    return leaves


def _base_dispersion(base):
    """The dispersions the base scenario has (its own table, or the preset's)."""
    fuzzy = base.get("fuzzy")
    if isinstance(fuzzy, Mapping) and isinstance(fuzzy.get("dispersion"), Mapping):
        return dict(fuzzy["dispersion"])
    try:
        return dict(scenario_module.preset(base.get("preset", "paper")).dispersion)
    except (ScenarioError, TypeError):
        return {}  # from_dict reports the bad preset for every case


def apply_overrides(base, overrides):
    """The base settings with every dotted key of ``overrides`` set (a deep copy; ``base`` is unchanged).

    Raises
    ------
    ScenarioError
        When a key passes through a setting of the base that is not a table.
    """
    settings = json.loads(json.dumps(base, default=_plain))
    dispersion = _base_dispersion(base)
    for dotted, value in overrides.items():
        parts = dotted.split(".")
        node = settings
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
                if parts[:depth + 1] == ["fuzzy", "dispersion"]:
                    child.update(dispersion)
            elif not isinstance(child, dict):
                raise ScenarioError(f"{'.'.join(parts[:depth + 1])}: is {format_value(child)} in the base, not a "
                                    f"table, so {dotted} cannot be set")
            node = child
        node[parts[-1]] = value
    return settings


def effective_value(scenario, key):
    """The value a scenario has for a dotted key of its TOML tables.

    Raises
    ------
    KeyError
        For a key whose value cannot be read off the scenario.
    """
    section, _, rest = key.partition(".")
    if section == "robot" and rest in INDEX:
        return float(scenario.robot[INDEX[rest]])
    if section == "friction" and rest in ("v", "d"):
        return [float(scenario.robot[INDEX[f"{rest}{chain}"]]) for chain in (1, 2)]
    if key == "friction.coulomb_smoothing":
        return scenario.simulation.coulomb_smoothing
    if key == "integration.substeps":
        return scenario.simulation.substeps
    if key == "integration.tolerance":
        return scenario.simulation.integration_tolerance
    if section == "trajectory":
        if rest in ("duration", "dt", "singularity_margin"):
            return getattr(scenario.simulation, rest)
        described = scenario.trajectory.describe()
        if rest in described:
            return described[rest]
    if section == "controller" and rest in scenario_file.CONTROLLER_KEYS:
        return getattr(scenario.controller, rest)
    if key == "fuzzy.alpha_levels":
        return list(scenario.alpha_levels)
    if key.startswith("fuzzy.dispersion.") and key.count(".") == 2:
        return scenario.dispersion.get(key.rsplit(".", 1)[1], 0.0)
    if section == "analysis" and rest in scenario_file.ANALYSIS_KEYS:
        value = getattr(scenario.analysis, rest)
        return list(value) if isinstance(value, tuple) else value
    if key == "preset":
        return "paper"
    raise KeyError(key)


def read_toml(path, key=None):
    """The tables of a TOML file; ``ScenarioError`` naming the file (and ``key``) otherwise."""
    data = inputs.read_input_file(path, key)
    prefix = f"{key}: " if key else ""
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{prefix}{path}: not valid TOML: not UTF-8 text (byte {error.start})") from None
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{prefix}{path}: not valid TOML: {error}") from None


def base_settings(settings, base_dir):
    """(base settings, directory its relative file names start from, base file or None)."""
    base = settings.get("base", {})
    if isinstance(base, str):
        if not base:
            raise ScenarioError("base: expected the name of a scenario file, got an empty string")
        path = pathlib.Path(base)
        if not path.is_absolute() and base_dir is not None:
            path = pathlib.Path(base_dir) / path
        return read_toml(path, "base"), path.parent, str(path)
    if isinstance(base, Mapping):
        return dict(base), base_dir, None
    raise ScenarioError(f"base: expected a scenario file name or a table of scenario settings, got "
                        f"{type(base).__name__} {format_value(base)}")


def _swept_values(sweep):
    """[(key, values)] of a ``[sweep]`` table, checked: non-empty lists without repeated values."""
    if not isinstance(sweep, Mapping):
        raise ScenarioError(f"sweep: expected a table of dotted keys and lists of values, got "
                            f"{type(sweep).__name__} {format_value(sweep)}")
    leaves = dotted_leaves(sweep, "sweep")
    if not leaves:
        raise ScenarioError("sweep: no key to sweep; give dotted keys with lists of values, e.g. "
                            "\"controller.omega_r\" = [40, 70, 100]")
    for key, values in leaves:
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"{quoted_key('sweep', key)}: expected a non-empty list of values, got "
                                f"{format_value(values)}")
        repeat = first_repeat(values)
        if repeat is not None:
            value, first, second = repeat
            raise ScenarioError(f"{quoted_key('sweep', key)}: the value {format_value(value)} is given twice "
                                f"(positions {first} and {second})")
    return leaves


def _linked(settings, swept_keys):
    """The ``[linked]`` table: dotted key -> the swept key whose value it takes."""
    linked = settings.get("linked", {})
    if not isinstance(linked, Mapping):
        raise ScenarioError(f"linked: expected a table of dotted keys and swept keys, got {format_value(linked)}")
    links = dict(dotted_leaves(linked, "linked"))
    if links and "sweep" not in settings:
        raise ScenarioError("linked: needs a [sweep]; in [[cases]] set every key in every case")
    for key, source in links.items():
        where = quoted_key("linked", key)
        if not isinstance(source, str):
            raise ScenarioError(f"{where}: expected the name of a swept key, got {format_value(source)}")
        if key in swept_keys:
            raise ScenarioError(f"{where}: is swept itself; a key is either swept or linked to a swept key")
        if source not in swept_keys:
            raise ScenarioError(f"{where}: {format_value(source)} is not a swept key; swept: "
                                f"{', '.join(swept_keys)}")
    return links


def _cases_table(cases):
    """[(overrides, coordinates-to-be)] of a ``[[cases]]`` list."""
    if not isinstance(cases, list) or not cases:
        raise ScenarioError(f"cases: expected a non-empty list of tables ([[cases]]), got {format_value(cases)}")
    entries = []
    for position, entry in enumerate(cases):
        if not isinstance(entry, Mapping):
            raise ScenarioError(f"cases[{position}]: expected a table of dotted keys and values, got "
                                f"{format_value(entry)}")
        entries.append(dict(dotted_leaves(entry, f"cases[{position}]")))
    return entries


def _check_stackable(cases, where):
    """All cases share the time grid, the alpha-levels and the outputs; else name the key that differs.

    ``where(case, key)`` is how the study file writes the key of a case.
    """
    first = cases[0].scenario

    def properties(scenario):
        simulation = scenario.simulation
        return (("time grid", ("trajectory.duration", "trajectory.dt"), (simulation.n_steps, simulation.dt),
                 f"{simulation.n_steps + 1} instants {simulation.dt:g} s apart"),
                ("alpha-levels", ("fuzzy.alpha_levels",), tuple(scenario.alpha_levels),
                 f"{list(scenario.alpha_levels)}"),
                ("outputs", ("analysis.outputs",), tuple(scenario.analysis.outputs),
                 f"{list(scenario.analysis.outputs)}"))

    reference = properties(first)
    for case in cases[1:]:
        for (name, keys, value, text), (_, _, first_value, first_text) in zip(properties(case.scenario), reference):
            if value == first_value:
                continue
            differing = [key for key in case.overrides
                         if cases[0].overrides.get(key, _MISSING) != case.overrides[key]]
            key = next((k for k in differing if k in keys), differing[0] if differing else None)
            place = where(case, key) if key else case.label
            raise ScenarioError(f"{place}: every case must share the {name} to stack in one bounds array "
                                f"(case 0: {first_text}; {case.label}: {text}); run the others as a study "
                                f"of their own")


_MISSING = object()


def _kind_hint(settings, overrides, error):
    """How to give a kind's own key to the cases of that kind only, when a case of another kind was refused it."""
    controller = settings.get("controller")
    if "controller.kind" not in overrides or not isinstance(controller, Mapping):
        return ""
    kind = controller.get("kind")
    for key in controller:
        owner = next((name for name, keys in KIND_KEYS.items() if key in keys), kind)
        if owner != kind and str(error).startswith(f"controller.{key}: "):
            return (f"; a study that varies controller.kind sets a kind's own key only in the cases of that kind: "
                    f"list them as [[cases]], \"controller.{key}\" in the {owner!r} ones")
    return ""


def _validated(index, overrides, coordinates, base, base_dir):
    """The ``Case`` of one set of overrides; ``ScenarioError`` naming the case and the key."""
    case = Case(index, coordinates, overrides, {}, None)
    settings = {}
    try:
        settings = apply_overrides(base, overrides)
        scenario = scenario_file.from_dict(settings, base_dir=base_dir)
        scenario.require_uncertain()
    except (ValueError, TypeError) as error:
        raise ScenarioError(f"{case.label}: {error}{_kind_hint(settings, overrides, error)}") from None
    return dataclasses.replace(case, settings=settings, scenario=scenario)


def from_dict(settings, base_dir=None, source=None):
    """A study from its settings (the structure of the study file), every case validated.

    Parameters
    ----------
    settings : dict
        ``base`` (a scenario file name or a table of scenario settings), and
        ``sweep`` (dotted key -> list of values) with an optional ``linked``
        (dotted key -> swept key), or ``cases`` (a list of tables of dotted keys).
    base_dir : str or pathlib.Path, optional
        Directory that a relative ``base`` starts from (default: the current
        directory); relative file names of an inline base start from it too.
    source : str, optional
        The study file, for the record.

    Returns
    -------
    Study

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        A bad study table (naming its key), a base file that cannot be read, a
        case that is not a valid scenario or has nothing fuzzy (naming the case,
        its swept values and the key), cases that cannot be stacked or repeat
        one another.
    """
    if not isinstance(settings, Mapping):
        raise ScenarioError(f"study: expected a table, got {type(settings).__name__}")
    unknown = sorted(set(settings) - set(STUDY_KEYS))
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown key of a study; allowed: {', '.join(STUDY_KEYS)}")
    if ("sweep" in settings) == ("cases" in settings):
        raise ScenarioError("sweep: a study has either a [sweep] table or a [[cases]] list"
                            + (", not both" if "sweep" in settings else "; it has neither"))
    base, scenario_dir, base_file = base_settings(settings, base_dir)
    cases = []
    if "sweep" in settings:
        swept = _swept_values(settings["sweep"])
        keys = tuple(key for key, _ in swept)
        links = _linked(settings, keys)
        for index, values in enumerate(itertools.product(*(values for _, values in swept))):
            coordinates = dict(zip(keys, values))
            overrides = {**coordinates, **{key: coordinates[source] for key, source in links.items()}}
            cases.append(_validated(index, overrides, coordinates, base, scenario_dir))

        def where(case, key):
            return quoted_key("sweep", links.get(key, key))
        layout = "sweep"
    else:
        links = _linked(settings, ())
        entries = _cases_table(settings["cases"])
        keys = tuple(dict.fromkeys(key for entry in entries for key in entry))
        for index, overrides in enumerate(entries):
            case = _validated(index, overrides, dict(overrides), base, scenario_dir)
            coordinates = {}
            for key in keys:
                if key in overrides:
                    coordinates[key] = overrides[key]
                    continue
                try:
                    coordinates[key] = effective_value(case.scenario, key)
                except KeyError:
                    raise ScenarioError(f"cases[{index}]: does not set \"{key}\", which other cases set, and its "
                                        f"value in the base cannot be read off the scenario; set \"{key}\" in "
                                        f"every case") from None
            cases.append(dataclasses.replace(case, coordinates=coordinates))

        def where(case, key):
            return quoted_key(f"cases[{case.index}]", key)
        layout = "cases"
    _check_stackable(cases, where)
    seen = {}
    for case in cases:
        digest = scenario_digest(case.scenario)
        if digest in seen:
            raise ScenarioError(f"{case.label}: the same scenario as {seen[digest].label}; every case of a "
                                f"study must differ")
        seen[digest] = case
    return Study(cases=tuple(cases), keys=keys, layout=layout, linked=links, base=base, base_file=base_file,
                 source=source)


def load(path):
    """Read and validate a study file (TOML); see the module's description.

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    Study

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        A file that cannot be read or is not TOML (naming the path), and
        everything ``from_dict`` refuses.
    """
    path = pathlib.Path(path)
    return from_dict(read_toml(path), base_dir=path.parent, source=str(path))
