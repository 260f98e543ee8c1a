"""Benchmark: the analysis with many fuzzy parameters, against ``bench.reference_many``, timed against the preset.

In one run, each analysis in a process of its own (so that its peak memory is
its own, read by ``os.wait4``):

* the paper preset (4 friction coefficients), the base of the time ratios;
* the scenarios ``8``, ``12`` and ``all`` of ``bench.reference_many``, each
  compared with its cached reference: the worst |bound - reference| over
  outputs, the levels alpha = 0 and 0.5 and the reference's instants (all of
  them for 8 and 12, `bench.reference_many.INSTANTS_ALL_S` for ``all``),
  relative to the reference's peak width per output and level, and which way
  the worst differences go ("short": the analysis' bound lies inside the
  reference's; "beyond": outside, i.e. the reference missed it);
* the first-run compilation of the ``all`` scenario's kernels (the roll-outs,
  the sensitivity kernels, the adjoint sweeps, the IPOPT polish) in an empty
  cache directory.

Before any analysis is timed, every kernel and IPOPT polish the analyses load
is built into (or found in) the cache, so that no analysis time includes a build.
"""

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench import Table, reference_many

ROOT = pathlib.Path(__file__).resolve().parent.parent

_ANALYSIS = """
import json, pathlib, re, sys, time
import numpy as np
import uncertainty
from tests.fixed_step import one_substep
from uncertainty.model.scenario import preset
name, out = sys.argv[1], sys.argv[2]
if name == "paper":
    scenario = one_substep(preset("paper"))
else:
    from bench.reference_many import scenario as many
    scenario = many(name)
start = time.perf_counter()
result = uncertainty.analyze(scenario, progress=False)
seconds = time.perf_counter() - start
np.save(out, result.bounds)
# VmHWM: the peak resident set of this process' own address space (the parent's ru_maxrss of a
# forked child also counts the parent's high-water mark at the fork).
peak = int(re.search(r"VmHWM:\\s*(\\d+) kB", pathlib.Path("/proc/self/status").read_text()).group(1)) / 1024
print(json.dumps({"seconds": seconds, "n_simulations": result.n_simulations, "n_uncertain": len(result.uncertain),
                  "counts": result.counts, "table": result.contribution_table(top=3), "peak_mib": peak}))
"""

_COMPILE = """
import json, sys, time
from bench.reference_many import scenario as many
from uncertainty.search.kernel_warmup import warm_kernels
from uncertainty.model.parameters import INDEX
from uncertainty.search.polish import BoundPolisher
from tests.fixed_step import one_substep
from uncertainty.model.scenario import preset
from uncertainty.simulation.simulate import Simulator
scenario = one_substep(preset("paper")) if sys.argv[1] == "paper" else many(sys.argv[1])
simulator = Simulator.from_scenario(scenario)
indices = [INDEX[name] for name in scenario.uncertain]
start = time.perf_counter()
warm_kernels(simulator, scenario.robot, indices, polish=True)
kernels = time.perf_counter() - start
BoundPolisher(simulator, scenario.robot, indices)
print(json.dumps({"kernels": kernels, "total": time.perf_counter() - start}))
"""


def _child(code, arguments, environment=None):
    """Run ``code`` in a fresh interpreter; returns (its JSON output, wall s, CPU s)."""
    env = dict(os.environ, **(environment or {}))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    start = time.perf_counter()
    process = subprocess.Popen([sys.executable, "-c", code, *arguments], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=env)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    out, err = process.stdout.read(), process.stderr.read()
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        raise RuntimeError(f"child {arguments} failed ({process.returncode}):\n{err[-3000:]}")
    return json.loads(out.strip().splitlines()[-1]), wall, usage.ru_utime + usage.ru_stime


def _compare(bounds, reference):
    """Worst |error| / peak, the count above 1e-3, and the worst short and beyond (levels 0 and 0.5)."""
    levels = [a for a in range(len(reference["alpha_levels"]))
              if np.any(reference["boxes"][a][:, 1] > reference["boxes"][a][:, 0])]
    mine = bounds[:, levels][:, :, reference["instants"]]
    theirs = reference["bounds"][:, levels]
    peaks = np.max(theirs[..., 1] - theirs[..., 0], axis=2)[:, :, None, None]
    difference = (mine - theirs) / peaks
    short = np.maximum(np.maximum(difference[..., 0], 0.0), np.maximum(-difference[..., 1], 0.0))
    beyond = np.maximum(np.maximum(-difference[..., 0], 0.0), np.maximum(difference[..., 1], 0.0))
    error = np.abs(difference)
    return {"worst": float(error.max()), "above_1e-3": int(np.sum(error > 1e-3)), "short": float(short.max()),
            "beyond": float(beyond.max()), "bounds": int(error.size)}


def run():
    """Run the analyses, compare them with the references and return the table.

    Returns
    -------
    bench.Table
    """
    started = time.perf_counter()
    table = Table("many fuzzy parameters: the analysis against bench/reference_many_*.npz, each analysis in its own "
                  "process, in one run", ("scenario", "parameters", "analysis s", "ratio to preset",
                                          "process wall s", "CPU s", "peak MiB", "simulations", "worst error / peak",
                                          "> 1e-3", "short / beyond"))
    notes = []
    with tempfile.TemporaryDirectory() as tmp:
        runs = {}
        names = ("paper", *reference_many.SCENARIOS)
        for name in names:
            # Every kernel and IPOPT polish an analysis loads is built (or found) before any is timed;
            # the first-run compilation is measured apart, below.
            _child(_COMPILE, [name])
        for name in names:
            path = pathlib.Path(tmp) / f"{name}.npy"
            runs[name] = (*_child(_ANALYSIS, [name, str(path)]), np.load(path))
        base = runs["paper"][0]["seconds"]
        for name, (info, wall, cpu, bounds) in runs.items():
            cells = ["-", "-", "-"]
            if name != "paper":
                try:
                    reference = reference_many.load(name)
                except FileNotFoundError as error:
                    notes.append(str(error))
                else:
                    comparison = _compare(bounds, reference)
                    cells = [f"{comparison['worst']:.1e}", str(comparison["above_1e-3"]),
                             f"{comparison['short']:.1e} / {comparison['beyond']:.1e}"]
                    if reference["stale"]:
                        notes.append(f"WARNING: reference {name} may be stale ({'; '.join(reference['stale'])}); "
                                     f"rebuild with `{reference_many.COMMAND} {name}`")
            table.add_row(name, str(info["n_uncertain"]), f"{info['seconds']:.1f}", f"{info['seconds'] / base:.2f}",
                          f"{wall:.1f}", f"{cpu:.1f}", f"{info['peak_mib']:.0f}", f"{info['n_simulations']:,}", *cells)
            notes.append(f"{name}: stages (s) {json.dumps(info['counts'].get('stage_seconds', {}))}; certified "
                         f"{info['counts'].get('certified')} of {info['counts'].get('bounds')}")
        with tempfile.TemporaryDirectory() as cache:
            compiled, wall, cpu = _child(_COMPILE, ["all"], {"FIVEBAR_CACHE_DIR": cache})
        notes.append(f"first-run compilation of the 'all' scenario's kernels in an empty cache: "
                     f"{compiled['total']:.1f} s wall ({compiled['kernels']:.1f} s building the roll-outs, "
                     f"sensitivity kernels, adjoint sweeps and the polish's library side by side, the rest "
                     f"setting up the IPOPT polish), {cpu:.1f} s CPU (gcc included)")
        notes.append(f"top 3 shares of the 'all' scenario:\n{runs['all'][0]['table']}")
    notes.append("error: over outputs, alpha = 0 and 0.5 and the reference's instants (all for 8 and 12, 20 for "
                 "'all'), |bound - reference| / the reference's peak width; short = inside the reference, beyond = "
                 "outside it (the reference missed it). Ratios are of the analyses' own times (uncertainty.analyze), "
                 "measured in one run; the process wall time adds the interpreter's start, the imports and loading the "
                 "kernels.")
    notes.append(f"whole benchmark: {time.perf_counter() - started:.1f} s.")
    table.notes.extend(notes)
    return table


if __name__ == "__main__":
    print(run().render())
