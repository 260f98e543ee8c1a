"""The fuzzy analysis: nesting, the nominal level, soundness, files and figures.

A shortened global search (10 DE generations) keeps this module fast; the
exactness of the full preset against an independent search is in
``test_exactness.py`` (slow).
"""

import dataclasses
import json

import numpy as np
import pytest

import uncertainty
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.report.result import FuzzyResult
from uncertainty.search.envelope import output_values
from uncertainty.simulation.simulate import Simulator


@pytest.fixture(scope="module")
def scenario():
    base = preset("paper")
    return dataclasses.replace(base, analysis=dataclasses.replace(base.analysis, generations=10))


@pytest.fixture(scope="module")
def result(scenario):
    return uncertainty.analyze(scenario, progress=False, polish_budget=3)


def test_bounds_are_nested_across_alpha_levels(result):
    assert result.alpha_levels == (0.0, 0.5, 1.0)
    lower, upper = result.bounds[..., 0], result.bounds[..., 1]
    assert np.all(lower[:, 0] <= lower[:, 1]) and np.all(lower[:, 1] <= lower[:, 2])
    assert np.all(upper[:, 2] <= upper[:, 1]) and np.all(upper[:, 1] <= upper[:, 0])
    assert np.all(lower <= upper)


def test_alpha_one_is_the_crisp_nominal_simulation(result, scenario):
    nominal = Simulator.from_scenario(scenario, substeps=result.substeps).run()  # the analysis' RK4 schedule
    raw = np.column_stack([nominal.e, nominal.xy, nominal.tau])
    expected = output_values(raw, result.outputs)
    np.testing.assert_allclose(result.bounds[:, 2, :, 0], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.bounds[:, 2, :, 1], expected, rtol=0, atol=1e-12)
    # The alpha = 1 box is the nominal point: its bounds are the nominal run itself, bit for bit.
    np.testing.assert_array_equal(result.bounds[:, 2, :, 0], result.nominal)
    np.testing.assert_array_equal(result.bounds[:, 2, :, 1], result.nominal)


def test_no_random_point_of_the_box_falls_outside(result, scenario):
    rng = np.random.default_rng(987654321)  # not the analysis seed (0)
    box = result.boxes[0]
    points = box[:, 0] + rng.random((512, len(box))) * (box[:, 1] - box[:, 0])
    plants = np.tile(scenario.robot, (512, 1))
    plants[:, [INDEX[name] for name in result.uncertain]] = points
    _, raw = Simulator.from_scenario(scenario, substeps=result.substeps).outputs(plants)
    values = output_values(raw, result.outputs)
    lower, upper = result.bounds[:, 0, :, 0], result.bounds[:, 0, :, 1]
    assert np.max(lower[None] - values) <= 1e-9
    assert np.max(values - upper[None]) <= 1e-9


def test_bounds_are_attained_by_their_arguments(result, scenario):
    rng = np.random.default_rng(3)
    simulator = Simulator.from_scenario(scenario, substeps=result.substeps)
    for _ in range(5):
        o, a, k, side = rng.integers(len(result.outputs)), rng.integers(2), rng.integers(2001), rng.integers(2)
        plant = scenario.robot.copy()
        plant[[INDEX[name] for name in result.uncertain]] = result.arguments[o, a, k, side]
        _, raw = simulator.outputs(plant[None])
        value = output_values(raw, result.outputs)[0, o, k]
        assert value == pytest.approx(result.bounds[o, a, k, side], abs=1e-15)


def test_every_bound_is_counted(result):
    counts = result.counts
    assert counts["bounds"] == 5 * 2 * 2 * 2001
    assert counts["certified"] + counts["uncertified_left"] == counts["bounds"]
    assert 0 <= counts["improved_by_polish"] <= counts["polished"] <= 3
    assert result.n_simulations > 10 * 40 * 2


def test_save_load_and_csv(result, tmp_path):
    result.save(tmp_path)
    loaded = FuzzyResult.load(tmp_path)
    np.testing.assert_array_equal(loaded.bounds, result.bounds)
    np.testing.assert_array_equal(loaded.arguments, result.arguments)
    assert loaded.counts == result.counts and loaded.seed == result.seed
    table = np.genfromtxt(tmp_path / "envelope.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert table.dtype.names == ("output", "alpha", "t", "lower", "upper")
    assert len(table) == 5 * 3 * 2001
    rows = table[(table["output"] == "e_sum") & (table["alpha"] == 0.5)]
    np.testing.assert_array_equal(rows["upper"], result.bound("e_sum", 0.5)[:, 1])
    meta = json.loads((tmp_path / "meta.json").read_text())
    for key in ("wall_s", "n_simulations", "settings", "versions", "seed"):
        assert key in meta


def test_plots_take_axes_and_return_figures(result):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    assert result.plot_workspace(ax=ax) is fig
    fig2, axes = plt.subplots(1, 3)
    assert result.plot_end_effector(axes=axes) is fig2
    assert axes[1].get_ylabel() == "$x_P - x_{ref}$ (mm)"
    figure = result.plot_joint_error()
    assert len(figure.axes) == 2 and figure.axes[0].get_ylabel().endswith("(mrad)")
    plt.close("all")


def test_same_seed_same_numbers(scenario):
    short = dataclasses.replace(scenario, analysis=dataclasses.replace(scenario.analysis, generations=2, seed=7,
                                                                       polish=False))
    first = uncertainty.analyze(short, progress=False, polish_budget=0)
    second = uncertainty.analyze(short, progress=False, polish_budget=0)
    np.testing.assert_array_equal(first.bounds, second.bounds)
    assert first.n_simulations == second.n_simulations


def test_a_crisp_level_alone_is_the_nominal_run():
    base = preset("paper")
    crisp = dataclasses.replace(base, alpha_levels=(1.0,))
    result = uncertainty.analyze(crisp, progress=False)
    nominal = Simulator.from_scenario(crisp).run()
    expected = output_values(np.column_stack([nominal.e, nominal.xy, nominal.tau]), result.outputs)
    assert result.bounds.shape == (len(result.outputs), 1, len(result.t), 2)
    np.testing.assert_array_equal(result.bounds[:, 0, :, 0], expected)
    np.testing.assert_array_equal(result.bounds[:, 0, :, 1], expected)
    assert result.counts["bounds"] == 0
