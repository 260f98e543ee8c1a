"""The paper preset's nominal run and its 16 friction corners, as a committed reference.

``python -m tests.paper_runs`` wrote ``tests/data/paper_runs_before_payload.npz``
from the model as it was before the payload and gravity were added to it (22
parameters); the test of today's model with ``m_payload = 0`` and ``g = 0``
computes the same runs with `paper_runs` and compares them with that file.

The runs: the preset ``uncertainty.model.scenario.Simulator.from_scenario(preset("paper"))`` (RK4,
dt = 1 ms, 2001 instants) for the nominal plant (row 0) and the 16 plants whose
friction v1 v2 d1 d2 is each at -5 % or +5 % of its paper value (rows 1-16, in
the order of ``itertools.product((-1, 1), repeat=4)`` over (v1, v2, d1, d2)),
all other parameters nominal.  Every plant is set by name, so the helper reads
any parameter vector that keeps these names.
"""

import itertools
import pathlib

import numpy as np

from uncertainty.model.parameters import INDEX, with_values
from uncertainty.model.scenario import preset
from uncertainty.simulation.simulate import Simulator

FRICTION = ("v1", "v2", "d1", "d2")
DISPERSION = 0.05
REFERENCE = pathlib.Path(__file__).resolve().parent / "data" / "paper_runs_before_payload.npz"


def corner_signs():
    """(17, 4) signs of the friction offsets: row 0 nominal, then the 16 corners."""
    return np.array([(0, 0, 0, 0)] + list(itertools.product((-1, 1), repeat=4)), dtype=float)


def paper_runs():
    """Joint errors and end-effector paths of the nominal run and the 16 friction corners.

    Returns
    -------
    dict
        ``signs`` (17, 4), ``plants`` (17, n_parameters), ``t`` (2001,),
        ``e`` (17, 2, 2001) rad and ``xy`` (17, 2, 2001) m.
    """
    simulator = Simulator.from_scenario(preset("paper"))
    base = simulator.model_parameters
    signs = corner_signs()
    plants = np.array([with_values(base, {name: base[INDEX[name]] * (1 + DISPERSION * sign)
                                          for name, sign in zip(FRICTION, row)}) for row in signs])
    _, outputs = simulator.outputs(plants)
    return {"signs": signs, "plants": plants, "t": simulator.times,
            "e": np.ascontiguousarray(outputs[:, :, 0:2].transpose(0, 2, 1)),
            "xy": np.ascontiguousarray(outputs[:, :, 2:4].transpose(0, 2, 1))}


def main():
    runs = paper_runs()
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, signs=runs["signs"], t=runs["t"], e=runs["e"], xy=runs["xy"])
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
