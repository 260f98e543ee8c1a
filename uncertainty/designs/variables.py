"""The variables of a design: an interval of numbers or a list of choices, each a dotted scenario key.

In a design file::

    [variables]
    "controller.omega_r" = [30, 150]                          # two numbers: an interval (lower, upper)
    "controller.kind" = ["computed_torque", "passivity"]      # anything else: the choices
    "controller.xi" = { choices = [0.7, 1.0] }                # two numbers as choices

The optimiser sees every variable as a number: an interval's value itself, a
choice's index (a number rounded to a whole index, ``Choice.value``).
"""

import dataclasses

import numpy as np

from uncertainty.model.scenario import ScenarioError
from uncertainty.studies.description import dotted_leaves, first_repeat, format_value, quoted_key, value_text

#: The suffix that makes a table's list the choices of its key (``{ choices = [...] }``).
CHOICES = "choices"


@dataclasses.dataclass(frozen=True)
class Interval:
    """A number between two bounds.

    Attributes
    ----------
    key : str
        The dotted scenario key (``"controller.omega_r"``).
    lower, upper : float
    """

    key: str
    lower: float
    upper: float

    @property
    def bounds(self):
        """(lower, upper) of the optimiser's number."""
        return self.lower, self.upper

    def value(self, number):
        """The setting's value of the optimiser's number."""
        return float(number)

    def number(self, value):
        """The optimiser's number of a setting's value, or None when it lies outside the interval."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        value = float(value)
        return value if self.lower <= value <= self.upper else None

    def describe(self):
        """``"[30, 150]"``."""
        return f"[{self.lower:g}, {self.upper:g}]"


@dataclasses.dataclass(frozen=True)
class Choice:
    """One of a list of values.

    Attributes
    ----------
    key : str
    choices : tuple
    """

    key: str
    choices: tuple

    @property
    def bounds(self):
        """(0, number of choices - 1): the range of the optimiser's index."""
        return 0.0, float(len(self.choices) - 1)

    def value(self, number):
        """The choice of the optimiser's number (rounded to the nearest index)."""
        return self.choices[int(np.clip(np.rint(number), 0, len(self.choices) - 1))]

    def number(self, value):
        """The index of a setting's value among the choices, or None when it is not one of them."""
        text = value_text(value)
        for index, choice in enumerate(self.choices):
            if value_text(choice) == text:
                return float(index)
        return None

    def describe(self):
        """``'one of "computed_torque", "passivity"'``."""
        return "one of " + ", ".join(format_value(choice) for choice in self.choices)


def _is_number(value):
    return not isinstance(value, bool) and isinstance(value, (int, float))


def variable(key, value):
    """The variable a ``[variables]`` entry describes, checked.

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        Naming the key: bounds reversed or not finite, fewer than two choices,
        a choice given twice, a value that is neither.
    """
    where = quoted_key("variables", key)
    if key.endswith(f".{CHOICES}"):
        key = key[:-len(CHOICES) - 1]
        where = quoted_key("variables", key)
        if not isinstance(value, list) or len(value) < 2:
            raise ScenarioError(f"{where}: choices: expected a list of at least two values, got "
                                f"{format_value(value)}")
        return _choices(key, value, where)
    if not isinstance(value, list):
        raise ScenarioError(f"{where}: expected [lower, upper] (two numbers) or a list of choices, got "
                            f"{format_value(value)}")
    if len(value) == 2 and all(_is_number(item) for item in value):
        lower, upper = (float(item) for item in value)
        if not (np.isfinite(lower) and np.isfinite(upper)):
            raise ScenarioError(f"{where}: bounds must be finite, got {format_value(value)}")
        if lower >= upper:
            raise ScenarioError(f"{where}: bounds reversed or empty: lower {lower:g} >= upper {upper:g}; give "
                                f"[lower, upper] with lower < upper")
        return Interval(key, lower, upper)
    if len(value) < 2:
        raise ScenarioError(f"{where}: expected [lower, upper] or at least two choices, got {format_value(value)}")
    return _choices(key, value, where)


def _choices(key, values, where):
    repeat = first_repeat(values)
    if repeat is not None:
        value, first, second = repeat
        raise ScenarioError(f"{where}: the choice {format_value(value)} is given twice (positions {first} and "
                            f"{second})")
    return Choice(key, tuple(values))


def variables(table):
    """Every variable of a ``[variables]`` table, in the file's order."""
    if not isinstance(table, dict):
        raise ScenarioError(f"variables: expected a table of dotted scenario keys, got {format_value(table)}")
    found = [variable(key, value) for key, value in dotted_leaves(table, "variables")]
    if not found:
        raise ScenarioError("variables: no variable; give dotted scenario keys with bounds or choices, e.g. "
                            "\"controller.omega_r\" = [30, 150]")
    keys = [item.key for item in found]
    for key in keys:
        if keys.count(key) > 1:
            raise ScenarioError(f"{quoted_key('variables', key)}: given twice")
    return tuple(found)
