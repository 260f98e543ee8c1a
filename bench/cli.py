"""Benchmark: how soon ``fivebar`` answers when it has nothing to compute, against ``python -c "import numpy"``.

Each command runs in a fresh process, ``REPEATS`` times, interleaved with the
baseline so that a busy machine slows both alike; the table gives the median
wall time of each and its ratio to the baseline's median, against the target
of ``TARGET`` times.  The commands: ``--version``, ``analyze --help``, a
scenario refused for an unknown key, a missing scenario file and a study
refused for an unknown swept key.
"""

import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

from bench import Table

REPEATS = 5
#: At most this many times the baseline's median.
TARGET = 2.5
FIVEBAR = pathlib.Path(sys.executable).with_name("fivebar")


def _seconds(command):
    start = time.perf_counter()
    subprocess.run(command, capture_output=True, check=False)
    return time.perf_counter() - start


def _commands(directory):
    bad_scenario = directory / "bad.toml"
    bad_scenario.write_text("[controller]\nomega = 70\n")
    bad_study = directory / "study.toml"
    bad_study.write_text('[base]\npreset = "paper"\n[sweep]\n"controller.omega" = [40, 70]\n')
    out = str(directory / "out")
    return {
        "fivebar --version": [str(FIVEBAR), "--version"],
        "fivebar analyze --help": [str(FIVEBAR), "analyze", "--help"],
        "analyze, unknown key": [str(FIVEBAR), "analyze", str(bad_scenario), "--out", out],
        "analyze, missing file": [str(FIVEBAR), "analyze", str(directory / "missing.toml"), "--out", out],
        "simulate, unknown key": [str(FIVEBAR), "simulate", str(bad_scenario), "--out", out],
        "study, unknown key": [str(FIVEBAR), "study", str(bad_study), "--out", out],
    }


def run():
    """Time every command against the baseline; returns the table."""
    baseline_command = [sys.executable, "-c", "import numpy"]
    with tempfile.TemporaryDirectory() as folder:
        commands = _commands(pathlib.Path(folder))
        times = {name: [] for name in ["python -c 'import numpy'", *commands]}
        for _ in range(REPEATS):
            for name, command in [("python -c 'import numpy'", baseline_command), *commands.items()]:
                times[name].append(_seconds(command))
    baseline = statistics.median(times["python -c 'import numpy'"])
    table = Table(f"fivebar's first answer (median of {REPEATS} fresh processes; target <= {TARGET:g}x the baseline)",
                  ("command", "median s", "x baseline", "target met"))
    for name, seconds in times.items():
        median = statistics.median(seconds)
        ratio = median / baseline
        table.add_row(name, f"{median:.3f}", f"{ratio:.2f}", "" if name.startswith("python") else
                      ("yes" if ratio <= TARGET else "NO"))
    table.notes.append("every wall time (s): " + "; ".join(f"{name}: {', '.join(f'{s:.2f}' for s in seconds)}"
                                                            for name, seconds in times.items()))
    return table


if __name__ == "__main__":
    print(run().render())
