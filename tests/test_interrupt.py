"""Ctrl-C at any moment of ``fivebar analyze``, the modules' loading included: one line, exit 130, nothing written.

The command runs in a session of its own and gets SIGINT as a terminal sends
it, to its whole process group (compilers and worker threads included), at
0.3 s (Python and numpy loading), 1 s (the scenario read, the analysis'
modules loading) and 5 s (the analysis running).
"""

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

FIVEBAR = pathlib.Path(sys.executable).with_name("fivebar")


@pytest.mark.parametrize("after_s", [0.3, 1.0, 5.0])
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
