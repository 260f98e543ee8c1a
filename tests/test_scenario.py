"""Scenarios: every bad key is named, fuzzy numbers of any shape, files that cannot be read.

The command line's handling of them (exit codes, nothing written) is in ``test_cli.py``.
"""

import json

import numpy as np
import pytest

from uncertainty import scenario as scenarios
from uncertainty.fuzzy import FuzzyNumber

CASES = [
    ("[robot]\nmass = 3.0\n", "robot.mass: unknown key"),
    ("colour = 1\n", "scenario.colour: unknown key"),
    ("[trajectory]\nradius = \"large\"\n", "trajectory.radius: expected a number"),
    ("[fuzzy.dispersion]\nv1 = -5\n", "fuzzy.dispersion.v1: a dispersion must not be negative"),
    ("[fuzzy.dispersion]\nd2 = 100\n", "fuzzy.dispersion.d2: a dispersion must be below 100 %"),
    ("[fuzzy]\nalpha_levels = [0, 0.5, 1.5]\n", r"fuzzy.alpha_levels\[2\]: an alpha-level must lie in \[0, 1\]"),
    ("[fuzzy]\nalpha_levels = [0.5, 0]\n", "fuzzy.alpha_levels: must be strictly increasing"),
    ("[controller]\nacceleration_feedforward = 1\n", "controller.acceleration_feedforward: expected true or false"),
    ("[trajectory]\ndt = 0.003\n", "trajectory.duration: .*not a whole multiple of dt"),
    ("[friction]\nv = [100]\n", "friction.v: expected a list of two numbers"),
    ("[analysis]\noutputs = [\"e3\"]\n", "analysis.outputs: unknown output 'e3'"),
    ("[analysis]\nseed = 1.5\n", "analysis.seed: expected an integer"),
    ("[analysis]\nstall_generations = -1\n", "analysis.stall_generations: must be at least 0"),
    ("preset = \"mine\"\n", "preset: unknown preset 'mine'"),
    ("[fuzzy.dispersion]\nwidth = 5\n", "fuzzy.dispersion.width: unknown key"),
]


@pytest.mark.parametrize("text, message", CASES)
def test_bad_scenarios_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(scenarios.ScenarioError, match=message):
        scenarios.load(path)


def test_invalid_toml_is_reported(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[robot\n")
    with pytest.raises(scenarios.ScenarioError, match="not valid TOML"):
        scenarios.load(path)


def test_a_scenario_sets_what_it_names(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('preset = "paper"\n[robot]\nl2_1 = 0.25\n[friction]\nv = [90, 95]\ncoulomb_smoothing = 0.02\n'
                    '[trajectory]\ncentre = [0.0, 0.12]\nradius = 0.04\n[fuzzy]\nalpha_levels = [0, 1]\n'
                    '[fuzzy.dispersion]\nm2_1 = 3\n[analysis]\noutputs = ["e1", "xp"]\nseed = 4\n')
    loaded = scenarios.load(path)
    names = scenarios.PARAMETERS
    assert loaded.robot[names.index("l2_1")] == 0.25
    assert loaded.robot[names.index("v2")] == 95.0
    assert loaded.simulation.coulomb_smoothing == 0.02
    assert loaded.trajectory.centre == (0.0, 0.12) and loaded.trajectory.radius == 0.04
    assert loaded.alpha_levels == (0.0, 1.0) and loaded.dispersion == {"m2_1": 3.0}
    assert loaded.analysis.outputs == ("e1", "xp") and loaded.analysis.seed == 4


# ----------------------------------------------------------------------------- files that cannot be read

def test_a_missing_or_unreadable_file_names_the_path(tmp_path):
    with pytest.raises(scenarios.ScenarioError, match=r"^\S*missing.toml: no such file$"):
        scenarios.load(tmp_path / "missing.toml")
    with pytest.raises(scenarios.ScenarioError, match=r": is a directory, not a file$"):
        scenarios.load(tmp_path)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"[robot]\nl2_1 = \xff\n")
    with pytest.raises(scenarios.ScenarioError, match=r"binary.toml: not valid TOML: not UTF-8 text \(byte 15\)"):
        scenarios.load(binary)


def test_file_errors_name_the_key_when_there_is_one(tmp_path):
    # Tests run as root, so a permission error is made, not provoked.
    denied = scenarios.file_error("samples.csv", PermissionError(13, "Permission denied"), "trajectory.file")
    assert isinstance(denied, scenarios.ScenarioError)
    assert str(denied) == "trajectory.file: samples.csv: cannot be read: Permission denied"
    with pytest.raises(scenarios.ScenarioError, match=r"^trajectory.file: \S*nothing.csv: no such file$"):
        scenarios.read_input_file(tmp_path / "nothing.csv", "trajectory.file")
    present = tmp_path / "samples.csv"
    present.write_bytes(b"t,x\n")
    assert scenarios.read_input_file(present, "trajectory.file") == b"t,x\n"


# ----------------------------------------------------------------------------- fuzzy numbers of any shape

PAPER = scenarios.preset("paper")
M21 = float(PAPER.robot[scenarios.PARAMETERS.index("m2_1")])


def scenario(**changes):
    return scenarios.Scenario(**changes)


def test_fuzzy_numbers_in_the_order_of_parameters():
    trapezoid = FuzzyNumber.trapezoidal(0.9 * M21, M21, 1.1 * M21, 1.3 * M21)
    chosen = scenario(dispersion={"d2": 5.0, "v1": 2}, fuzzy_parameters={"m2_1": trapezoid})
    numbers = chosen.fuzzy_numbers()
    assert list(numbers) == ["m2_1", "v1", "d2"] and chosen.uncertain == ("m2_1", "v1", "d2")
    assert numbers["m2_1"] is trapezoid
    assert numbers["v1"] == FuzzyNumber.from_dispersion(100.0, 2.0)
    assert numbers["d2"] == FuzzyNumber.from_dispersion(50.0, 5.0)
    assert chosen.dispersion == {"d2": 5.0, "v1": 2.0} and type(chosen.dispersion["v1"]) is float


def test_the_paper_preset_is_eq_23():
    numbers = PAPER.fuzzy_numbers()
    assert list(numbers) == ["v1", "v2", "d1", "d2"]
    for name, number in numbers.items():
        value = PAPER.robot[scenarios.PARAMETERS.index(name)]
        assert number.points == (0.95 * value, value, 1.05 * value)


def test_a_crisp_parameter_is_allowed_but_not_uncertain():
    chosen = scenario(dispersion={"v1": 0, "d1": 5}, fuzzy_parameters={"m2_1": FuzzyNumber.triangular(M21, M21, M21)})
    assert chosen.uncertain == ("d1",)
    # 5 % of a value 0 is 0: crisp as well
    frictionless_v2 = scenario(robot=np.where(np.array(scenarios.PARAMETERS) == "v2", 0.0, PAPER.robot),
                               dispersion={"v2": 5.0, "d1": 5})
    assert frictionless_v2.uncertain == ("d1",)


@pytest.mark.parametrize("changes, message", [
    ({"dispersion": {}}, "fuzzy.dispersion: nothing is fuzzy: no parameter has a dispersion or a fuzzy number"),
    ({"dispersion": {"v1": 0}}, r"fuzzy.dispersion: nothing is fuzzy: every dispersion is 0 \(v1 = 0 %\)"),
    ({"robot": np.where(np.array(scenarios.PARAMETERS) == "v2", 0.0, PAPER.robot), "dispersion": {"v2": 5}},
     r"fuzzy.dispersion: nothing is fuzzy: every dispersion is 0 or of a parameter whose value is 0 "
     r"\(v2 = 5 % of 0\)"),
    ({"dispersion": {}, "fuzzy_parameters": {"m2_1": FuzzyNumber.triangular(M21, M21, M21)}},
     "fuzzy.parameters: nothing is fuzzy: every fuzzy number is crisp"),
])
def test_nothing_fuzzy_is_refused_by_require_uncertain(changes, message):
    chosen = scenario(**changes)
    assert chosen.fuzzy_numbers() == {} and chosen.uncertain == ()
    with pytest.raises(scenarios.ScenarioError, match=message):
        chosen.require_uncertain()


def test_analyze_refuses_nothing_fuzzy_before_any_work(monkeypatch):
    import uncertainty

    def refuse(self):
        raise AssertionError("the simulator was built")

    monkeypatch.setattr(scenarios.Scenario, "simulator", refuse)
    with pytest.raises(scenarios.ScenarioError, match="fuzzy.dispersion: nothing is fuzzy"):
        uncertainty.analyze(scenario(dispersion={"v1": 0.0}), progress=False)


@pytest.mark.parametrize("changes, message", [
    ({"dispersion": {"v1": FuzzyNumber.triangular(95, 100, 105)}},
     r"^fuzzy.dispersion.v1: a dispersion is a percentage, got a FuzzyNumber; .*fuzzy_parameters "
     r"\(fuzzy.parameters.v1\)"),
    ({"dispersion": {"v1": 5}, "fuzzy_parameters": {"v1": FuzzyNumber.triangular(95, 100, 105)}},
     r"^fuzzy.parameters.v1: also given by fuzzy.dispersion.v1"),
    ({"dispersion": {"v1": True}}, r"^fuzzy.dispersion.v1: expected a number, got bool"),
    ({"dispersion": {"v1": "5"}}, r"^fuzzy.dispersion.v1: expected a number, got str"),
    ({"dispersion": {"v1": float("nan")}}, r"^fuzzy.dispersion.v1: must be finite"),
    ({"dispersion": {"v1": -1}}, r"^fuzzy.dispersion.v1: a dispersion must not be negative"),
    ({"dispersion": {"v1": 100}}, r"^fuzzy.dispersion.v1: a dispersion must be below 100 %"),
    ({"dispersion": {"mass": 5}}, r"^fuzzy.dispersion.mass: unknown key"),
    ({"dispersion": [("v1", 5)]}, r"^fuzzy.dispersion: expected a mapping"),
    ({"fuzzy_parameters": {"mass": FuzzyNumber.triangular(1, 2, 3)}}, r"^fuzzy.parameters.mass: unknown key"),
    ({"fuzzy_parameters": {"m2_1": 5.0}},
     r"^fuzzy.parameters.m2_1: expected an uncertainty.fuzzy.FuzzyNumber, got float 5.0 \(a dispersion"),
    ({"fuzzy_parameters": {"m2_1": FuzzyNumber.triangular(1.1 * M21, 1.2 * M21, 1.3 * M21)}},
     r"^fuzzy.parameters.m2_1: the robot's \(model's\) value .* lies outside the support .*set robot.m2_1"),
    ({"robot": [1.0, 2.0]}, r"^robot: robot must have shape"),
])
def test_bad_fuzzy_settings_name_the_key(changes, message):
    with pytest.raises(scenarios.ScenarioError, match=message):
        scenario(**changes)


def test_a_robot_value_in_the_support_but_off_the_core_is_allowed():
    number = FuzzyNumber.trapezoidal(0.8 * M21, 1.05 * M21, 1.1 * M21, 1.2 * M21)
    chosen = scenario(fuzzy_parameters={"m2_1": number})
    assert chosen.fuzzy_numbers()["m2_1"] is number


def test_to_dict_records_every_number():
    number = FuzzyNumber.piecewise_linear([0.9 * M21, M21, 1.2 * M21, 1.3 * M21], [0, 1, 0.5, 0])
    settings = scenario(dispersion={"v1": 5, "d1": 0}, fuzzy_parameters={"m2_1": number}).to_dict()
    fuzzy = json.loads(json.dumps(settings))["fuzzy"]
    assert fuzzy["dispersion"] == {"v1": 5.0, "d1": 0.0}
    assert fuzzy["parameters"] == {"m2_1": {"shape": "piecewise_linear", "points": list(number.points),
                                            "memberships": [0.0, 1.0, 0.5, 0.0]}}
    assert list(fuzzy["numbers"]) == ["m2_1", "v1"]
    assert fuzzy["numbers"]["v1"] == {"shape": "triangular", "points": [95.0, 100.0, 105.0],
                                      "memberships": [0.0, 1.0, 0.0]}
    trapezoid = FuzzyNumber.trapezoidal(0.9 * M21, M21, 1.1 * M21, 1.3 * M21)
    assert scenarios.describe_fuzzy_number(trapezoid)["shape"] == "trapezoidal"


def test_from_dict_keeps_the_checks_of_the_toml_file():
    loaded = scenarios.from_dict({"fuzzy": {"dispersion": {"v1": 0, "m2_1": 2}}})
    assert loaded.uncertain == ("m2_1",) and loaded.fuzzy_parameters == {}
