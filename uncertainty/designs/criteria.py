"""The criteria of a design: an output, an alpha-level and a statistic of its bounds over time.

An objective is minimised; a constraint is the same criterion with a limit
(``at_most`` and/or ``at_least``).  In a design file::

    [objectives]
    worst = { output = "e_sum", alpha = 0.0, statistic = "max_upper" }
    effort = { output = ["tau1", "tau2"], alpha = 0.0, statistic = "max_abs" }   # the larger of the two

    [constraints]
    tau_peak = { output = "tau2", alpha = 0.0, statistic = "max_abs", at_most = 120.0 }

The statistics (``STATISTICS``) read the lower and upper bounds of the output
at the alpha-level over every instant; at ``alpha = 1.0`` both bounds are the
nominal run's value.  A list of outputs takes the largest of the statistic over them
(the peak torque of either joint).
"""

import dataclasses
from collections.abc import Mapping

import numpy as np

from uncertainty.model.scenario import ScenarioError
from uncertainty.model.settings import KNOWN_OUTPUTS
from uncertainty.report.units import OUTPUT_UNITS


def _max_upper(lower, upper):
    return float(np.max(upper))


def _min_lower(lower, upper):
    return float(np.min(lower))


def _max_abs(lower, upper):
    return float(max(np.max(np.abs(lower)), np.max(np.abs(upper))))


def _max_width(lower, upper):
    return float(np.max(upper - lower))


def _mean_width(lower, upper):
    return float(np.mean(upper - lower))


def _final_abs(lower, upper):
    return float(max(abs(lower[-1]), abs(upper[-1])))


#: name -> (function of the lower and upper bounds over time, what it is).
STATISTICS = {
    "max_upper": (_max_upper, "the largest upper bound over time (the worst case of a non-negative output)"),
    "min_lower": (_min_lower, "the smallest lower bound over time"),
    "max_abs": (_max_abs, "the largest magnitude either bound reaches over time (a peak torque)"),
    "max_width": (_max_width, "the widest the envelope is at any instant"),
    "mean_width": (_mean_width, "the envelope's width averaged over the instants"),
    "final_abs": (_final_abs, "the larger magnitude of the two bounds at the last instant (where the move ends)"),
}
CRITERION_KEYS = ("output", "alpha", "statistic", "at_most", "at_least")


@dataclasses.dataclass(frozen=True)
class Criterion:
    """A statistic of one output's bounds at one alpha-level.

    Attributes
    ----------
    name : str
        Its name in the design file (a key of ``[objectives]`` or ``[constraints]``).
    outputs : tuple of str
        Of ``uncertainty.model.settings.KNOWN_OUTPUTS``; the criterion is the
        largest of the statistic over them.
    alpha : float
        The alpha-level, in [0, 1].
    statistic : str
        A key of ``STATISTICS``.
    at_most, at_least : float or None
        A constraint's limits (None for an objective).
    """

    name: str
    outputs: tuple
    alpha: float
    statistic: str
    at_most: float = None
    at_least: float = None

    def value(self, bounds):
        """The criterion of one analysis.

        Parameters
        ----------
        bounds : xarray.DataArray
            ``bounds`` of an ``envelope.nc`` (dims ``output, alpha, t, bound``).

        Returns
        -------
        float
        """
        statistic = STATISTICS[self.statistic][0]
        values = []
        for output in self.outputs:
            at = bounds.sel(output=output, alpha=self.alpha)
            values.append(statistic(at.sel(bound="lower").values, at.sel(bound="upper").values))
        return max(values)

    def violation(self, value):
        """How far ``value`` lies beyond the limits (0 within them; in the output's unit)."""
        excess = 0.0
        if self.at_most is not None:
            excess = max(excess, value - self.at_most)
        if self.at_least is not None:
            excess = max(excess, self.at_least - value)
        return float(excess)

    def describe(self):
        """``"max_abs of tau2 at alpha = 0 <= 120"``."""
        limits = "".join(f" {sign} {limit:g}" for sign, limit in ((">=", self.at_least), ("<=", self.at_most))
                         if limit is not None)
        return f"{self.statistic} of {' and '.join(self.outputs)} at alpha = {self.alpha:g}{limits}"

    def to_dict(self):
        """The criterion as its design-file table."""
        output = self.outputs[0] if len(self.outputs) == 1 else list(self.outputs)
        table = {"output": output, "alpha": self.alpha, "statistic": self.statistic}
        for key in ("at_most", "at_least"):
            if getattr(self, key) is not None:
                table[key] = getattr(self, key)
        return table


def _number(where, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def criterion(table, section, name):
    """One criterion of ``[objectives]`` (``section = "objectives"``) or ``[constraints]``, every key checked.

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        Naming the key: unknown, missing, of a wrong type or value; a limit on an
        objective, a constraint without one.
    """
    where = f"{section}.{name}"
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{where}: expected a table such as {{ output = \"e_sum\", alpha = 0.0, "
                            f"statistic = \"max_upper\" }}, got {table!r}")
    unknown = sorted(set(table) - set(CRITERION_KEYS))
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown key; allowed: {', '.join(CRITERION_KEYS)}")
    for key in ("output", "alpha", "statistic"):
        if key not in table:
            raise ScenarioError(f"{where}.{key}: missing")
    outputs = table["output"] if isinstance(table["output"], list) else [table["output"]]
    if not outputs:
        raise ScenarioError(f"{where}.output: expected an output or a non-empty list of outputs, got []")
    for output in outputs:
        if output not in KNOWN_OUTPUTS:
            raise ScenarioError(f"{where}.output: unknown output {output!r}; known: {', '.join(KNOWN_OUTPUTS)}")
    if len(set(outputs)) < len(outputs):
        raise ScenarioError(f"{where}.output: an output is named twice in {outputs!r}")
    units = {OUTPUT_UNITS[output] for output in outputs}
    if len(units) > 1:
        raise ScenarioError(f"{where}.output: the outputs of one criterion share a unit, got {outputs!r} "
                            f"({', '.join(sorted(units))})")
    alpha = _number(f"{where}.alpha", table["alpha"])
    if not 0.0 <= alpha <= 1.0:
        raise ScenarioError(f"{where}.alpha: an alpha-level lies in [0, 1], got {alpha:g}")
    statistic = table["statistic"]
    if statistic not in STATISTICS:
        raise ScenarioError(f"{where}.statistic: unknown statistic {statistic!r}; known: {', '.join(STATISTICS)}")
    limits = {key: _number(f"{where}.{key}", table[key]) for key in ("at_most", "at_least") if key in table}
    if section == "objectives" and limits:
        raise ScenarioError(f"{where}.{next(iter(limits))}: an objective is minimised and has no limit; put the "
                            f"criterion under [constraints] to bound it")
    if section == "constraints" and not limits:
        raise ScenarioError(f"{where}: a constraint needs a limit: at_most (or at_least) = a number in the "
                            f"unit of {outputs[0]}")
    if "at_most" in limits and "at_least" in limits and limits["at_least"] > limits["at_most"]:
        raise ScenarioError(f"{where}.at_least: {limits['at_least']:g} is above at_most = {limits['at_most']:g}")
    return Criterion(name, tuple(outputs), alpha, statistic, **limits)


def criteria(table, section):
    """Every criterion of a ``[objectives]`` or ``[constraints]`` table, in the file's order."""
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{section}: expected a table of named criteria, got {table!r}")
    return tuple(criterion(entry, section, name) for name, entry in table.items())
