"""At alpha = 1 a triangular number's cut is its peak, so the bounds there are the nominal run, bit for bit.

The scenario is a short cousin of the vertical example (``examples/vertical_via_points.toml``):
a line under gravity, with a payload, the four link masses uncertain.  A simulation runs the
nominal plant by the cheapest roll-out variant (it equals the model), a sensitivity run of the
same point by the general one; the two agree only to rounding, and only one of them is the
nominal run.  A trapezoidal number's core is a range, not a point: there the property does not
hold and is not tested.
"""

import numpy as np
import pytest

import uncertainty
from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario_file import from_dict
from uncertainty.search.envelope import Envelope, output_values
from uncertainty.search.state import AnalysisState
from uncertainty.simulation.simulate import Simulator

#: 0.4 s at 1 ms: the two variants' e_2, x_P, y_P first part at 0.175 s, and at 94 of the 401 instants.
SHORT_VERTICAL = {
    "robot": {"g_y": -9.81, "m_payload": 0.3},
    "trajectory": {"kind": "line", "start": [-0.05, 0.10], "end": [0.05, 0.12], "motion_time": 0.3,
                   "duration": 0.4, "dt": 0.001},
    "fuzzy": {"alpha_levels": [0.0, 0.5, 1.0], "dispersion": {"m1_1": 5, "m1_2": 5, "m2_1": 5, "m2_2": 5}},
    "analysis": {"generations": 2},
}


@pytest.fixture(scope="module")
def result():
    return uncertainty.analyze(from_dict(SHORT_VERTICAL), progress=False)


def test_the_scenario_has_a_point_at_alpha_one_and_masses_uncertain(result):
    top = result.alpha_levels.index(1.0)
    assert np.all(result.boxes[top, :, 0] == result.boxes[top, :, 1])
    assert set(result.uncertain) == {"m1_1", "m1_2", "m2_1", "m2_2"}


def test_the_alpha_one_bounds_are_the_nominal_run_bit_for_bit(result):
    top = result.alpha_levels.index(1.0)
    for side in (0, 1):
        off = result.bounds[:, top, :, side] != result.nominal
        assert not off.any(), f"side {side}: {int(off.sum())} bounds differ from the nominal run, " \
            f"by up to {np.abs(result.bounds[:, top, :, side] - result.nominal).max():.1e}"


def test_a_sensitivity_run_of_a_point_not_simulated_before_registers_its_simulation():
    scenario = from_dict(SHORT_VERTICAL)
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    boxes = np.array([alpha_cut_box(list(scenario.fuzzy_numbers().values()), level)
                      for level in scenario.alpha_levels])
    envelope = Envelope(boxes, len(scenario.analysis.outputs), len(simulator.times))
    study = AnalysisState(scenario, simulator, envelope, indices)
    nominal = np.asarray(scenario.robot, dtype=float)[indices]
    [(y, _)] = [(y[0], dy) for _, y, dy in study.sensitivity_batches([nominal[None]])]
    plain = output_values(simulator.outputs(study.plants(nominal[None]))[1][0], study.outputs)
    assert not np.array_equal(output_values(y, study.outputs), plain)  # the two variants part somewhere
    top = list(scenario.alpha_levels).index(1.0)
    assert np.array_equal(study.envelope.bounds[:, top, :, 0], plain)
    assert np.array_equal(study.envelope.bounds[:, top, :, 1], plain)
    assert study.n_simulations == 2  # the sensitivity run and the simulation
