"""Scenarios: every bad key is named, fuzzy numbers of any shape, files that cannot be read.

The command line's handling of them (exit codes, nothing written) is in ``test_cli.py``.
"""

import json

import numpy as np
import pytest

from uncertainty.cli import parser as cli
from uncertainty.model import inputs, scenario_file
from uncertainty.model import scenario as scenarios
from uncertainty.model.fuzzy import FuzzyNumber
from uncertainty.simulation.simulate import Simulator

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
    ("[analysis]\npolish_every_bound = 1\n", "analysis.polish_every_bound: expected true, false or \"auto\", got int"),
    ("[analysis]\npolish_every_bound = \"yes\"\n", "polish_every_bound: expected true, false or \"auto\", got str"),
    ("preset = \"mine\"\n", "preset: unknown preset 'mine'"),
    ("[fuzzy.dispersion]\nwidth = 5\n", "fuzzy.dispersion.width: unknown key"),
]


@pytest.mark.parametrize("text, message", CASES)
def test_bad_scenarios_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(scenarios.ScenarioError, match=message):
        scenario_file.load(path)


def test_invalid_toml_is_reported(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[robot\n")
    with pytest.raises(scenarios.ScenarioError, match="not valid TOML"):
        scenario_file.load(path)


def test_a_scenario_sets_what_it_names(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('preset = "paper"\n[robot]\nl2_1 = 0.25\n[friction]\nv = [90, 95]\ncoulomb_smoothing = 0.02\n'
                    '[trajectory]\ncentre = [0.0, 0.12]\nradius = 0.04\n[fuzzy]\nalpha_levels = [0, 1]\n'
                    '[fuzzy.dispersion]\nm2_1 = 3\n[analysis]\noutputs = ["e1", "xp"]\nseed = 4\n')
    loaded = scenario_file.load(path)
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
        scenario_file.load(tmp_path / "missing.toml")
    with pytest.raises(scenarios.ScenarioError, match=r": is a directory, not a file$"):
        scenario_file.load(tmp_path)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"[robot]\nl2_1 = \xff\n")
    with pytest.raises(scenarios.ScenarioError, match=r"binary.toml: not valid TOML: not UTF-8 text \(byte 15\)"):
        scenario_file.load(binary)


def test_file_errors_name_the_key_when_there_is_one(tmp_path):
    # Tests run as root, so a permission error is made, not provoked.
    denied = inputs.file_error("samples.csv", PermissionError(13, "Permission denied"), "trajectory.file")
    assert isinstance(denied, scenarios.ScenarioError)
    assert str(denied) == "trajectory.file: samples.csv: cannot be read: Permission denied"
    with pytest.raises(scenarios.ScenarioError, match=r"^trajectory.file: \S*nothing.csv: no such file$"):
        inputs.read_input_file(tmp_path / "nothing.csv", "trajectory.file")
    present = tmp_path / "samples.csv"
    present.write_bytes(b"t,x\n")
    assert inputs.read_input_file(present, "trajectory.file") == b"t,x\n"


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

    monkeypatch.setattr(Simulator, "from_scenario", refuse)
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
     r"^fuzzy.parameters.m2_1: expected an uncertainty.model.fuzzy.FuzzyNumber, got float 5.0 \(a dispersion"),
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
    loaded = scenario_file.from_dict({"fuzzy": {"dispersion": {"v1": 0, "m2_1": 2}}})
    assert loaded.uncertain == ("m2_1",) and loaded.fuzzy_parameters == {}


# --- [trajectory] kinds ---------------------------------------------------------------------------------------

LINE = 'kind = "line"\nstart = [-0.05, 0.08]\nend = [0.05, 0.12]\n'
VIA = 'kind = "via_points"\npoints = [[-0.05, 0.08], [0.0, 0.12], [0.05, 0.1]]\n'
SAMPLES_CSV = "t,x,y\n0,-0.03,0.1\n0.5,-0.02,0.105\n1.0,0.0,0.11\n1.5,0.03,0.11\n"
TRAJECTORY_CASES = [
    ('kind = "spiral"\n', None, "trajectory.kind: unknown kind 'spiral'; known: circle, line, samples, via_points"),
    ("kind = 3\n", None, "trajectory.kind: expected a string"),
    (LINE + "motion_time = 1\nradius = 0.05\n", None, 'trajectory.radius: not a key of kind "line" '
                                                      r'\(a key of kind "circle"\); allowed: blend_time, dt, '),
    ('kind = "circle"\nfile = "a.csv"\n', None, 'trajectory.file: not a key of kind "circle"'),
    (LINE + "motion_time = 1\ncolour = 1\n", None, "trajectory.colour: unknown key; allowed: "),
    ('kind = "line"\nstart = [0.0, 0.1]\nmotion_time = 1\n', None,
     'trajectory.end: missing; kind "line" needs start, end, motion_time'),
    ('kind = "line"\nstart = [0.1]\nend = [0.05, 0.12]\nmotion_time = 1\n', None,
     r"trajectory.start: expected a pair of numbers \[x, y\]"),
    ('kind = "line"\nstart = ["a", 0.1]\nend = [0.05, 0.12]\nmotion_time = 1\n', None,
     r"trajectory.start\[0\]: expected a number"),
    ('kind = "line"\nstart = [-0.05, 0.08]\nend = [0.4, 0.12]\nmotion_time = 1\n', None,
     r"trajectory.end: unreachable point at P = \(0.4, 0.12\) m: out of reach of chain 1"),
    ('kind = "line"\nstart = [0.0, 0.235]\nend = [0.05, 0.12]\nmotion_time = 1\n', None,
     r"trajectory.start: too close to a parallel \(distal links aligned\) singularity at P = \(0, 0.235\) m"),
    (LINE + "motion_time = 0\n", None, "trajectory.motion_time: must be positive, got 0.0"),
    (LINE + "motion_time = 2.5\n", None,
     "trajectory.motion_time: the motion must end by trajectory.duration = 2 s, got 2.5 s"),
    (LINE + "motion_time = 1\nduration = 0.5\n", None,
     "trajectory.motion_time: the motion must end by trajectory.duration = 0.5 s, got 1 s"),
    (LINE + 'motion_time = 1\nprofile = "cubic"\n', None,
     "trajectory.profile: expected one of 'quintic', 'trapezoidal', got 'cubic'"),
    (LINE + "motion_time = 1\nprofile = 5\n", None, "trajectory.profile: expected a string"),
    (LINE + 'motion_time = 1\nprofile = "trapezoidal"\nblend_time = 0.6\n', None,
     r"trajectory.blend_time: must lie in \(0, motion_time / 2\] = \(0, 0.5\] s, got 0.6"),
    (LINE + 'motion_time = 1\nprofile = "trapezoidal"\nblend_time = 0\n', None, "trajectory.blend_time: must lie in"),
    (LINE + "motion_time = 1\nblend_time = 0.2\n", None,
     'trajectory.blend_time: applies to profile = "trapezoidal" only'),
    # A straight line between two reachable points through the parallel-singular band below the base.
    ('kind = "line"\nstart = [0.0, -0.05]\nend = [0.0, -0.32]\nmotion_time = 1\n', None,
     r"trajectory: too close to a parallel \(distal links aligned\) singularity at t = 0\.\d+ s, P = \(0, -0\.1"),
    (VIA + "times = [0, 0.5, 0.4]\n", None, r"trajectory.times\[2\]: times must be strictly increasing, got 0.4"),
    (VIA + "times = [0, 0.5, 0.5]\n", None, r"trajectory.times\[2\]: times must be strictly increasing"),
    (VIA + "times = [0.1, 0.5, 1]\n", None, r"trajectory.times\[0\]: the first time must be 0, got 0.1"),
    (VIA + "times = [0, 1]\n", None, "trajectory.times: one time per point is needed: 3 points, 2 times"),
    ('kind = "via_points"\npoints = [[0.0, 0.1]]\ntimes = [0]\n', None, "trajectory.points: at least 2 points"),
    ('kind = "via_points"\npoints = 3\ntimes = [0]\n', None, r"trajectory.points: expected a list of points"),
    ('kind = "via_points"\npoints = [[0.0, 0.1], [0.0, 0.12, 1]]\ntimes = [0, 1]\n', None,
     r"trajectory.points\[1\]: expected a pair of numbers"),
    ('kind = "via_points"\npoints = [[-0.05, 0.08], [0.0, 0.235], [0.05, 0.1]]\ntimes = [0, 0.5, 1]\n', None,
     r"trajectory.points\[1\]: too close to a parallel \(distal links aligned\) singularity at P = \(0, 0.235\) m"),
    ('kind = "via_points"\npoints = [[-0.05, 0.08], [0.4, 0.1]]\ntimes = [0, 1]\n', None,
     r"trajectory.points\[1\]: unreachable point"),
    (VIA + "times = [0, 1, 2.5]\n", None, r"trajectory.times\[2\]: the motion must end by trajectory.duration = 2 s"),
    ('kind = "samples"\nfile = "none.csv"\n', None, r"trajectory.file: .*none.csv: no such file"),
    ('kind = "samples"\nfile = 3\n', None, "trajectory.file: expected a file name"),
    ('kind = "samples"\n', None, 'trajectory.file: missing; kind "samples" needs file'),
    ('kind = "samples"\nfile = "path.csv"\n', SAMPLES_CSV.replace("1.0,0.0", "1.0,nan"),
     r"trajectory.file: .*path.csv, row 4: x is not a finite number: 'nan'"),
    ('kind = "samples"\nfile = "path.csv"\n', SAMPLES_CSV.replace("t,x,y", "t,x"), "trajectory.file: .*row 1: "),
    ('kind = "samples"\nfile = "path.csv"\n', SAMPLES_CSV.replace("0.5,", "1.5,"),
     "trajectory.file: .*path.csv, row 4: t must be strictly increasing"),
    ('kind = "samples"\nfile = "path.csv"\n', "t,x,y\n0,0,0.1\n1,0,0.1\n", "trajectory.file: .*at least 4 samples"),
    ('kind = "samples"\nfile = "path.csv"\nduration = 1\n', SAMPLES_CSV,
     "trajectory.file: .*path.csv, row 5: the samples end at t = 1.5 s, after trajectory.duration = 1 s"),
    ('kind = "samples"\nfile = "path.csv"\n', SAMPLES_CSV.replace("1.0,0.0,0.11", "1.0,0.4,0.11"),
     r"trajectory.file: .*path.csv, row 4: unreachable point at P = \(0.4, 0.11\) m"),
]


@pytest.mark.parametrize("table, samples, message", TRAJECTORY_CASES)
def test_bad_trajectories_name_the_key(tmp_path, table, samples, message):
    if samples is not None:
        (tmp_path / "path.csv").write_text(samples)
    path = tmp_path / "bad.toml"
    path.write_text("[trajectory]\n" + table)
    with pytest.raises(scenarios.ScenarioError, match=f"^{message}"):
        scenario_file.load(path)


def test_a_trajectory_that_is_not_a_table_is_refused():
    with pytest.raises(scenarios.ScenarioError, match="^trajectory: expected a table"):
        scenario_file.from_dict({"trajectory": 3})


def test_a_missing_scenario_file_is_refused(tmp_path):
    with pytest.raises(scenarios.ScenarioError, match="none.toml: no such file"):
        scenario_file.load(tmp_path / "none.toml")


def test_each_kind_is_read_with_what_it_names(tmp_path):
    from uncertainty.model.trajectories import Line, Samples, ViaPoints
    from uncertainty.model.trajectory import Circle

    (tmp_path / "path.csv").write_text(SAMPLES_CSV)
    tables = {
        "circle": ('kind = "circle"\nradius = 0.04\ndirection = "clockwise"\n', Circle,
                   {"kind": "circle", "centre": [0.0, 0.1], "radius": 0.04, "period": 2.0, "direction": -1,
                    "start_angle": 0.0}),
        "line": (LINE + 'motion_time = 1.5\nprofile = "trapezoidal"\n', Line,
                 {"kind": "line", "start": [-0.05, 0.08], "end": [0.05, 0.12], "motion_time": 1.5,
                  "profile": "trapezoidal", "blend_time": 0.5}),
        "via_points": (VIA + "times = [0, 0.5, 1.25]\n", ViaPoints,
                       {"kind": "via_points", "points": [[-0.05, 0.08], [0.0, 0.12], [0.05, 0.1]],
                        "times": [0.0, 0.5, 1.25], "motion_time": 1.25}),
        "samples": ('kind = "samples"\nfile = "path.csv"\n', Samples,
                    {"kind": "samples", "file": str(tmp_path / "path.csv"), "n_samples": 4, "motion_time": 1.5}),
    }
    for name, (table, cls, described) in tables.items():
        path = tmp_path / f"{name}.toml"
        path.write_text("[trajectory]\n" + table + "duration = 2.0\ndt = 0.002\nsingularity_margin = 0.2\n")
        loaded = scenario_file.load(path)
        assert type(loaded.trajectory) is cls
        assert loaded.trajectory.describe() == described
        assert loaded.to_dict()["trajectory"] == described
        assert (loaded.simulation.duration, loaded.simulation.dt, loaded.simulation.singularity_margin) == \
            (2.0, 0.002, 0.2)
    assert scenario_file.from_dict({"trajectory": {"kind": "circle"}}).trajectory == scenarios.preset().trajectory


def test_a_samples_file_is_found_beside_the_scenario_or_in_the_current_directory(tmp_path, monkeypatch):
    folder = tmp_path / "task"
    folder.mkdir()
    (folder / "path.csv").write_text(SAMPLES_CSV)
    (folder / "task.toml").write_text('[trajectory]\nkind = "samples"\nfile = "path.csv"\n')
    monkeypatch.chdir(tmp_path)
    assert scenario_file.load(folder / "task.toml").trajectory.source == str(folder / "path.csv")
    settings = {"trajectory": {"kind": "samples", "file": "path.csv"}}
    with pytest.raises(scenarios.ScenarioError, match="^trajectory.file: path.csv: no such file"):
        scenario_file.from_dict(settings)
    assert scenario_file.from_dict(settings, base_dir=folder).trajectory.source == str(folder / "path.csv")
    monkeypatch.chdir(folder)
    assert scenario_file.from_dict(settings).trajectory.source == "path.csv"


def test_an_unreachable_line_fails_without_writing(tmp_path, capsys):
    path = tmp_path / "far.toml"
    path.write_text('[trajectory]\nkind = "line"\nstart = [-0.05, 0.08]\nend = [0.4, 0.12]\nmotion_time = 1\n')
    out = tmp_path / "out"
    assert cli.main(["analyze", str(path), "--out", str(out)]) == 2
    assert "trajectory.end: unreachable point" in capsys.readouterr().err
    assert not out.exists()
