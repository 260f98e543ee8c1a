"""The every-bound stage (``[analysis] polish_every_bound``) on the pick-and-place example under each feedback law.

``python -m bench every_bound``.  The example (``examples/pick_and_place.toml``)
under each feedback law (``KINDS``) at its default gains, every output bounded
(as ``tests/test_exactness_controllers.py`` runs it), analysed once untimed
(which builds and loads the libraries) and then with ``polish_every_bound =
false`` and at the default ``"auto"``, one after the other.  On this example
the refinement runs out of rounds under each of these laws, so ``"auto"`` runs
the stage (the benchmark fails where it did not).  The ratio is the time with
the stage over the time without; the bounds with it must contain the bounds
without it, or the benchmark fails.  The largest widening per output is given
as a fraction of the output's peak width.  (``feedforward`` is left out: its
refinement settles in one round, so ``"auto"`` does not run the stage.)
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
KINDS = ("computed_torque", "passivity", "sliding_mode", "pid")


def scenario_of(kind, polish_every_bound):
    """The example under the law ``kind`` (its default gains), every output bounded, the key as given."""
    scenario = load(EXAMPLE)
    return dataclasses.replace(scenario, controller=ControllerSettings(kind=kind),
                               analysis=dataclasses.replace(scenario.analysis, outputs=OUTPUTS,
                                                            polish_every_bound=polish_every_bound))


def run():
    """Time each law's analysis without the stage and at "auto"; the table of both and their ratio."""
    rows = {}
    for kind in KINDS:
        uncertainty.analyze(scenario_of(kind, False), progress=False)  # libraries built and loaded, not timed
        results = {}
        for setting in (False, "auto"):
            start = time.perf_counter()
            results[setting] = (uncertainty.analyze(scenario_of(kind, setting), progress=False),
                                time.perf_counter() - start)
        rows[kind] = results
    return _table(rows)


def _widening(without, with_stage):
    """The largest widening of a bound per output, as a fraction of its peak width; fails on a narrower bound."""
    if not (np.all(with_stage.bounds[..., 1] >= without.bounds[..., 1])
            and np.all(with_stage.bounds[..., 0] <= without.bounds[..., 0])):
        raise AssertionError("polish_every_bound: a bound with the stage is narrower than without it")
    peak = np.max(without.bounds[..., 1] - without.bounds[..., 0], axis=(1, 2))
    return np.max(np.maximum(with_stage.bounds[..., 1] - without.bounds[..., 1],
                             without.bounds[..., 0] - with_stage.bounds[..., 0]), axis=(1, 2)) / peak


def _table(rows):
    """The table of {kind: {False: (result, wall s), "auto": (result, wall s)}}."""
    table = Table("The every-bound stage on pick-and-place (every output): each law's analysis at the default "
                  "polish_every_bound = \"auto\" against false",
                  ("kind", "setting", "wall s", "x without", "stage s", "SLSQP problems", "improving", "rounds",
                   "uncertified left", "simulations", "largest widening (of the peak)"))
    for kind, results in rows.items():
        without, without_s = results[False]
        if results["auto"][0].counts["refinement_settled"] or "every_bound_polishes" not in results["auto"][0].counts:
            raise AssertionError(f"{kind}: the refinement settled, so \"auto\" did not run the stage")
        widening = _widening(without, results["auto"][0])
        for setting, (result, seconds) in results.items():
            counts = result.counts
            largest = "" if setting is False else ", ".join(
                f"{name} {value:.1e}" for name, value in zip(result.outputs, widening))
            table.add_row(kind, str(setting).lower(), f"{seconds:.1f}", f"{seconds / without_s:.2f}",
                          f"{counts['stage_seconds'].get('every_bound', 0.0):.1f}",
                          *(str(counts.get(key, 0)) for key in ("every_bound_polishes",
                                                                  "improved_by_every_bound_polish",
                                                                  "every_bound_rounds")),
                          str(counts["uncertified_left"]), str(result.n_simulations), largest)
    table.notes += [
        "each law after one untimed analysis that built and loaded its libraries; x without: wall s over the "
        "same law's without the stage; largest widening: of a bound by the stage, per output, as a fraction of "
        "its peak width.",
        "Reproduce: .venv/bin/python -m bench every_bound"]
    return table


if __name__ == "__main__":
    print(run().render())
