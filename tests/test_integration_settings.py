"""The ``[integration]`` table: RK4 substeps per output interval and the tolerance of ``"auto"``.

Only the model layer: the settings are read and checked, nothing is simulated.
"""

import math
from dataclasses import replace

import pytest

from uncertainty.model.scenario import ScenarioError, preset
from uncertainty.model.scenario_file import from_dict
from uncertainty.model.settings import INTEGRATION_TOLERANCE, MAX_SUBSTEPS, SimulationSettings
from uncertainty.studies import description

#: What the messages of ``integration.substeps`` say is allowed.
SUBSTEPS_ALLOWED = f'"auto" or a whole number from 1 to {MAX_SUBSTEPS}'


def integration(**table):
    return from_dict({"preset": "paper", "integration": table})


def settings_of(scenario):
    """Scenario settings (``from_dict``'s input) of a scenario's time grid and integration, from ``to_dict``."""
    recorded = scenario.to_dict()
    simulation = recorded["simulation"]
    return {"preset": "paper", "integration": recorded["integration"],
            "friction": {"coulomb_smoothing": simulation["coulomb_smoothing"]},
            "trajectory": {key: simulation[key] for key in ("duration", "dt", "singularity_margin")}}


# ----------------------------------------------------------------------------- defaults and good values

def test_without_the_table_the_defaults_hold():
    scenario = from_dict({"preset": "paper"})
    assert scenario.simulation.substeps == "auto"
    assert scenario.simulation.integration_tolerance == INTEGRATION_TOLERANCE == 2e-4
    assert from_dict({"integration": {}}).simulation == scenario.simulation
    assert preset("paper").to_dict()["integration"] == {"substeps": "auto", "tolerance": 2e-4}


@pytest.mark.parametrize("table", [
    {"substeps": "auto"}, {"substeps": 1}, {"substeps": 4}, {"substeps": MAX_SUBSTEPS},
    {"tolerance": 1e-6}, {"tolerance": 0.5}, {"tolerance": 0.999},
    {"substeps": 8, "tolerance": 1e-3}, {"substeps": "auto", "tolerance": 5e-5},
])
def test_good_values_are_taken_and_round_trip(table):
    scenario = integration(**table)
    simulation = scenario.simulation
    assert simulation.substeps == table.get("substeps", "auto")
    assert simulation.integration_tolerance == table.get("tolerance", INTEGRATION_TOLERANCE)
    assert isinstance(simulation.integration_tolerance, float)
    recorded = scenario.to_dict()["integration"]
    assert recorded == {"substeps": simulation.substeps, "tolerance": simulation.integration_tolerance}
    again = from_dict(settings_of(scenario))
    assert again.simulation == simulation
    assert description.scenario_digest(again) == description.scenario_digest(scenario)


def test_the_values_override_the_presets_and_leave_the_rest():
    base = preset("paper")
    scenario = from_dict({"preset": "paper", "integration": {"substeps": 2},
                          "trajectory": {"duration": 1.0}, "friction": {"coulomb_smoothing": 0.02}})
    assert scenario.simulation == replace(base.simulation, substeps=2, duration=1.0, coulomb_smoothing=0.02)
    assert scenario.simulation.integration_tolerance == base.simulation.integration_tolerance
    assert scenario.controller == base.controller and scenario.analysis == base.analysis


def test_a_whole_number_of_substeps_allows_the_exact_sign():
    scenario = from_dict({"integration": {"substeps": 1}, "friction": {"coulomb_smoothing": 0}})
    assert scenario.simulation.substeps == 1 and scenario.simulation.coulomb_smoothing == 0
    assert from_dict(settings_of(scenario)).simulation == scenario.simulation


def test_the_keys_can_be_swept_in_a_study():
    study = description.from_dict({"sweep": {"integration.substeps": ["auto", 1, 4],
                                             "integration.tolerance": [1e-4, 1e-3]}})
    assert len(study) == 6
    assert [case.scenario.simulation.substeps for case in study.cases] == ["auto"] * 2 + [1] * 2 + [4] * 2
    assert {case.scenario.simulation.integration_tolerance for case in study.cases} == {1e-4, 1e-3}
    cases = description.from_dict({"cases": [{"integration.substeps": 2}, {"integration.tolerance": 1e-3}]})
    assert [case.coordinates for case in cases.cases] == [
        {"integration.substeps": 2, "integration.tolerance": INTEGRATION_TOLERANCE},
        {"integration.substeps": "auto", "integration.tolerance": 1e-3}]


# ----------------------------------------------------------------------------- bad values name the key

@pytest.mark.parametrize("value", [0, 65, -1, -4, 2.5, 2.0, True, False, "fast", "Auto", "", [4], {"n": 4}])
def test_bad_substeps_are_refused_naming_the_key(value):
    with pytest.raises(ScenarioError, match=r"^integration\.substeps: ") as error:
        integration(substeps=value)
    assert SUBSTEPS_ALLOWED in str(error.value)
    assert repr(value) in str(error.value)


@pytest.mark.parametrize("value", [0, 0.0, -1e-3, -1, 1, 1.0, 1.5, math.nan, math.inf, True, False, "small",
                                   [1e-3]])
def test_bad_tolerances_are_refused_naming_the_key(value):
    with pytest.raises(ScenarioError, match=r"^integration\.tolerance: "):
        integration(tolerance=value)


@pytest.mark.parametrize("value", [0, -1e-3, 1, 1.0, 3.0])
def test_a_tolerance_outside_the_open_unit_interval_says_what_is_allowed(value):
    with pytest.raises(ScenarioError, match=r"^integration\.tolerance: must lie in \(0, 1\)"):
        integration(tolerance=value)


def test_unknown_keys_of_the_table_are_refused_naming_them():
    with pytest.raises(ScenarioError, match=r"^integration\.steps: unknown key; allowed: substeps, tolerance$"):
        integration(steps=4)
    with pytest.raises(ScenarioError, match=r"^integration: expected a table"):
        from_dict({"integration": 4})


@pytest.mark.parametrize("settings, key", [
    ({"friction": {"coulomb_smoothing": 0}, "integration": {"substeps": "auto"}}, "integration.substeps"),
    ({"friction": {"coulomb_smoothing": 0.0}, "integration": {"substeps": "auto", "tolerance": 1e-3}},
     "integration.substeps"),
    ({"friction": {"coulomb_smoothing": 0}}, "friction.coulomb_smoothing"),  # "auto" is the default
])
def test_auto_substeps_with_the_exact_sign_are_refused_naming_both_keys(settings, key):
    with pytest.raises(ScenarioError, match=rf"^{key}: ") as error:
        from_dict(settings)
    message = str(error.value)
    assert "integration.substeps" in message and "friction.coulomb_smoothing" in message
    assert "whole number" in message and "coulomb_smoothing > 0" in message


def test_a_study_case_with_auto_and_the_exact_sign_names_the_case_and_the_keys():
    with pytest.raises(ScenarioError) as error:
        description.from_dict({"base": {"friction": {"coulomb_smoothing": 0}},
                               "sweep": {"integration.substeps": ["auto", 1]}})
    message = str(error.value)
    assert message.startswith('case 0 (integration.substeps = "auto"): integration.substeps: ')
    assert "friction.coulomb_smoothing" in message


# ----------------------------------------------------------------------------- SimulationSettings' own checks

@pytest.mark.parametrize("value", [0, 2.5, "fast", True, False, MAX_SUBSTEPS + 1, -1, None])
def test_simulation_settings_refuse_bad_substeps(value):
    with pytest.raises(ValueError, match="integration substeps must be \"auto\" or a whole number from 1 to 64"):
        SimulationSettings(substeps=value)


@pytest.mark.parametrize("value", [0, 0.0, -1e-3, 1.0, 1, float("nan"), float("inf"), True, "small"])
def test_simulation_settings_refuse_bad_tolerances(value):
    with pytest.raises(ValueError, match=r"integration tolerance must be a number in \(0, 1\)"):
        SimulationSettings(integration_tolerance=value)


def test_simulation_settings_refuse_auto_with_the_exact_sign():
    with pytest.raises(ValueError, match="needs coulomb_smoothing > 0"):
        SimulationSettings(coulomb_smoothing=0.0, substeps="auto")
    with pytest.raises(ValueError, match="needs coulomb_smoothing > 0"):
        SimulationSettings(coulomb_smoothing=0.0)  # "auto" is the default
    assert SimulationSettings(coulomb_smoothing=0.0, substeps=1).fixed_schedule().tolist() == [1] * 2000
    assert SimulationSettings().fixed_schedule() is None
