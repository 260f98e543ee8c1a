"""Designs: a base scenario, the variables an optimiser may change, the criteria it minimises or bounds.

A design file (TOML)::

    base = "pick_and_place.toml"          # or the base's tables under [base]; the paper preset when neither

    [variables]                           # dotted scenario keys: [lower, upper] or a list of choices
    "controller.omega_r" = [30, 150]
    "controller.kind" = ["computed_torque", "passivity"]

    [linked]                              # optional: keys that take a variable's value
    "robot.l1_2" = "robot.l1_1"

    [objectives]                          # minimised (uncertainty.designs.criteria)
    worst = { output = "e_sum", alpha = 0.0, statistic = "max_upper" }

    [constraints]                         # optional: the same criteria with limits
    tau_peak = { output = "tau2", alpha = 0.0, statistic = "max_abs", at_most = 120.0 }

    [optimiser]                           # optional (uncertainty.designs.optimiser)
    evaluations = 40

Every design is evaluated by an exact fuzzy analysis of the base's fuzzy box at
the alpha-levels and outputs that the criteria name (``Design.scenario_settings``),
so it costs what those need.  When the file is read, the base must be a valid
scenario with something fuzzy, and each bound and choice of each variable is set
alone on the base: a setting that is not a scenario key, or a value the key
cannot take, is refused naming the variable.  A value that is well-formed but
puts the path out of the robot's reach is not an error: such designs are
infeasible (``uncertainty.model.inputs.InfeasibleScenarioError``).
"""

import dataclasses
import pathlib

from uncertainty.designs import criteria as criteria_module
from uncertainty.designs import optimiser as optimiser_module
from uncertainty.designs import variables as variables_module
from uncertainty.model import scenario_file
from uncertainty.model.inputs import InfeasibleScenarioError
from uncertainty.model.scenario import ScenarioError
from uncertainty.studies.description import (
    apply_overrides,
    base_settings,
    dotted_leaves,
    effective_value,
    format_value,
    quoted_key,
    read_toml,
)

DESIGN_KEYS = ("base", "variables", "linked", "objectives", "constraints", "optimiser")


@dataclasses.dataclass(frozen=True)
class Design:
    """A validated design problem.

    Attributes
    ----------
    base : dict
        The base scenario's settings.
    base_dir : pathlib.Path or None
        Where the base's relative file names start from.
    base_file, source : str or None
        The base scenario file and the design file, when read from files.
    variables : tuple of Interval or Choice
    linked : dict
        Dotted key -> the variable whose value it takes.
    objectives, constraints : tuple of uncertainty.designs.criteria.Criterion
    optimiser : uncertainty.designs.optimiser.OptimiserSettings
    base_values : dict
        Variable key -> the base scenario's value of it (where it can be read off).
    """

    base: dict
    base_dir: object
    base_file: str
    source: str
    variables: tuple
    linked: dict
    objectives: tuple
    constraints: tuple
    optimiser: object
    base_values: dict

    @property
    def criteria(self):
        """The objectives, then the constraints."""
        return self.objectives + self.constraints

    @property
    def keys(self):
        """The variables' dotted keys, in the file's order."""
        return tuple(item.key for item in self.variables)

    @property
    def alpha_levels(self):
        """The alpha-levels the criteria read, increasing: those of every evaluation's analysis."""
        return sorted({item.alpha for item in self.criteria})

    @property
    def outputs(self):
        """The outputs the criteria read, in the order they are first named."""
        return list(dict.fromkeys(output for item in self.criteria for output in item.outputs))

    def overrides(self, values):
        """The dotted keys a design sets on the base: its variables' values and the linked keys."""
        return {**values, **{key: values[source] for key, source in self.linked.items()}}

    def scenario_settings(self, values, reduced=True):
        """The scenario settings of a design.

        Parameters
        ----------
        values : dict
            Variable key -> value.
        reduced : bool
            Analyse only the criteria's alpha-levels and outputs (an evaluation);
            False keeps the base's (the full analysis of a chosen design).

        Returns
        -------
        dict
        """
        overrides = self.overrides(values)
        if reduced:
            overrides.update({"fuzzy.alpha_levels": self.alpha_levels, "analysis.outputs": self.outputs})
        return apply_overrides(self.base, overrides)

    def start(self):
        """The base design's numbers for the optimiser, or None when a variable's base value is outside it."""
        numbers = []
        for item in self.variables:
            number = item.number(self.base_values[item.key]) if item.key in self.base_values else None
            if number is None:
                return None
            numbers.append(number)
        return numbers


def _base_scenario(base, base_dir):
    try:
        scenario = scenario_file.from_dict(base, base_dir=base_dir)
        scenario.require_uncertain()
    except ValueError as error:
        raise ScenarioError(f"base: {error}") from None
    return scenario


def _check_values(item, base, links, base_dir):
    """Each bound or choice of a variable, alone on the base, is a value its key can take."""
    values = item.choices if isinstance(item, variables_module.Choice) else (item.lower, item.upper)
    for value in values:
        overrides = {item.key: value, **{key: value for key, source in links.items() if source == item.key}}
        try:
            scenario_file.from_dict(apply_overrides(base, overrides), base_dir=base_dir)
        except InfeasibleScenarioError:
            continue  # out of reach: an infeasible design, not a bad input
        except ValueError as error:
            raise ScenarioError(f"{quoted_key('variables', item.key)}: {format_value(value)} on the base: "
                                f"{error}") from None


def _linked(table, keys):
    if not isinstance(table, dict):
        raise ScenarioError(f"linked: expected a table of dotted keys and variables, got {format_value(table)}")
    links = dict(dotted_leaves(table, "linked"))
    for key, source in links.items():
        where = quoted_key("linked", key)
        if not isinstance(source, str):
            raise ScenarioError(f"{where}: expected the name of a variable, got {format_value(source)}")
        if key in keys:
            raise ScenarioError(f"{where}: is a variable itself; a key is either a variable or linked to one")
        if source not in keys:
            raise ScenarioError(f"{where}: {format_value(source)} is not a variable; variables: {', '.join(keys)}")
    return links


def from_dict(settings, base_dir=None, source=None):
    """A design from its settings (the structure of the design file), every key checked.

    Parameters
    ----------
    settings : dict
    base_dir : str or pathlib.Path, optional
        Directory that a relative ``base`` starts from (default: the current directory).
    source : str, optional
        The design file, for the record.

    Returns
    -------
    Design

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        Naming the key: an unknown table, a bad variable (not a scenario key,
        bounds reversed, a value its key cannot take), a bad criterion (unknown
        output or statistic, a constraint without a limit), a bad optimiser
        setting, a base that is not a valid scenario with something fuzzy.
    """
    if not isinstance(settings, dict):
        raise ScenarioError(f"design: expected a table, got {type(settings).__name__}")
    unknown = sorted(set(settings) - set(DESIGN_KEYS))
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown key of a design; allowed: {', '.join(DESIGN_KEYS)}")
    for required in ("variables", "objectives"):
        if required not in settings:
            raise ScenarioError(f"{required}: missing; a design needs [variables] and [objectives]")
    base, scenario_dir, base_file = base_settings(settings, base_dir)
    scenario = _base_scenario(base, scenario_dir)
    found = variables_module.variables(settings["variables"])
    keys = tuple(item.key for item in found)
    for key in keys:
        if key in ("fuzzy.alpha_levels", "analysis.outputs"):
            raise ScenarioError(f"{quoted_key('variables', key)}: set by the criteria (the alpha-levels and outputs "
                                f"they read), not a design variable")
    links = _linked(settings.get("linked", {}), keys)
    objectives = criteria_module.criteria(settings["objectives"], "objectives")
    if not objectives:
        raise ScenarioError("objectives: no objective; name at least one, e.g. worst = { output = \"e_sum\", "
                            "alpha = 0.0, statistic = \"max_upper\" }")
    constraints = criteria_module.criteria(settings.get("constraints", {}), "constraints")
    names = [item.name for item in objectives + constraints]
    for item in constraints:
        if names.count(item.name) > 1:
            raise ScenarioError(f"constraints.{item.name}: also the name of an objective; give each criterion "
                                f"its own name")
    optimiser = optimiser_module.settings(settings.get("optimiser", {}), found, tuple(c.name for c in objectives))
    for item in found:
        _check_values(item, base, links, scenario_dir)
    base_values = {}
    for key in keys:
        try:
            base_values[key] = effective_value(scenario, key)
        except KeyError:
            pass
    return Design(base=base, base_dir=None if scenario_dir is None else pathlib.Path(scenario_dir),
                  base_file=base_file, source=source, variables=found, linked=links, objectives=objectives,
                  constraints=constraints, optimiser=optimiser, base_values=base_values)


def load(path):
    """Read and validate a design file (TOML); see the module's description."""
    path = pathlib.Path(path)
    return from_dict(read_toml(path), base_dir=path.parent, source=str(path))
