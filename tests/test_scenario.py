"""Scenario files: every bad key is named; a failed run writes no result."""

import subprocess
import sys

import pytest

from uncertainty import scenario as scenarios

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


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "uncertainty.cli", *args], capture_output=True, text=True)


def test_unreachable_trajectory_fails_without_writing(tmp_path):
    path = tmp_path / "far.toml"
    path.write_text("[trajectory]\nradius = 0.4\n")
    out = tmp_path / "out"
    done = run_cli("analyze", str(path), "--out", str(out))
    assert done.returncode == 2
    assert "unreachable point at t = 0 s" in done.stderr
    assert not out.exists()


def test_bad_key_fails_without_writing(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[fuzzy.dispersion]\nv1 = 120\n")
    out = tmp_path / "out"
    done = run_cli("analyze", str(path), "--out", str(out))
    assert done.returncode == 2 and "fuzzy.dispersion.v1" in done.stderr
    assert not out.exists()
