"""The closed loop of the paper: computed torque + PID, friction, RK4 and its batches."""

import itertools

import numpy as np
import pytest

from generated import fivebar
from uncertainty.model.parameters import INDEX, with_values
from uncertainty.model.settings import ControllerSettings, SimulationSettings
from uncertainty.model.trajectory import Circle, TrajectoryError, reference_function
from uncertainty.simulation.simulate import Simulator

#: One RK4 step per output interval: a run is then independent of its batch, bit for bit (with "auto" a
#: batch shares one schedule, chosen on it; tests/test_integration_report.py).
ONE_STEP = SimulationSettings(substeps=1)

FRICTION = ("v1", "v2", "d1", "d2")


@pytest.fixture(scope="module")
def simulator(paper):
    return Simulator(Circle(), paper, settings=ONE_STEP)


def friction_scaled(p, factors):
    return with_values(p, {name: p[INDEX[name]] * f for name, f in zip(FRICTION, factors)})


def test_feedforward_with_exact_model_tracks_exactly(paper):
    """What is left is one 1-ms RK4 step's truncation error."""
    result = Simulator(Circle(), paper, ControllerSettings(acceleration_feedforward=True), settings=ONE_STEP).run()
    assert np.abs(result.e).max() < 1e-9


def test_nominal_and_perturbed_errors_have_the_preset_magnitudes(simulator, paper):
    nominal = np.abs(simulator.run().e).max(axis=0)
    # docs/model.md (independent computation): nominal error below about 1.5e-4 rad, of order 1e-4.
    assert 5e-5 < nominal.max() < 1.6e-4
    perturbed = np.abs(simulator.run(friction_scaled(paper, [1.05] * 4)).e).max(axis=0)
    # docs/model.md: max |e1| about 3.0e-3 rad, max |e2| about 2.9e-3 rad.
    assert perturbed[0] == pytest.approx(3.0e-3, rel=0.03)
    assert perturbed[1] == pytest.approx(2.9e-3, rel=0.03)


def test_rk4_agrees_with_adaptive_cvodes(simulator, paper):
    plant = friction_scaled(paper, [1.05] * 4)
    rk4 = simulator.run(plant)
    reference = reference_function(simulator.trajectory, paper)
    run = fivebar.cvodes_integrator(simulator.times, abstol=1e-12, reltol=1e-10)(lambda t: reference(t)[0])
    states = np.asarray(run(simulator.initial_state, plant, paper, simulator.control_vector)).T
    e_cvodes = rk4.qd - states[:, 0:2]
    assert np.abs(rk4.e - e_cvodes).max() < 1e-7


def test_batch_of_corners_equals_single_runs(simulator, paper):
    corners = np.array([friction_scaled(paper, f) for f in itertools.product([0.95, 1.05], repeat=4)])
    batch = simulator.run_batch(corners)
    assert len(batch) == 16
    for i, plant in enumerate(corners):
        single = simulator.run(plant)
        for name in ("e", "tau", "xy", "qa", "dqa"):
            np.testing.assert_allclose(getattr(batch[i], name), getattr(single, name), rtol=0, atol=1e-14)


def test_a_run_does_not_depend_on_its_batch(simulator, paper):
    rng = np.random.default_rng(1)
    plants = np.array([friction_scaled(paper, rng.uniform(0.95, 1.05, 4)) for _ in range(40)])
    together = simulator.run_batch(plants)
    order = rng.permutation(len(plants))
    shuffled = simulator.run_batch(plants[order[:7]])
    for j, i in enumerate(order[:7]):
        np.testing.assert_array_equal(shuffled.e[j], together.e[i])
    serial = Simulator(Circle(), paper, settings=ONE_STEP, n_threads=1).run_batch(plants[:5])
    np.testing.assert_array_equal(serial.e, together.e[:5])


def test_reference_is_on_the_circle_with_exact_derivatives(simulator, paper):
    t = simulator.times
    r = simulator.reference_outputs
    xy = np.asarray(fivebar.forward_kinematics.map(len(t))(r[0:2], paper)[1]).T
    angle = 2 * np.pi * t / 2.0
    np.testing.assert_allclose(xy, np.column_stack([0.05 * np.cos(angle), 0.1 + 0.05 * np.sin(angle)]),
                               atol=1e-12)
    function = reference_function(Circle(), paper)
    h = 1e-5
    for time in (0.1, 0.84, 1.5):
        central = (np.asarray(function(time + h)[0]) - np.asarray(function(time - h)[0])).ravel() / (2 * h)
        value = np.asarray(function(time)[0]).ravel()
        np.testing.assert_allclose(value[2:4], central[0:2], atol=1e-8)
        np.testing.assert_allclose(value[4:6], central[2:4], atol=1e-6)


def test_plant_geometry_sets_the_end_effector(simulator, paper):
    plant = with_values(paper, {"l2_1": 0.246})
    result = simulator.run(plant)
    qp, xy = fivebar.forward_kinematics(result.qa[100], plant)
    np.testing.assert_allclose(result.xy[100], np.asarray(xy).ravel(), atol=1e-15)


def test_exact_coulomb_sign_runs(paper):
    result = Simulator(Circle(), paper, settings=SimulationSettings(coulomb_smoothing=0.0, substeps=1)).run()
    assert np.all(np.isfinite(result.e))


def test_unreachable_circle_is_refused_with_time_and_point(paper):
    with pytest.raises(TrajectoryError, match=r"unreachable point at t = 0 s, P = \(0\.4, 0\.1\) m"):
        Simulator(Circle(radius=0.4), paper)


def test_circle_into_singularity_is_refused(paper):
    with pytest.raises(TrajectoryError, match=r"(singularity|assembly mode).* at t = [0-9.e-]+ s, P = \("):
        Simulator(Circle(centre=(0.0, 0.25), radius=0.1), paper)


@pytest.mark.parametrize("settings, message", [
    ({"dt": -1e-3}, "dt must be a positive"),
    ({"duration": 2.0005}, "not a whole multiple of dt"),
    ({"coulomb_smoothing": -1.0}, "coulomb_smoothing must be >= 0"),
])
def test_bad_simulation_settings(settings, message):
    with pytest.raises(ValueError, match=message):
        SimulationSettings(**settings)


def test_unknown_plant_parameter_is_named(paper):
    with pytest.raises(KeyError, match="unknown plant parameter 'mass'"):
        with_values(paper, {"mass": 1.0}, "plant parameter")


def test_generated_casadi_map_equals_single_runs(simulator, paper):
    # The generated batch (CasADi map over threads) of a short roll-out, run in CasADi's VM.
    n_steps = 40
    rollout = fivebar.rk4_rollout(n_steps, "friction")
    batch = fivebar.batched_rollout(rollout, 3, "thread", 2)
    plants = np.array([friction_scaled(paper, f) for f in ([0.95] * 4, [1.05] * 4, [1.0, 0.97, 1.02, 1.04])])
    r = simulator.reference[:, : 2 * n_steps + 1]
    x0 = simulator.initial_state
    _, y_batch = batch(x0, r, plants.T, paper, simulator.control_vector, simulator.settings.dt)
    y_batch = np.asarray(y_batch)
    for i, plant in enumerate(plants):
        _, y = rollout(x0, r, plant, paper, simulator.control_vector, simulator.settings.dt)
        np.testing.assert_allclose(y_batch[:, i * (n_steps + 1):(i + 1) * (n_steps + 1)], np.asarray(y),
                                   rtol=0, atol=1e-14)
        # and the general roll-out agrees with the friction-only one
        _, y_general = fivebar.rk4_rollout(n_steps)(x0, r, plant, paper, simulator.control_vector,
                                                      simulator.settings.dt)
        np.testing.assert_allclose(np.asarray(y_general)[0:4], np.asarray(y)[0:4], rtol=0, atol=1e-13)
