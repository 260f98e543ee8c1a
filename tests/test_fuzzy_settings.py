"""The ``[fuzzy.parameters]`` table: fuzzy numbers of any shape in a scenario file."""

import json

import numpy as np
import pytest

from uncertainty.cli import parser as cli
from uncertainty.model import scenario as scenarios
from uncertainty.model import scenario_file
from uncertainty.model.fuzzy import FuzzyNumber
from uncertainty.model.parameters import INDEX

SHAPES = """
[fuzzy.parameters]
m2_1 = { triangular = [0.9, 1.0, 1.2] }
m2_2 = { trapezoidal = [0.95, 0.98, 1.02, 1.1] }
l2_1 = { points = [0.243, 0.2435, 0.244, 0.245], memberships = [0, 0.5, 1, 0] }
"""


def test_every_shape_is_read_as_the_fuzzy_number_it_names(tmp_path):
    path = tmp_path / "shapes.toml"
    path.write_text(SHAPES)
    scenario = scenario_file.load(path)
    assert scenario.fuzzy_parameters == {
        "m2_1": FuzzyNumber.triangular(0.9, 1.0, 1.2),
        "m2_2": FuzzyNumber.trapezoidal(0.95, 0.98, 1.02, 1.1),
        "l2_1": FuzzyNumber([0.243, 0.2435, 0.244, 0.245], [0, 0.5, 1, 0]),
    }
    # The model takes each number's nominal (its core's midpoint); the preset's friction stays fuzzy.
    assert scenario.robot[INDEX["m2_1"]] == 1.0 and scenario.robot[INDEX["m2_2"]] == 1.0
    assert scenario.robot[INDEX["l2_1"]] == 0.244
    assert scenario.uncertain == ("l2_1", "m2_1", "m2_2", "v1", "v2", "d1", "d2")
    numbers = scenario.to_dict()["fuzzy"]["numbers"]
    assert numbers["m2_2"] == {"shape": "trapezoidal", "points": [0.95, 0.98, 1.02, 1.1],
                               "memberships": [0.0, 1.0, 1.0, 0.0]}
    assert numbers["l2_1"]["shape"] == "piecewise_linear" and numbers["v1"]["shape"] == "triangular"


def test_a_value_set_in_robot_is_the_model_value_and_must_lie_in_the_support():
    scenario = scenario_file.from_dict({"robot": {"m2_1": 1.1},
                                    "fuzzy": {"parameters": {"m2_1": {"triangular": [0.9, 1.0, 1.2]}}}})
    assert scenario.robot[INDEX["m2_1"]] == 1.1
    with pytest.raises(scenarios.ScenarioError, match=r"^fuzzy.parameters.m2_1: the robot's \(model's\) value 1.3"):
        scenario_file.from_dict({"robot": {"m2_1": 1.3},
                                 "fuzzy": {"parameters": {"m2_1": {"triangular": [0.9, 1, 1.2]}}}})


BAD = [
    ({"m2_1": {"triangular": [1.0, 0.9, 1.2]}}, r"^fuzzy.parameters.m2_1: peak must not be smaller than left"),
    ({"m2_1": {"trapezoidal": [1, 2, 3]}}, r"^fuzzy.parameters.m2_1.trapezoidal: expected 4 numbers"),
    ({"m2_1": {"triangular": [0.9, "1", 1.1]}}, r"^fuzzy.parameters.m2_1.triangular\[1\]: expected a finite number"),
    ({"m2_1": {"points": [1, 2, 3], "memberships": [0, 0.5, 0]}}, r"^fuzzy.parameters.m2_1: .*reach exactly 1"),
    ({"m2_1": {"points": [0.8, 0.9, 1.0, 1.1, 1.2], "memberships": [0, 1, 0.5, 1, 0]}},
     r"^fuzzy.parameters.m2_1: .*(convex|non-increasing)"),
    ({"m2_1": {"points": [1.0, 0.9, 1.1], "memberships": [0, 1, 0]}}, r"^fuzzy.parameters.m2_1: points"),
    ({"m2_1": {"points": [0.9, 1.0, 1.1]}}, r"^fuzzy.parameters.m2_1: points need memberships"),
    ({"m2_1": {"points": [0.9, 1.0, 1.1], "memberships": [0, 1]}},
     r"^fuzzy.parameters.m2_1.memberships: expected 3 numbers"),
    ({"m2_1": {"triangular": [0.9, 1, 1.1], "trapezoidal": [0.9, 1, 1, 1.1]}},
     r"^fuzzy.parameters.m2_1: give exactly one shape"),
    ({"m2_1": {}}, r"^fuzzy.parameters.m2_1: give exactly one shape"),
    ({"m2_1": {"gaussian": [1, 0.1]}}, r"^fuzzy.parameters.m2_1.gaussian: unknown key"),
    ({"m2_1": {"triangular": [0.9, 1, 1.1], "memberships": [0, 1, 0]}},
     r"^fuzzy.parameters.m2_1.memberships: not a key of the triangular shape"),
    ({"m2_1": 5}, r"^fuzzy.parameters.m2_1: expected a table"),
    ({"mass": {"triangular": [1, 2, 3]}}, r"^fuzzy.parameters.mass: unknown key"),
]


@pytest.mark.parametrize("table, message", BAD)
def test_a_bad_fuzzy_number_is_refused_naming_its_key(table, message):
    with pytest.raises(scenarios.ScenarioError, match=message):
        scenario_file.from_dict({"fuzzy": {"parameters": table}})


def test_a_parameter_in_both_tables_names_both_keys():
    with pytest.raises(scenarios.ScenarioError,
                       match=r"^fuzzy.parameters.v1: also given by fuzzy.dispersion.v1"):
        scenario_file.from_dict({"fuzzy": {"parameters": {"v1": {"triangular": [95, 100, 105]}},
                                       "dispersion": {"v1": 5}}})


def test_an_analysis_of_a_file_with_fuzzy_shapes_records_them_in_meta_json(tmp_path, capsys):
    path = tmp_path / "shapes.toml"
    path.write_text("""
[trajectory]
duration = 0.1
[fuzzy]
alpha_levels = [0.0, 0.5, 1.0]
[fuzzy.dispersion]
v1 = 5
[fuzzy.parameters]
d1 = { trapezoidal = [46.0, 49.0, 51.0, 53.0] }
[analysis]
generations = 1
outputs = ["e1", "e_sum"]
polish = false
""")
    out = tmp_path / "out"
    assert cli.main(["analyze", str(path), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    meta = json.loads((out / "meta.json").read_text())
    assert meta["uncertain"] == ["v1", "d1"]
    assert meta["settings"]["fuzzy"]["numbers"]["d1"] == {"shape": "trapezoidal", "points": [46.0, 49.0, 51.0, 53.0],
                                                          "memberships": [0.0, 1.0, 1.0, 0.0]}
    with np.load(out / "arrays.npz") as arrays:
        boxes = arrays["boxes"]
    # The alpha-cut boxes are the numbers' cuts: d1's trapezoid at 0.5 is [47.5, 52].
    np.testing.assert_allclose(boxes[:, 1], [[46.0, 53.0], [47.5, 52.0], [49.0, 51.0]], rtol=0, atol=1e-12)
    assert boxes[1, 0].tolist() == [97.5, 102.5]
