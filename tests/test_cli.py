"""The ``fivebar`` command line: every way in fails cleanly, and an output is written whole or not at all.

Each refusal is checked for its exit code, its one-line message (naming the
path or key) and that nothing was written (the output absent, or unchanged,
and no staging directory left beside it).  Most cases run ``main`` in-process
on a 0.1 s scenario; the analysis is replaced by a stand-in where it is not
the point.  One subprocess sends a real SIGINT, one runs ``--version``.
"""

import glob
import hashlib
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time
from importlib import metadata

import numpy as np
import pytest

from uncertainty.cli import parser as cli
from uncertainty.model import scenario_file
from uncertainty.report import plots
from uncertainty.report.result import FuzzyResult
from uncertainty.search import analysis as search_analysis
from uncertainty.simulation.simulate import Simulator

SHORT = """[trajectory]
duration = 0.1
[fuzzy]
alpha_levels = [0, 1]
[fuzzy.dispersion]
v1 = 5
[analysis]
generations = 2
polish = false
"""


def run(capsys, *argv):
    """``fivebar argv`` in-process: (exit code, stdout, stderr)."""
    code = cli.main([str(arg) for arg in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def tree(directory):
    """{relative path: sha256} of every file under ``directory`` (hidden ones included)."""
    directory = pathlib.Path(directory)
    return {str(path.relative_to(directory)): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(directory.rglob("*")) if path.is_file()}


def one_error_line(err, command, *fragments):
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(f"fivebar {command}: error: "), err
    for fragment in fragments:
        assert fragment in err, (fragment, err)


@pytest.fixture
def short(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


@pytest.fixture(scope="module")
def short_result(tmp_path_factory):
    """The FuzzyResult of the short scenario (computed once)."""
    path = tmp_path_factory.mktemp("short") / "short.toml"
    path.write_text(SHORT)
    return search_analysis.analyze(scenario_file.load(path), progress=False)


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if the analysis runs or a simulator is built."""
    calls = []

    def refuse(*args, **kwargs):
        calls.append(args)
        raise AssertionError("work started before the refusal")

    monkeypatch.setattr(search_analysis, "analyze", refuse)
    monkeypatch.setattr(Simulator, "from_scenario", refuse)
    return calls


@pytest.fixture
def old_result(tmp_path):
    """A directory holding (the files of) the result of an earlier ``fivebar simulate`` run, and its contents."""
    out = tmp_path / "old"
    out.mkdir()
    (out / "simulation.csv").write_text("t,qa1\n0,1\n")
    (out / "simulation.json").write_text('{"max_abs_e1": 1.0}\n')
    (out / "fig6_workspace.png").write_bytes(b"an old figure")
    return out, tree(out)


# ----------------------------------------------------------------------------- the scenario file

@pytest.mark.parametrize("command", ["analyze", "simulate"])
def test_a_missing_scenario_file_is_one_line(tmp_path, capsys, command, no_work):
    code, out, err = run(capsys, command, tmp_path / "missing.toml", "--out", tmp_path / "out")
    assert code == 2 and out == ""
    assert err == f"fivebar {command}: error: {tmp_path / 'missing.toml'}: no such file\n"
    assert os.listdir(tmp_path) == []


def test_an_unreadable_scenario_file_is_one_line(tmp_path, capsys, no_work):
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    code, _, err = run(capsys, "analyze", folder, "--out", tmp_path / "out")
    assert code == 2
    one_error_line(err, "analyze", f"{folder}: is a directory, not a file")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe[robot]\n")
    code, _, err = run(capsys, "analyze", binary, "--out", tmp_path / "out")
    assert code == 2
    one_error_line(err, "analyze", f"{binary}: not valid TOML: not UTF-8 text")
    assert sorted(os.listdir(tmp_path)) == ["binary.toml", "folder.toml"]


def test_a_bad_key_fails_without_writing(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[fuzzy.dispersion]\nv1 = 120\n")
    out = tmp_path / "out"
    code, _, err = run(capsys, "analyze", path, "--out", out)
    assert code == 2
    one_error_line(err, "analyze", "fuzzy.dispersion.v1: a dispersion must be below 100 %")
    assert not out.exists()


def test_an_unreachable_trajectory_fails_without_writing(tmp_path, capsys):
    path = tmp_path / "far.toml"
    path.write_text("[trajectory]\nradius = 0.4\n")
    out = tmp_path / "out"
    code, _, err = run(capsys, "analyze", path, "--out", out)
    assert code == 2
    one_error_line(err, "analyze", "unreachable point at t = 0 s")
    assert sorted(os.listdir(tmp_path)) == ["far.toml"]


def test_a_file_and_a_preset_together_are_refused(tmp_path, short, capsys, no_work):
    code, _, err = run(capsys, "analyze", short, "--preset", "paper", "--out", tmp_path / "out")
    assert code == 2
    one_error_line(err, "analyze", "preset: give either a scenario file", "not both")
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- the output directory

@pytest.mark.parametrize("command", ["analyze", "simulate"])
def test_out_naming_a_file_is_refused_before_any_work(tmp_path, short, capsys, no_work, command):
    out = tmp_path / "result.csv"
    out.write_text("keep me\n")
    code, _, err = run(capsys, command, short, "--out", out)
    assert code == 2
    one_error_line(err, command, f"{out}: exists and is not a directory")
    assert out.read_text() == "keep me\n" and sorted(os.listdir(tmp_path)) == ["result.csv", "short.toml"]
    assert no_work == []


@pytest.mark.parametrize("command", ["analyze", "simulate"])
def test_out_that_cannot_be_created_is_refused_before_any_work(tmp_path, short, capsys, no_work, command):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = blocker / "deeper" / "out"
    code, _, err = run(capsys, command, short, "--out", out)
    assert code == 2
    one_error_line(err, command, f"{out}: cannot be created: {blocker} is not a directory")
    assert sorted(os.listdir(tmp_path)) == ["file", "short.toml"] and blocker.read_text() == ""
    assert no_work == []


@pytest.mark.parametrize("command", ["analyze", "simulate"])
def test_out_holding_another_run_is_refused_without_overwrite(tmp_path, short, capsys, old_result, command,
                                                               no_work):
    out, before = old_result
    code, _, err = run(capsys, command, short, "--out", out)
    assert code == 2
    one_error_line(err, command, f"{out}: holds files of another run", "--overwrite")
    assert tree(out) == before and sorted(os.listdir(tmp_path)) == ["old", "short.toml"]
    assert no_work == []


def test_overwrite_does_not_replace_what_is_not_a_result(tmp_path, short, capsys, no_work):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "thesis.tex").write_text("precious\n")
    code, _, err = run(capsys, "analyze", short, "--out", out, "--overwrite")
    assert code == 2
    one_error_line(err, "analyze", f"{out}: holds files that are not a fivebar result")
    assert tree(out) == {"thesis.tex": hashlib.sha256(b"precious\n").hexdigest()}


def test_overwrite_does_not_replace_the_directory_of_the_scenario(tmp_path, capsys, old_result, no_work):
    out, _ = old_result
    scenario_file = out / "short.toml"
    scenario_file.write_text(SHORT)
    before = tree(out)
    code, _, err = run(capsys, "simulate", scenario_file, "--out", out, "--overwrite")
    assert code == 2
    one_error_line(err, "simulate", f"{out}: holds the input {scenario_file}")
    assert tree(out) == before


def test_an_empty_directory_is_used_without_overwrite(tmp_path, short, capsys):
    out = tmp_path / "empty"
    out.mkdir()
    code, stdout, err = run(capsys, "simulate", short, "--out", out)
    assert code == 0, err
    assert sorted(os.listdir(out)) == ["fig6_workspace.png", "fig7_joint_reference.png", "fig8_joint_error.png",
                                       "simulation.csv", "simulation.json"]
    assert f"wrote {out}" in stdout
    assert sorted(os.listdir(tmp_path)) == ["empty", "short.toml"]


def test_overwrite_replaces_the_directory_as_a_whole(tmp_path, short, capsys, old_result, short_result,
                                                    monkeypatch):
    monkeypatch.setattr(search_analysis, "analyze", lambda *args, **kwargs: short_result)
    out, _ = old_result
    code, _, err = run(capsys, "analyze", short, "--out", out, "--overwrite", "--quiet")
    assert code == 0, err
    files = sorted(os.listdir(out))
    assert files == ["arrays.npz", "envelope.csv", "envelope.nc", "fig10_contributions.png", "fig6_workspace.png",
                     "fig7_joint_reference.png", "fig8_joint_error.png", "fig8b_error_sum.png", "fig9_end_effector.png",
                     "meta.json"]
    assert (out / "fig6_workspace.png").read_bytes() != b"an old figure"
    assert sorted(os.listdir(tmp_path)) == ["old", "short.toml"]  # nothing staged or set aside is left
    meta = json.loads((out / "meta.json").read_text())
    assert meta["uncertain"] == ["v1"]


def test_missing_parents_of_out_are_created(tmp_path, short, capsys):
    out = tmp_path / "a" / "b" / "run"
    code, _, err = run(capsys, "simulate", short, "--out", out, "--quiet")
    assert code == 0, err
    assert (out / "simulation.csv").is_file()


def test_a_failure_while_writing_leaves_nothing(tmp_path, short, capsys, monkeypatch):
    def full_disk(result, summary, scenario, directory):
        (directory / "simulation.csv").write_text("half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli, "write_simulation", full_disk)
    out = tmp_path / "deep" / "out"
    code, _, err = run(capsys, "simulate", short, "--out", out)
    assert code == 2
    one_error_line(err, "simulate", f"{out}: cannot be written: No space left on device")
    assert sorted(os.listdir(tmp_path)) == ["short.toml"]  # the parent created for it is gone too


def test_a_bad_plant_parameter_writes_nothing(tmp_path, capsys):
    code, _, err = run(capsys, "simulate", "--preset", "paper", "--out", tmp_path / "x", "--plant", "v9=1")
    assert code == 2
    one_error_line(err, "simulate", "unknown plant parameter 'v9'")
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- interruptions and bugs

def test_ctrl_c_in_the_analysis_is_one_line_and_leaves_the_old_result(tmp_path, short, capsys, old_result,
                                                                      monkeypatch):
    out, before = old_result

    def interrupted(*args, **kwargs):
        assert len(glob.glob(str(tmp_path / ".old.partial-*"))) == 1  # the staging directory exists meanwhile
        raise KeyboardInterrupt

    monkeypatch.setattr(search_analysis, "analyze", interrupted)
    code, stdout, err = run(capsys, "analyze", short, "--out", out, "--overwrite")
    assert code == 130 and stdout == ""
    assert err == "fivebar analyze: interrupted\n"
    assert tree(out) == before and sorted(os.listdir(tmp_path)) == ["old", "short.toml"]


def test_ctrl_c_while_writing_leaves_nothing(tmp_path, short, capsys, short_result, monkeypatch):
    monkeypatch.setattr(search_analysis, "analyze", lambda *args, **kwargs: short_result)

    def interrupted_save(self, directory):
        (directory / "envelope.csv").write_text("output,alpha,t,lower,upper\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(FuzzyResult, "save", interrupted_save)
    code, _, err = run(capsys, "analyze", short, "--out", tmp_path / "out")
    assert code == 130 and err == "fivebar analyze: interrupted\n"
    assert sorted(os.listdir(tmp_path)) == ["short.toml"]


def test_a_bug_shows_its_traceback_and_leaves_nothing(tmp_path, short, capsys, monkeypatch):
    def bug(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(search_analysis, "analyze", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["analyze", str(short), "--out", str(tmp_path / "out")])
    assert sorted(os.listdir(tmp_path)) == ["short.toml"]


def _fivebar():
    script = pathlib.Path(sys.executable).parent / "fivebar"
    assert script.exists(), f"the console script is not installed beside {sys.executable}"
    return str(script)


def test_sigint_stops_a_real_run_with_one_line(tmp_path):
    out = tmp_path / "paper"
    # SIGINT as the terminal would deliver it (a background job may have inherited it ignored).
    process = subprocess.Popen([_fivebar(), "analyze", "--preset", "paper", "--out", str(out)], cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not glob.glob(str(tmp_path / ".paper.partial-*")):  # the command is past its checks, at work
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "no staging directory after 120 s"
            time.sleep(0.02)
        time.sleep(1.0)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 130, stderr
    assert stderr == "fivebar analyze: interrupted\n" and stdout == ""
    assert os.listdir(tmp_path) == []


# ----------------------------------------------------------------------------- nothing fuzzy

@pytest.mark.parametrize("table, listed", [("v1 = 0\n", "v1 = 0 %"), ("v1 = 0\nd2 = 0\n", "v1 = 0 %, d2 = 0 %")])
def test_a_scenario_with_nothing_fuzzy_is_refused_by_analyze(tmp_path, capsys, no_work, table, listed):
    path = tmp_path / "crisp.toml"
    path.write_text("[trajectory]\nduration = 0.1\n[fuzzy.dispersion]\n" + table)
    code, _, err = run(capsys, "analyze", path, "--out", tmp_path / "out")
    assert code == 2
    one_error_line(err, "analyze", "fuzzy.dispersion: nothing is fuzzy: every dispersion is 0", listed)
    assert sorted(os.listdir(tmp_path)) == ["crisp.toml"]
    assert no_work == []


def test_a_scenario_with_nothing_fuzzy_simulates(tmp_path, capsys):
    path = tmp_path / "crisp.toml"
    path.write_text("[trajectory]\nduration = 0.1\n[fuzzy.dispersion]\nv1 = 0\n")
    code, _, err = run(capsys, "simulate", path, "--out", tmp_path / "out", "--quiet")
    assert code == 0, err
    assert (tmp_path / "out" / "simulation.csv").is_file()


# ----------------------------------------------------------------------------- quiet, progress, summary

def test_quiet_prints_nothing_and_shows_no_progress(tmp_path, short, capsys, short_result, monkeypatch):
    seen = {}

    def analyze(scenario, progress=None, polish_budget=20):
        seen["progress"], seen["polish_budget"] = progress, polish_budget
        return short_result

    monkeypatch.setattr(search_analysis, "analyze", analyze)
    code, stdout, err = run(capsys, "analyze", short, "--out", tmp_path / "quiet", "--quiet", "--polish-budget", 4)
    assert (code, stdout, err) == (0, "", "")
    assert seen["progress"].enabled is False and seen["polish_budget"] == 4
    assert (tmp_path / "quiet" / "envelope.csv").is_file()

    code, stdout, err = run(capsys, "analyze", short, "--out", tmp_path / "loud", "--no-progress")
    assert code == 0 and err == "" and seen["progress"].enabled is False
    assert stdout.startswith("peak envelope width") and stdout.endswith(f"wrote {tmp_path / 'loud'}\n")
    assert "simulations: " in stdout

    code, stdout, err = run(capsys, "simulate", short, "--out", tmp_path / "sim", "--quiet")
    assert (code, stdout, err) == (0, "", "")


def test_an_analysis_writes_the_contract_files(tmp_path, short, capsys):
    out = tmp_path / "run"
    code, stdout, err = run(capsys, "analyze", short, "--out", out)
    assert code == 0, err
    table = np.genfromtxt(out / "envelope.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert table.dtype.names == ("output", "alpha", "t", "lower", "upper")
    assert len(table) == 5 * 2 * 101
    assert np.all(table["lower"] <= table["upper"])
    meta = json.loads((out / "meta.json").read_text())
    for key in ("wall_s", "n_simulations", "settings", "versions", "seed"):
        assert key in meta
    for figure in ("fig6_workspace.png", "fig7_joint_reference.png", "fig8_joint_error.png", "fig9_end_effector.png"):
        assert (out / figure).stat().st_size > 10_000
    assert "peak envelope width" in stdout
    plots.plt.close("all")


def test_simulate_writes_table_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = run(capsys, "simulate", "--preset", "paper", "--out", out,
                            "--plant", "v1=105,v2=105,d1=52.5,d2=52.5")
    assert code == 0, err
    table = np.genfromtxt(out / "simulation.csv", delimiter=",", names=True)
    for column in ("t", "qa1", "qa2", "e1", "e2", "xp", "yp", "tau1", "tau2"):
        assert column in table.dtype.names
    assert len(table) == 2001
    assert np.abs(table["e1"]).max() == pytest.approx(3.0e-3, rel=0.03)
    for figure in ("fig6_workspace.png", "fig7_joint_reference.png"):
        assert (out / figure).stat().st_size > 10_000
    summary = json.loads((out / "simulation.json").read_text())
    assert summary["plant_overrides"] == {"v1": 105.0, "v2": 105.0, "d1": 52.5, "d2": 52.5}
    assert stdout.startswith("max |e1| = ")


# ----------------------------------------------------------------------------- help and version

def _parsers():
    parser = cli.build_parser()
    commands = next(action for action in parser._actions if action.dest == "command")
    return {"fivebar": parser, **{f"fivebar {name}": sub for name, sub in commands.choices.items()}}


@pytest.mark.parametrize("name", ["fivebar", "fivebar analyze", "fivebar simulate"])
def test_every_option_has_help_and_no_markup(name):
    parser = _parsers()[name]
    for action in parser._actions:
        assert action.help, f"{name}: {action.option_strings or action.dest} has no help"
    text = parser.format_help()
    assert "``" not in text and not re.search(r":(func|class|mod|meth):", text)


def test_help_names_preset_and_scenario():
    analyze_help = _parsers()["fivebar analyze"].format_help()
    assert "--preset {paper}" in analyze_help and "SCENARIO.toml" in analyze_help
    assert "--overwrite" in analyze_help and "--quiet" in analyze_help and "--no-progress" in analyze_help


def test_a_negative_polish_budget_is_a_usage_error(tmp_path, capsys, no_work):
    with pytest.raises(SystemExit) as stop:
        cli.main(["analyze", "--out", str(tmp_path / "out"), "--polish-budget", "-1"])
    assert stop.value.code == 2
    assert "--polish-budget: must be >= 0, got -1" in capsys.readouterr().err
    assert os.listdir(tmp_path) == []


def test_version_names_the_package_casadi_and_sympy():
    done = subprocess.run([_fivebar(), "--version"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout == (f"fivebar {metadata.version('fivebar-fuzzy')} (casadi {metadata.version('casadi')}, "
                           f"sympy {metadata.version('sympy')})\n")
