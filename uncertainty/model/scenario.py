"""Scenarios: everything an analysis depends on, and the presets.

A scenario fixes the robot (nominal parameters, which the controller uses),
the trajectory, the controller, the friction, the fuzzy parameters and the
analysis; its fields are checked when it is made (``ScenarioError`` naming the
key).  ``uncertainty.model.scenario_file`` reads one from a TOML file or nested
settings.
"""

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from numbers import Real

import numpy as np

from uncertainty.model.fuzzy import FuzzyNumber
from uncertainty.model.inputs import ScenarioError
from uncertainty.model.parameters import INDEX, PARAMETERS, as_parameter_vector, paper_vector
from uncertainty.model.settings import OUTPUTS, AnalysisSettings, ControllerSettings, SimulationSettings
from uncertainty.model.trajectory import Circle, Trajectory

__all__ = ["OUTPUTS", "PRESETS", "AnalysisSettings", "Scenario", "ScenarioError", "describe_fuzzy_number", "percent",
           "preset"]

PRESETS = ("paper",)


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
        dispersion = {name: percent(f"fuzzy.dispersion.{name}", value)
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
            "controller": self.controller.describe(),
            "simulation": {"duration": self.simulation.duration, "dt": self.simulation.dt,
                           "coulomb_smoothing": self.simulation.coulomb_smoothing,
                           "singularity_margin": self.simulation.singularity_margin},
            "integration": {"substeps": self.simulation.substeps,
                            "tolerance": self.simulation.integration_tolerance},
            "fuzzy": {"alpha_levels": list(self.alpha_levels), "dispersion": dict(self.dispersion),
                      "parameters": {name: describe_fuzzy_number(number)
                                     for name, number in self.fuzzy_parameters.items()},
                      "numbers": {name: describe_fuzzy_number(number)
                                  for name, number in self.fuzzy_numbers().items()}},
            "analysis": {"outputs": list(self.analysis.outputs), "seed": self.analysis.seed,
                         "population_per_variable": self.analysis.population_per_variable,
                         "generations": self.analysis.generations,
                         "stall_generations": self.analysis.stall_generations, "crossover": self.analysis.crossover,
                         "mutation": self.analysis.mutation, "polish": self.analysis.polish,
                         "polish_every_bound": self.analysis.polish_every_bound},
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


def percent(key, value):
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
    """The named preset; only ``"paper"`` (the paper's case, docs/model.md) exists.

    Parameters
    ----------
    name : str

    Returns
    -------
    Scenario
    """
    if name not in PRESETS:
        raise ScenarioError(f"preset: unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return Scenario()
