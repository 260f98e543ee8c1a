"""``[analysis] polish_every_bound`` on the pick-and-place example under the joint PID: its cost and what it moves.

``python -m bench every_bound``.  The example (``examples/pick_and_place.toml``)
under ``[controller] kind = "pid"`` at its default gains, every output bounded
(as ``tests/test_exactness_controllers.py`` runs it), analysed once untimed
(which builds and loads the libraries) and then with the key off and on, one
after the other.  The ratio is the time with the stage over the time without;
the bounds with it must contain the bounds without it, or the benchmark fails.
Where they differ, the largest widening per output is given as a fraction of
the output's peak width.
"""

import dataclasses
import pathlib
import time

import numpy as np

import uncertainty
from bench import Table
from uncertainty.model.scenario_file import load
from uncertainty.model.settings import ControllerSettings

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "pick_and_place.toml"
OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp", "tau1", "tau2")


def scenario_of(polish_every_bound):
    """The example under the joint PID, every output bounded, the key as given."""
    scenario = load(EXAMPLE)
    return dataclasses.replace(scenario, controller=ControllerSettings(kind="pid"),
                               analysis=dataclasses.replace(scenario.analysis, outputs=OUTPUTS,
                                                            polish_every_bound=polish_every_bound))


def run():
    """Time the analysis without and with the stage; the table of both and their ratio."""
    uncertainty.analyze(scenario_of(False), progress=False)  # libraries built and loaded, not timed
    results = {}
    for on in (False, True):
        start = time.perf_counter()
        results[on] = (uncertainty.analyze(scenario_of(on), progress=False), time.perf_counter() - start)
    return _table(results)


def _table(results):
    """The table of {False: (result, wall s), True: (result, wall s)}."""
    (without, without_s), (with_stage, with_s) = results[False], results[True]
    if not (np.all(with_stage.bounds[..., 1] >= without.bounds[..., 1])
            and np.all(with_stage.bounds[..., 0] <= without.bounds[..., 0])):
        raise AssertionError("polish_every_bound: a bound with the stage is narrower than without it")
    peak = np.max(without.bounds[..., 1] - without.bounds[..., 0], axis=(1, 2))
    widening = np.max(np.maximum(with_stage.bounds[..., 1] - without.bounds[..., 1],
                                 without.bounds[..., 0] - with_stage.bounds[..., 0]), axis=(1, 2)) / peak
    table = Table("polish_every_bound on pick-and-place under PID (every output): the analysis with the stage "
                  "against without", ("polish_every_bound", "wall s", "x without", "stage s", "SLSQP problems",
                                      "improving", "rounds", "uncertified left", "simulations"))
    for on, (result, seconds) in results.items():
        counts = result.counts
        table.add_row(str(on).lower(), f"{seconds:.1f}", f"{seconds / without_s:.2f}",
                      f"{counts['stage_seconds'].get('every_bound', 0.0):.1f}",
                      str(counts.get("every_bound_polishes", 0)), str(counts.get("improved_by_every_bound_polish", 0)),
                      str(counts.get("every_bound_rounds", 0)), str(counts["uncertified_left"]),
                      str(result.n_simulations))
    table.notes += [
        "largest widening of a bound by the stage, per output (fraction of its peak width): "
        + ", ".join(f"{name} {value:.2e}" for name, value in zip(without.outputs, widening)),
        "after one untimed analysis that built and loaded the libraries; with_s / without_s = "
        f"{with_s / without_s:.2f}.",
        "Reproduce: .venv/bin/python -m bench every_bound"]
    return table


if __name__ == "__main__":
    print(run().render())
