"""Ctrl-C at any moment of ``fivebar analyze``, the modules' loading included: one line, exit 130, nothing written.

The command runs in a session of its own and gets SIGINT as a terminal sends
it, to its whole process group (compilers and worker threads included), at
0.3 s and 0.6 s (Python, numpy and matplotlib loading), 1 s, 1.5 s and 2 s (the
scenario read, the analysis' modules loading, the reference checked through
CasADi) and 5 s (the analysis running).  A Ctrl-C that a library swallowed
(CasADi's SWIG layer catches a ``KeyboardInterrupt`` raised in its callbacks
into Python) or turned into another error still stops the run, and one during
a compiled module's initialisation is held until the module has loaded:
``uncertainty.interrupts``.
"""

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

FIVEBAR = pathlib.Path(sys.executable).with_name("fivebar")


@pytest.mark.parametrize("after_s", [0.3, 0.6, 1.0, 1.5, 2.0, 5.0])
def test_ctrl_c_is_one_line_and_exit_130_with_nothing_written(tmp_path, after_s):
    out = tmp_path / "paper"
    process = subprocess.Popen([str(FIVEBAR), "analyze", "--preset", "paper", "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(after_s)
    assert process.poll() is None, "the analysis ended before it could be interrupted"
    os.killpg(process.pid, signal.SIGINT)
    stdout, stderr = process.communicate(timeout=300)
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert process.returncode == 130, stderr
    assert len(lines) == 1 and lines[0].endswith("interrupted"), stderr
    assert stdout == ""
    assert not out.exists()
    assert sorted(path.name for path in tmp_path.iterdir()) == [], "a staging directory was left behind"


def _swallowed_ctrl_c():
    """SIGINT to this process, its ``KeyboardInterrupt`` caught as CasADi's SWIG layer does (a failed overload)."""
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.0)  # the handler runs here
    except KeyboardInterrupt:
        return
    raise AssertionError("SIGINT did not raise KeyboardInterrupt")


def test_a_ctrl_c_a_library_swallowed_stops_the_run_at_the_next_report_and_writes_nothing(tmp_path):
    from uncertainty import interrupts
    from uncertainty.progress import Progress
    from uncertainty.report.output import StagedOutput

    previous = signal.getsignal(signal.SIGINT)
    try:
        interrupts.install()
        interrupts.checkpoint()  # nothing received yet: no effect
        Progress(False)("stage", 0, 1)
        output = StagedOutput(tmp_path / "out", overwrite=False)
        with pytest.raises(KeyboardInterrupt):
            with output as staging:
                _swallowed_ctrl_c()
                (staging / "file").write_text("x")
        assert sorted(tmp_path.iterdir()) == [], "the run was committed or its staging left behind"
        with pytest.raises(KeyboardInterrupt):
            Progress(False)("stage", 0, 1)  # a report, even one not shown, is a checkpoint
        interrupts.install()  # a new command starts unlatched
        Progress(False)("stage", 0, 1)
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_ctrl_c_while_a_module_loads_is_held_until_it_has_loaded(tmp_path, monkeypatch):
    """Raised inside a compiled module's initialisation, the interrupt leaves it half-built (the interpreter aborts)."""
    from uncertainty import interrupts

    (tmp_path / "slow_to_load.py").write_text(
        "import os, signal, time\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(1.0)  # the handler runs here, inside the import\n"
        "LOADED = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.getsignal(signal.SIGINT)
    try:
        interrupts.install()
        import slow_to_load

        assert slow_to_load.LOADED, "the import was stopped half-way"
        with pytest.raises(KeyboardInterrupt):
            interrupts.checkpoint()  # held, not lost
        interrupts.install()
        with pytest.raises(KeyboardInterrupt):
            _swallowed_ctrl_c_raises()  # outside an import the interrupt is raised at once
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.modules.pop("slow_to_load", None)


def _swallowed_ctrl_c_raises():
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(1.0)
    raise AssertionError("SIGINT did not raise KeyboardInterrupt")


def test_an_error_raised_after_a_ctrl_c_is_reported_as_the_interrupt(monkeypatch, capsys):
    """CasADi turns a ``KeyboardInterrupt`` raised in its conversion to numpy into a ``SystemError``."""
    from uncertainty import interrupts
    from uncertainty.cli import analyze as analysis_cli
    from uncertainty.cli import parser

    def interrupted_inside_casadi(args):
        _swallowed_ctrl_c()
        raise SystemError("<function DM.__array__> returned a result with an exception set")

    def failing(args):
        raise SystemError("a genuine failure")

    previous = signal.getsignal(signal.SIGINT)
    try:
        interrupts.install()
        monkeypatch.setattr(analysis_cli, "run", interrupted_inside_casadi)
        assert parser.main(["analyze", "--preset", "paper", "--out", "unused"]) == 130
        assert capsys.readouterr().err == "fivebar analyze: interrupted\n"
        interrupts.install()
        monkeypatch.setattr(analysis_cli, "run", failing)
        with pytest.raises(SystemError, match="a genuine failure"):  # without a Ctrl-C an error stays an error
            parser.main(["analyze", "--preset", "paper", "--out", "unused"])
    finally:
        signal.signal(signal.SIGINT, previous)
