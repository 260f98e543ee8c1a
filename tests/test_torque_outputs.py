"""Torque envelopes: ``tau1``, ``tau2`` (N m) as outputs of an analysis, on a short paper preset."""

import json

import numpy as np
import pytest

import uncertainty
from uncertainty.cli import main as cli_main
from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.inputs import ScenarioError
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario_file import from_dict
from uncertainty.search.analysis import fuzzy_parameters
from uncertainty.search.envelope import output_values
from uncertainty.search.polish import BoundPolisher
from uncertainty.search.seeds import corners
from uncertainty.simulation.simulate import Simulator

OUTPUTS = ["e_sum", "tau1", "tau2"]
SETTINGS = {"preset": "paper", "trajectory": {"duration": 0.4}, "analysis": {"outputs": OUTPUTS}}


@pytest.fixture(scope="module")
def scenario():
    return from_dict(SETTINGS)


@pytest.fixture(scope="module")
def result(scenario):
    return uncertainty.analyze(scenario, progress=False)


def plants_of(scenario, points):
    plants = np.tile(scenario.robot, (len(points), 1))
    plants[:, [INDEX[name] for name in scenario.uncertain]] = points
    return plants


def test_the_torques_are_outputs_an_analysis_accepts_and_the_default_leaves_out():
    assert "tau1" not in from_dict({"preset": "paper"}).analysis.outputs
    assert from_dict(SETTINGS).analysis.outputs == tuple(OUTPUTS)
    with pytest.raises(ScenarioError, match=r"analysis.outputs: unknown output 'tau3'.*tau1, tau2"):
        from_dict({"preset": "paper", "analysis": {"outputs": ["tau3"]}})


def test_alpha_one_is_the_nominal_run_s_torque(result, scenario):
    run = Simulator.from_scenario(scenario, substeps=result.substeps).run(np.asarray(scenario.robot))
    for name, column in (("tau1", 0), ("tau2", 1)):
        bounds = result.bound(name, 1.0)
        np.testing.assert_array_equal(bounds[:, 0], bounds[:, 1])
        np.testing.assert_allclose(bounds[:, 0], run.tau[:, column], rtol=0, atol=1e-12)


def test_torque_bounds_are_attained_by_their_arguments(result, scenario):
    simulator = Simulator.from_scenario(scenario, substeps=result.substeps)
    rng = np.random.default_rng(4)
    for name in ("tau1", "tau2"):
        o = result.outputs.index(name)
        for _ in range(6):
            a, k, side = rng.integers(len(result.alpha_levels) - 1), rng.integers(len(result.t)), rng.integers(2)
            raw = simulator.outputs(plants_of(scenario, result.arguments[o, a, k, side][None]))[1]
            assert output_values(raw, result.outputs)[0, o, k] == result.bounds[o, a, k, side]


def test_no_corner_or_random_point_lies_outside_the_torque_bounds(result, scenario):
    box = result.boxes[0]
    rng = np.random.default_rng(11)
    points = np.vstack([corners(box), box[:, 0] + rng.random((300, len(box))) * (box[:, 1] - box[:, 0])])
    simulator = Simulator.from_scenario(scenario, substeps=result.substeps)
    values = output_values(simulator.outputs(plants_of(scenario, points))[1], result.outputs)
    for name in ("tau1", "tau2"):
        o = result.outputs.index(name)
        bounds = result.bound(name, 0.0)
        peak = np.max(bounds[:, 1] - bounds[:, 0])
        assert peak > 1.0  # N m: the friction's +-5 % moves the torque
        assert np.all(values[:, o] <= bounds[:, 1] + 1e-12 * peak)
        assert np.all(values[:, o] >= bounds[:, 0] - 1e-12 * peak)


def test_the_reversal_stage_runs_only_for_a_law_whose_torque_switches_with_the_measured_velocity(result):
    assert result.counts["reversal_polishes"] >= 0 and "ridge_seeds" in result.counts
    for controller in ({"kind": "feedforward"}, {"friction_compensation": False}):
        short = from_dict({**SETTINGS, "trajectory": {"duration": 0.1}, "controller": controller,
                           "fuzzy": {"alpha_levels": [0.0, 1.0]}})
        counts = uncertainty.analyze(short, progress=False).counts
        assert "reversals" not in counts["stage_seconds"] and "reversal_polishes" not in counts, controller


def test_the_polish_of_a_torque_bound_needs_a_polisher_built_for_it(scenario):
    simulator = Simulator.from_scenario(from_dict({**SETTINGS, "trajectory": {"duration": 0.1},
                                                   "integration": {"substeps": 1}}))
    indices = [INDEX[name] for name in scenario.uncertain]
    box = alpha_cut_box(fuzzy_parameters(scenario), 0.0)
    centre = box.mean(axis=1)
    without = BoundPolisher(simulator, scenario.robot, indices)
    with pytest.raises(ValueError, match="output 'tau1': this polisher was built without the torques"):
        without.polish("tau1", 1, 50, box, centre, np.zeros(2))
    polisher = BoundPolisher(simulator, scenario.robot, indices, outputs=("tau1",))
    start = simulator.outputs(plants_of(scenario, centre[None]))[1][0, 50, 4]
    x, status = polisher.polish("tau1", 1, 50, box, centre, np.zeros(2), scale=1.0, start_value=start)
    assert status != "stalled"
    value = simulator.outputs(plants_of(scenario, x[None]))[1][0, 50, 4]
    assert value > start
    values = simulator.outputs(plants_of(scenario, corners(box)))[1][:, 50, 4]
    assert value >= values.max() - 1e-9 * np.ptp(values)


#: The instant of the short preset at which joint 2 reverses in part of the box.
REVERSAL_INSTANT = 170


def _reversal_grid(scenario):
    """(simulator, indices, alpha = 0 box, ``REVERSAL_INSTANT``, the box's 5^n grid (5^n, n)) of the short preset."""
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    box = alpha_cut_box(fuzzy_parameters(scenario), 0.0)
    axes = [np.linspace(lower, upper, 5) for lower, upper in box]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(indices))
    return simulator, indices, box, REVERSAL_INSTANT, grid


@pytest.mark.parametrize("direction", [1, -1])
def test_the_polish_on_one_side_of_a_reversal_stays_on_it(scenario, direction):
    """At an instant where joint 2 reverses in part of the box (0.17 s of the short preset: its velocity has both
    signs on a 5^n grid of the box), max (min) tau2 among the plants with theta_a2' >= 0 (<= 0): from the grid's
    best plant on that side the polish ends on it no lower (higher); from the grid's best plant on the other side,
    where tau2 is lower by the compensation's jump, it ends on that side too."""
    simulator, indices, box, k, grid = _reversal_grid(scenario)
    states, raw = simulator.outputs(plants_of(scenario, grid))
    v, tau = direction * states[:, k, 3], direction * raw[:, k, 5]
    assert np.any(v > 0) and np.any(v < 0)  # the reversal is inside the box
    on_side, other_side = np.where(v >= 0, tau, -np.inf), np.where(v < 0, tau, -np.inf)
    polisher = BoundPolisher(simulator, scenario.robot, indices, outputs=("tau2",))
    spread = np.ptp(tau)
    for start, at_least in ((grid[np.argmax(on_side)], on_side.max()), (grid[np.argmax(other_side)], -np.inf)):
        x, _ = polisher.polish_on_side("tau2", direction, k, box, start, spread, 0.01)
        assert np.all((x >= box[:, 0]) & (x <= box[:, 1]))
        state, out = simulator.outputs(plants_of(scenario, x[None]))
        assert direction * state[0, k, 3] >= -1e-9
        assert direction * out[0, k, 5] >= at_least - 1e-9 * spread


@pytest.mark.parametrize("direction", [1, -1])
def test_the_velocity_maximisation_climbs_from_the_grid_s_furthest_plant_and_keeps_a_held_variable(scenario, direction):
    """At the reversal of joint 2 at 0.17 s of the short preset: maximise_velocity from the 5^n grid's plant
    furthest on the side (largest direction * theta_a2') ends in the box no lower; with a variable held, that
    variable keeps the start's value exactly and the velocity is no lower than the start's."""
    simulator, indices, box, k, grid = _reversal_grid(scenario)
    v = direction * simulator.outputs(plants_of(scenario, grid))[0][:, k, 3]
    polisher = BoundPolisher(simulator, scenario.robot, indices, outputs=("tau2",))
    start = grid[np.argmax(v)]
    for held in (None, 0, 2):
        x = polisher.maximise_velocity("tau2", direction, k, box, start, 0.01, held=held)
        assert np.all((x >= box[:, 0]) & (x <= box[:, 1]))
        if held is not None:
            assert x[held] == start[held]
        reached = direction * simulator.outputs(plants_of(scenario, x[None]))[0][0, k, 3]
        assert reached >= v.max() - 1e-9 * np.ptp(v)


def test_the_velocity_sensitivities_are_the_simulated_velocity_s_differences(scenario):
    """d theta_a2' / d u at 0.17 s of the short preset, u each variable's position across the box, against
    central differences of the simulator (step 1e-5 of the box) at the box's centre: to 1e-5 of the largest."""
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    box = alpha_cut_box(fuzzy_parameters(scenario), 0.0)
    k, h = 170, 1e-5
    centre, width = box.mean(axis=1), box[:, 1] - box[:, 0]
    steps = np.diag(h * width)
    velocities = simulator.outputs(plants_of(scenario, np.concatenate([centre + steps, centre - steps])))[0][:, k, 3]
    differences = (velocities[:len(indices)] - velocities[len(indices):]) / (2 * h)
    polisher = BoundPolisher(simulator, scenario.robot, indices, outputs=("tau2",))
    sensitivities = polisher.velocity_sensitivities("tau2", k, box, centre)
    assert np.abs(differences).max() > 0
    np.testing.assert_allclose(sensitivities, differences, rtol=0, atol=1e-5 * np.abs(differences).max())


def test_the_polish_on_one_side_of_a_reversal_is_for_a_torque_of_a_polisher_built_for_it(scenario):
    simulator = Simulator.from_scenario(from_dict({**SETTINGS, "trajectory": {"duration": 0.1}}))
    indices = [INDEX[name] for name in scenario.uncertain]
    box = alpha_cut_box(fuzzy_parameters(scenario), 0.0)
    centre = box.mean(axis=1)
    with pytest.raises(ValueError, match="output 'tau1': a polish on one side of a reversal needs a torque"):
        BoundPolisher(simulator, scenario.robot, indices).polish_on_side("tau1", 1, 50, box, centre, 1.0, 0.01)
    with pytest.raises(ValueError, match="output 'e1': a polish on one side of a reversal needs a torque"):
        BoundPolisher(simulator, scenario.robot, indices, outputs=("tau1",)).polish_on_side("e1", 1, 50, box, centre,
                                                                                           1.0, 0.01)
    with pytest.raises(ValueError, match="output 'e2': a polish on one side of a reversal needs a torque"):
        BoundPolisher(simulator, scenario.robot, indices, outputs=("tau1",)).maximise_velocity("e2", 1, 50, box,
                                                                                              centre, 0.01)
    with pytest.raises(ValueError, match="output 'tau2': a polish on one side of a reversal needs a torque"):
        BoundPolisher(simulator, scenario.robot, indices).velocity_sensitivities("tau2", 50, box, centre)


def test_the_cli_writes_the_torque_figure_and_bounds(tmp_path):
    scenario_file = tmp_path / "torques.toml"
    scenario_file.write_text('preset = "paper"\n[trajectory]\nduration = 0.2\n'
                             '[analysis]\noutputs = ["e1", "e2", "tau1", "tau2"]\n')
    out = tmp_path / "out"
    assert cli_main(["analyze", str(scenario_file), "--out", str(out), "--no-progress"]) == 0
    assert (out / "fig9b_torques.png").stat().st_size > 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["outputs"] == ["e1", "e2", "tau1", "tau2"] and meta["peak_envelope"]["tau1"]["0.0"] > 0
    header = (out / "envelope.csv").read_text().splitlines()
    assert any(line.startswith("tau2,0,") for line in header)
