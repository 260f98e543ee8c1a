"""Benchmark: how long the first analysis of each example waits for its compiled kernels, in an empty cache.

Each example (the paper preset, ``examples/pick_and_place.toml``,
``examples/vertical_via_points.toml``) runs ``uncertainty.analyze`` once in a
fresh process whose cache (``FIVEBAR_CACHE_DIR``) is a new empty directory, one
example after the other, so that no two compile at once.  The process reports
the time the analysis waited in ``uncertainty.search.kernel_warmup.warm``: for
the kernels before its first simulation (its ``compilation`` stage in
``meta.json``) and, when it polishes, for the IPOPT polish's library, built on
first use; their sum is the compile time, against the target of ``TARGET``
seconds.  Compilers run one per CPU, so a machine busy with other work
compiles more slowly: the table gives the load average before each run.
"""

import json
import os
import pathlib
import subprocess
import sys
import tempfile

from bench import Table

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: The examples: the preset, or a scenario file.
EXAMPLES = {"paper preset": "paper", "pick_and_place": ROOT / "examples" / "pick_and_place.toml",
            "vertical_via_points": ROOT / "examples" / "vertical_via_points.toml"}
#: At most this many seconds of compiling in the first analysis of each example.
TARGET = 15.0

_FIRST_RUN = """
import json, sys
import uncertainty
from uncertainty.model.scenario import preset
from uncertainty.model.scenario_file import load
from uncertainty.search import kernel_warmup

which = sys.argv[1]
scenario = preset(which) if which == "paper" else load(which)
result = uncertainty.analyze(scenario, progress=False)
print(json.dumps({"stages": result.counts["stage_seconds"], "waits": list(kernel_warmup.WAITS)}))
"""


def first_run(example):
    """The stage seconds and the waits of ``kernel_warmup.warm`` of the first analysis of ``example``.

    Parameters
    ----------
    example : str or pathlib.Path
        ``"paper"`` or a scenario file.

    Returns
    -------
    dict
        ``stages`` (name -> s) and ``waits`` (list of [label, s]).
    """
    with tempfile.TemporaryDirectory(prefix="fivebar-compile-") as cache:
        environment = {**os.environ, "FIVEBAR_CACHE_DIR": cache}
        done = subprocess.run([sys.executable, "-c", _FIRST_RUN, str(example)], capture_output=True, text=True,
                              env=environment, cwd=ROOT, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def run():
    """The first analysis of every example in an empty cache; returns the table of its compile times.

    Returns
    -------
    bench.Table
    """
    table = Table(f"First analysis of each example in an empty cache: seconds waiting for compilers (target <= "
                  f"{TARGET:g} s)", ("example", "kernels s", "polish s", "compile s", "analysis s", "load avg",
                                     "target met"))
    for label, example in EXAMPLES.items():
        load_average = os.getloadavg()[0]
        report = first_run(example)
        waits = report["waits"]
        kernels = report["stages"]["compilation"]
        polish = sum(seconds for name, seconds in waits if name == "the IPOPT polish")
        compiled = sum(seconds for _, seconds in waits)
        table.add_row(label, f"{kernels:.1f}", f"{polish:.1f}", f"{compiled:.1f}",
                      f"{sum(report['stages'].values()):.1f}", f"{load_average:.2f}",
                      "yes" if compiled <= TARGET else "NO")
    table.notes += [
        f"kernels: the analysis' compilation stage (meta.json), its compilers one per CPU ({os.cpu_count()} here);",
        "polish: the IPOPT polish's library, built when the analysis first polishes (0: it never did);",
        "compile: every wait for libraries to load or build; analysis: the sum of the stage seconds;",
        "load avg: the 1-minute load average before the run (other work slows the compilers).",
        "Reproduce: .venv/bin/python -m bench compile",
    ]
    return table
