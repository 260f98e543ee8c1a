"""Fuzzy numbers of any shape in a scenario, through the whole analysis.

A short analysis (0.2 s of trajectory, 2 DE generations) with a trapezoidal, a
piecewise-linear and a dispersion-given triangular number: its boxes are the
numbers' alpha-cuts, its bounds are nested, contain the nominal run (the
robot's values, which are not every number's core midpoint) and every random
sample of the boxes.
"""

import dataclasses
import json

import numpy as np
import pytest

import uncertainty
from uncertainty.model.fuzzy import FuzzyNumber, alpha_cut_box
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.search.envelope import output_values
from uncertainty.simulation.simulate import Simulator

ALPHA_LEVELS = (0.0, 0.5, 1.0)


@pytest.fixture(scope="module")
def scenario():
    base = preset("paper")
    mass = base.robot[INDEX["m2_1"]]
    numbers = {
        # the robot's mass is in the core, left of its midpoint
        "m2_1": FuzzyNumber.trapezoidal(0.9 * mass, 0.97 * mass, 1.05 * mass, 1.2 * mass),
        # skewed, with a kink at membership 0.6 on the left and 0.3 on the right; core = the robot's 100
        "v1": FuzzyNumber.piecewise_linear([90.0, 95.0, 100.0, 104.0, 112.0], [0.0, 0.6, 1.0, 0.3, 0.0]),
    }
    return dataclasses.replace(
        base, alpha_levels=ALPHA_LEVELS, dispersion={"d1": 5.0}, fuzzy_parameters=numbers,
        simulation=dataclasses.replace(base.simulation, duration=0.2),
        analysis=dataclasses.replace(base.analysis, generations=2))


@pytest.fixture(scope="module")
def result(scenario):
    return uncertainty.analyze(scenario, progress=False, polish_budget=2)


def test_boxes_are_the_numbers_alpha_cuts(result, scenario):
    assert result.uncertain == ("m2_1", "v1", "d1")
    numbers = [scenario.fuzzy_parameters["m2_1"], scenario.fuzzy_parameters["v1"],
               FuzzyNumber.from_dispersion(50.0, 5.0)]
    for k, level in enumerate(ALPHA_LEVELS):
        np.testing.assert_array_equal(result.boxes[k], alpha_cut_box(numbers, level))
    # the piecewise-linear cut at 0.5, by hand: 90 + 5 * 0.5 / 0.6 and 100 + 4 * (1 - 0.5) / (1 - 0.3)
    np.testing.assert_allclose(result.boxes[1][1], [90.0 + 5.0 * 0.5 / 0.6, 100.0 + 4.0 * 0.5 / 0.7], rtol=1e-15)


def test_bounds_are_nested_and_contain_the_nominal_run(result, scenario):
    lower, upper = result.bounds[..., 0], result.bounds[..., 1]
    assert np.all(np.isfinite(result.bounds))
    assert np.all(lower[:, 0] <= lower[:, 1]) and np.all(lower[:, 1] <= lower[:, 2])
    assert np.all(upper[:, 2] <= upper[:, 1]) and np.all(upper[:, 1] <= upper[:, 0])
    # The nominal run is the robot's (the controller's model), not the numbers' core midpoints.
    run = Simulator.from_scenario(scenario, substeps=result.substeps).run()  # the analysis' RK4 schedule
    expected = output_values(np.column_stack([run.e, run.xy, run.tau]), result.outputs)
    np.testing.assert_array_equal(result.nominal, expected)
    for k in range(len(ALPHA_LEVELS)):
        assert np.all(lower[:, k] <= expected) and np.all(expected <= upper[:, k])


@pytest.mark.parametrize("level", [0, 1])
def test_no_random_point_of_a_box_falls_outside(result, scenario, level):
    rng = np.random.default_rng(24680 + level)  # not the analysis seed
    box = result.boxes[level]
    points = box[:, 0] + rng.random((256, len(box))) * (box[:, 1] - box[:, 0])
    plants = np.tile(scenario.robot, (len(points), 1))
    plants[:, [INDEX[name] for name in result.uncertain]] = points
    _, raw = Simulator.from_scenario(scenario, substeps=result.substeps).outputs(plants)
    values = output_values(raw, result.outputs)
    assert np.max(result.bounds[:, level, :, 0][None] - values) <= 1e-9
    assert np.max(values - result.bounds[:, level, :, 1][None]) <= 1e-9


def test_bounds_are_attained_inside_their_boxes(result):
    for k, box in enumerate(result.boxes):
        arguments = result.arguments[:, k]
        assert np.all(arguments >= box[:, 0]) and np.all(arguments <= box[:, 1])


def test_meta_records_every_number(result, tmp_path):
    result.save(tmp_path)
    fuzzy = json.loads((tmp_path / "meta.json").read_text())["settings"]["fuzzy"]
    assert fuzzy["dispersion"] == {"d1": 5.0}
    assert fuzzy["numbers"]["m2_1"]["shape"] == "trapezoidal"
    assert fuzzy["numbers"]["v1"] == {"shape": "piecewise_linear", "points": [90.0, 95.0, 100.0, 104.0, 112.0],
                                      "memberships": [0.0, 0.6, 1.0, 0.3, 0.0]}
    assert fuzzy["numbers"]["d1"] == {"shape": "triangular", "points": [47.5, 50.0, 52.5],
                                      "memberships": [0.0, 1.0, 0.0]}
    assert sorted(fuzzy["parameters"]) == ["m2_1", "v1"]
