"""IPOPT polish of single bounds on the paper preset, against the box's corners."""

import ctypes

import casadi as ca
import numpy as np
import pytest

from generated import fivebar
from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.model.scenario_file import from_dict
from uncertainty.search.analysis import fuzzy_parameters
from uncertainty.search.polish import (
    POLISH_FLAGS,
    STALL_ITERATIONS,
    TORQUE_LIBRARY_ROWS,
    VELOCITY_ROWS,
    VELOCITY_STATES,
    BoundPolisher,
    selected_outputs,
)
from uncertainty.search.seeds import corners
from uncertainty.simulation.compiled import CFLAGS, build_library, compile_function
from uncertainty.simulation.simulate import Simulator

#: An instant far from the velocity reversals, where the response is close to
#: affine in the friction parameters, so that its extremes sit on corners.
INSTANT = 100


@pytest.fixture(scope="module")
def setting():
    scenario = preset("paper")
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    box = alpha_cut_box(fuzzy_parameters(scenario), 0.0)
    return scenario, simulator, indices, box, BoundPolisher(simulator, scenario.robot, indices)


def simulate(scenario, simulator, indices, points):
    plants = np.tile(scenario.robot, (len(points), 1))
    plants[:, indices] = points
    return simulator.outputs(plants)[1]


def test_polish_from_the_centre_reaches_the_best_corner(setting):
    scenario, simulator, indices, box, polisher = setting
    corner_points = corners(box)
    e1 = simulate(scenario, simulator, indices, corner_points)[:, INSTANT, 0]
    centre = box.mean(axis=1)
    for direction, best in ((1, np.argmax(e1)), (-1, np.argmin(e1))):
        x, status = polisher.polish("e1", direction, INSTANT, box, centre, np.zeros(2), scale=5e-3)
        assert status in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded")
        assert np.all(x >= box[:, 0]) and np.all(x <= box[:, 1])
        value = simulate(scenario, simulator, indices, x[None])[0, INSTANT, 0]
        assert direction * value >= direction * e1[best] - 1e-9 * np.ptp(e1)
        np.testing.assert_allclose(x, corner_points[best], atol=1e-6 * 10)


def test_polish_of_an_e_sum_minimum_finds_zero_error(setting):
    scenario, simulator, indices, box, polisher = setting
    centre = box.mean(axis=1)
    e_centre = simulate(scenario, simulator, indices, centre[None])[0, INSTANT, 0:2]
    x, _ = polisher.polish("e_sum", -1, INSTANT, box, centre, e_centre, scale=5e-3)
    e = simulate(scenario, simulator, indices, x[None])[0, INSTANT, 0:2]
    assert np.abs(e).sum() < 1e-3 * np.abs(e_centre).sum()


def _short_preset_polish_outputs():
    """The polish's roll-out of 0.3 s of the paper preset (``selected_outputs``), and ``draws(rng, n)``: n argument
    tuples (x in the alpha = 0 box, a random selection, a random instant's reference and horizon, one step per
    interval), drawn lazily from ``rng`` in that order."""
    scenario = from_dict({"preset": "paper", "trajectory": {"duration": 0.3}})
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    function = selected_outputs(simulator, scenario.robot, indices)
    box = alpha_cut_box(fuzzy_parameters(scenario), 0.0)

    def draws(rng, n):
        for _ in range(n):
            x = box[:, 0] + rng.random(len(indices)) * (box[:, 1] - box[:, 0])
            selection = rng.normal(size=function.size_in(1))
            k = int(rng.integers(1, scenario.simulation.n_steps + 1))
            yield x, selection, simulator.reference[:, 2 * k], float(k)

    return function, draws


def test_the_polish_library_computes_the_bits_of_the_default_build(tmp_path, monkeypatch):
    """Its cheaper compiler options (POLISH_FLAGS) change the machine code, not one bit of the objective or the
    gradient that IPOPT follows (no fast math, no contraction: the same operations in the same order)."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    function, draws = _short_preset_polish_outputs()
    assert POLISH_FLAGS != CFLAGS
    builds = [compile_function(function, with_jacobian=True, flags=flags) for flags in (POLISH_FLAGS, CFLAGS)]
    assert all(isinstance(build, ca.Function) and build.is_a("External") for build in builds)  # compiled, not the VM
    rng = np.random.default_rng(5)
    for arguments in draws(rng, 4):
        values = [np.asarray(build(*arguments)) for build in builds]
        jacobians = [np.asarray(build.jacobian()(*arguments, value)[0]) for build, value in zip(builds, values)]
        assert np.isfinite(values[0]).all() and np.abs(jacobians[0]).max() > 0
        np.testing.assert_array_equal(values[0].view(np.uint64), values[1].view(np.uint64))
        np.testing.assert_array_equal(jacobians[0].view(np.uint64), jacobians[1].view(np.uint64))


def test_the_polish_library_s_reverse_sweep_is_its_jacobian_s_transpose(tmp_path, monkeypatch):
    """IPOPT's gradients come from the library's one reverse sweep (adj1_), not its whole Jacobian (jac_): the
    sweep's product with a seed must be the Jacobian's, to rounding (the two take different orders)."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    function, draws = _short_preset_polish_outputs()
    build = compile_function(function, with_jacobian=True, flags=POLISH_FLAGS)
    library = ctypes.CDLL(str(build_library(function, with_jacobian=True, flags=POLISH_FLAGS)))
    assert build.is_a("External") and hasattr(library, f"adj1_{function.name()}")
    rng = np.random.default_rng(9)
    for arguments in draws(rng, 4):
        value = np.asarray(build(*arguments))
        seed = rng.normal(size=value.shape)
        jacobian = np.asarray(build.jacobian()(*arguments, value)[0])[:, :function.numel_in(0)]  # d value / d x
        swept = np.asarray(build.reverse(1)(*arguments, value, seed)[0]).ravel()
        expected = seed.ravel(order="F") @ jacobian
        assert np.abs(expected).max() > 0
        np.testing.assert_allclose(swept, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())


def test_a_polish_that_cannot_beat_its_start_stops_after_the_stall_iterations(setting):
    """IPOPT's interior start leaves an incumbent on the box's bounds; a run that has not beaten it after
    ``STALL_ITERATIONS`` iterates stops and offers no point, one that has converges as before."""
    scenario, simulator, indices, box, polisher = setting
    corner_points = corners(box)
    e1 = simulate(scenario, simulator, indices, corner_points)[:, INSTANT, 0]
    centre = box.mean(axis=1)
    unbeatable = e1.max() + np.ptp(e1)  # above every value in the box (its extremes are corners here)
    x, status = polisher.polish("e1", 1, INSTANT, box, centre, np.zeros(2), scale=5e-3, start_value=unbeatable)
    assert (x, status) == (None, "stalled")
    assert polisher._linear.stats()["iter_count"] == STALL_ITERATIONS - 1  # the callback sees iterate 0 too
    e_centre = simulate(scenario, simulator, indices, centre[None])[0, INSTANT, 0]
    x, status = polisher.polish("e1", 1, INSTANT, box, centre, np.zeros(2), scale=5e-3, start_value=e_centre)
    assert status != "stalled"
    np.testing.assert_allclose(x, corner_points[np.argmax(e1)], atol=1e-5)
    x, status = polisher.polish("e_sum", -1, INSTANT, box, centre, np.ones(2), scale=5e-3, start_value=-1.0)
    assert (x, status) == (None, "stalled")  # a minimum of e_sum below zero is out of reach


@pytest.mark.parametrize("kind", ["computed_torque", "feedforward"])
def test_the_horizon_roll_out_is_the_roll_out_s_state_at_its_horizon(kind):
    """The polish's roll-out takes only the steps up to the polished instant: bit for bit those of ``rk4_rollout``."""
    scenario = from_dict({"preset": "paper", "trajectory": {"duration": 0.05}, "controller": {"kind": kind}})
    schedule = np.resize(np.array([1, 2, 3], dtype=np.int64), scenario.simulation.n_steps)
    simulator = Simulator.from_scenario(scenario, substeps=schedule)
    plant = np.asarray(scenario.robot, dtype=float) * 1.01
    variant = fivebar.variant_name(simulator.law)
    arguments = (simulator.initial_state, simulator.reference, plant, simulator.model_parameters,
                 simulator.control_vector, scenario.simulation.dt)
    states, _ = (np.asarray(a) for a in fivebar.rk4_rollout(scenario.simulation.n_steps, variant,
                                                             schedule)(*arguments))
    steps_to = np.concatenate([[0], np.cumsum(schedule)])
    held = fivebar.horizon_rollout(scenario.simulation.n_steps, variant, schedule)
    for k in (0, 1, 17, scenario.simulation.n_steps):
        np.testing.assert_array_equal(np.asarray(held(*arguments, float(steps_to[k]))).ravel(), states[:, k])


def test_the_polished_objective_is_the_output_of_the_roll_out_at_the_instant():
    """selection^T y_k from the held roll-out equals the same weights on ``Simulator.outputs`` at instant k; in the
    torques' library the last two rows are the active joints' velocities, the states theta_a1', theta_a2' there."""
    scenario = from_dict({"preset": "paper", "trajectory": {"duration": 0.05}, "controller": {"kind": "feedforward"}})
    schedule = np.resize(np.array([1, 2, 3], dtype=np.int64), scenario.simulation.n_steps)
    simulator = Simulator.from_scenario(scenario, substeps=schedule)
    indices = [INDEX[name] for name in scenario.uncertain]
    function = selected_outputs(simulator, scenario.robot, indices, TORQUE_LIBRARY_ROWS)
    plant = np.asarray(scenario.robot, dtype=float)
    plant[indices] *= 1.03
    states, outputs = simulator.outputs(plant[None])
    columns = np.concatenate([[0], 2 * np.cumsum(schedule)])
    steps_to = np.concatenate([[0], np.cumsum(schedule)])
    weights = np.random.default_rng(3).normal(size=(TORQUE_LIBRARY_ROWS, 2))
    for k in (0, 5, 31, scenario.simulation.n_steps):
        value = np.asarray(function(plant[indices], weights, simulator.reference[:, columns[k]], float(steps_to[k])))
        rows = np.concatenate([outputs[0, k], states[0, k, VELOCITY_STATES]])
        np.testing.assert_allclose(value.ravel(), weights.T @ rows, rtol=1e-12, atol=1e-12)
    assert [VELOCITY_ROWS[name] for name in ("tau1", "tau2")] == [6, 7]
    with pytest.raises(ValueError, match="n_rows"):
        selected_outputs(simulator, scenario.robot, indices, 6)
