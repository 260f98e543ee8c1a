"""The project's fixed-step closed loop against the independent continuous-time reference.

``tests/continuous_reference.py`` integrates the closed loop (dynamics by
Lagrange multipliers, Eqs. 15-17, ``solve_ivp``) independently of ``derive/``
and ``generated/``'s dynamics; only the joint reference is shared.  Here: its
right-hand side equals the generated closed loop at random states (the
multiplier formulation's forward dynamics is checked against the generated one
in ``tests/test_model.py`` and ``tests/test_payload_gravity.py``); the
project's RK4 at a fine step converges to it; and the preset's 1 ms step is
far off it where the plant's Coulomb friction is below the model's (the
stiffness of the compensation tanh(v / eps) near a velocity reversal), while
with the plant equal to the model it is not.

The fast runs are the paper circle over 0.2 s (joint 2 reverses at 0.162 s)
with the plant v1 105, v2 95, d1 52.5, d2 47.5, integrated by BDF (4.5 times
fewer right-hand sides than Radau here); against Radau at rtol 1e-11 BDF is
within 9e-9 of the peak |e| (``test_bdf_agrees_with_radau``, slow), well below
the tolerances asserted.  The errors are the worst |e_project - e_reference|
over both joints and the 1 ms instants, as a fraction of the reference's peak |e|.
"""

import dataclasses

import numpy as np
import pytest

import uncertainty
from generated import fivebar
from tests.conftest import random_configurations
from tests.continuous_reference import (
    ContinuousClosedLoop,
    closed_chain_state,
    pid_gains,
    project_errors,
    reduced_terms,
    reference_run,
    runs,
    with_step,
)
from uncertainty.model.parameters import INDEX, PARAMETERS

SHORT = 0.2
#: The plant of the integration issue's paper-circle run.
CIRCLE_PLANT = {"v1": 105.0, "v2": 95.0, "d1": 52.5, "d2": 47.5}
FINE_STEPS = (5e-5, 2.5e-5)
#: The integration issue's default tolerance, 2e-4 of an output's peak width (DESIGN.md): the 1 ms step on the
#: stiff run must miss it by more than a factor of 5 for the problem to be documented, not rounding.
INTEGRATION_TOLERANCE = 2e-4  # uncertainty.model.settings.INTEGRATION_TOLERANCE, the default of "auto"


def with_auto_substeps(scenario):
    """The scenario with ``[integration] substeps = "auto"`` (its default tolerance)."""
    return dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps="auto"))


def auto_error(scenario, plant, reference):
    """``Simulator.run`` with ``substeps = "auto"`` against ``reference``: worst |e| error / peak |e|, and the run.

    Compared at the reference's instants (a coarser grid than the scenario's, as ``project_errors`` takes).
    """
    run = uncertainty.Simulator.from_scenario(with_auto_substeps(scenario)).run(plant)
    at = np.rint(reference.t / scenario.simulation.dt).astype(int)
    np.testing.assert_allclose(run.t[at], reference.t, rtol=0, atol=1e-12)
    return np.abs(run.e[at] - reference.e).max() / np.abs(reference.e).max(), run


@pytest.fixture(scope="module")
def short_circle():
    scenario = with_step(uncertainty.preset("paper"), 1e-3, SHORT)
    return scenario, uncertainty.with_values(scenario.robot, CIRCLE_PLANT)


@pytest.fixture(scope="module")
def circle_reference(short_circle):
    scenario, plant = short_circle
    return reference_run(scenario, plant, method="BDF")


def random_model_and_plant(paper, rng):
    """A model with payload and gravity, and a plant off it in every parameter (geometry by at most 1 %)."""
    direction = rng.uniform(0, 2 * np.pi)
    model = uncertainty.with_values(paper * rng.uniform(0.97, 1.03, len(paper)),
                                    {"m_payload": rng.uniform(0, 1), "g_x": 9.81 * np.cos(direction),
                                     "g_y": 9.81 * np.sin(direction)})
    spread = np.array([0.01 if name[:2] in ("l1", "l2", "xa") else 0.1 for name in PARAMETERS])
    plant = model * rng.uniform(1 - spread, 1 + spread)
    return model, uncertainty.with_values(plant, {"m_payload": rng.uniform(0, 2)})


@pytest.mark.parametrize("feedforward", [False, True])
def test_the_reference_closed_loop_is_the_generated_one_at_random_states(paper, feedforward):
    rng = np.random.default_rng(20261221 + feedforward)
    base = uncertainty.preset("paper")
    controller = dataclasses.replace(base.controller, omega_r=rng.uniform(40, 100), xi=rng.uniform(0.5, 1.5),
                                     acceleration_feedforward=feedforward)
    np.testing.assert_allclose(pid_gains(controller.omega_r, controller.xi),
                               np.asarray(fivebar.pid_gains(controller.omega_r, controller.xi)).ravel(), rtol=1e-15)
    worst = {"dx": 0.0, "tau": 0.0, "xy": 0.0, "Mt": 0.0, "ht": 0.0}
    n_states = 0
    while n_states < 100:
        model, plant = random_model_and_plant(paper, rng)
        scenario = dataclasses.replace(base, robot=model, controller=controller)
        loop = ContinuousClosedLoop(scenario, plant)
        qa, _, _ = random_configurations(model, 1, rng)[0]
        x = np.concatenate([qa, rng.uniform(-3, 3, 2), rng.uniform(-1e-3, 1e-3, 2)])
        if not np.all(np.isfinite(closed_chain_state(x[0:2], x[2:4], plant)[0])):
            continue  # the plant's loop does not close at this qa
        t = rng.uniform(0, 2)
        r = np.concatenate(loop.reference(t))
        if not np.all(np.isfinite(r)):
            continue  # the circle leaves this model's workspace
        n_states += 1
        s = np.array([loop.settings[name] for name in fivebar.SETTINGS])
        generated = np.asarray(fivebar.closed_loop(x, r, plant, model, s)).ravel()
        worst["dx"] = max(worst["dx"], np.abs(loop.derivative(t, x) - generated).max() / np.abs(generated).max())
        e, xy, tau = loop.outputs(t, x)
        y = np.asarray(fivebar.closed_loop_outputs(x, r, plant, model, s)).ravel()
        np.testing.assert_array_equal(e, y[0:2])
        worst["xy"] = max(worst["xy"], np.abs(xy - y[2:4]).max())
        worst["tau"] = max(worst["tau"], np.abs(tau - y[4:6]).max() / np.abs(y[4:6]).max())
        # The controller's model terms, M_t^ and h_t^ = C_t^ theta_a' + G_t^, at the model's parameters.
        q, dq, _ = closed_chain_state(x[0:2], x[2:4], model)
        mass_t, bias = reduced_terms(q, dq, model)
        mass_gen, coriolis_gen = (np.asarray(a) for a in fivebar.reduced_dynamics(x[0:2], x[2:4], model))
        bias_gen = coriolis_gen @ x[2:4] + np.asarray(fivebar.reduced_gravity(x[0:2], model)).ravel()
        worst["Mt"] = max(worst["Mt"], np.abs(mass_t - mass_gen).max() / np.abs(mass_gen).max())
        worst["ht"] = max(worst["ht"], np.abs(bias - bias_gen).max() / np.abs(bias_gen).max())
    # Measured: 1e-13 (relative) and 2e-16 m for P.
    assert worst["xy"] < 1e-12, worst
    assert max(worst["dx"], worst["tau"], worst["Mt"], worst["ht"]) < 1e-10, worst


def test_the_reference_starts_on_the_reference_and_reports_the_output_instants(short_circle, circle_reference):
    scenario, plant = short_circle
    np.testing.assert_array_equal(circle_reference.t, scenario.simulation.times)
    assert np.all(circle_reference.e[0] == 0) and np.all(circle_reference.x[0, 4:6] == 0)
    run = uncertainty.Simulator.from_scenario(scenario).run(plant)
    np.testing.assert_array_equal(circle_reference.x[0], np.concatenate([run.qa[0], run.dqa[0], [0.0, 0.0]]))
    # The run's error is the friction mismatch's: millirad, peaking in the first tens of milliseconds.
    assert 1e-3 < np.abs(circle_reference.e).max() < 1e-2


def test_the_fine_step_converges_to_the_reference(short_circle, circle_reference):
    # Measured (0.2 s): 1.7e-7 at 0.05 ms, 1.9e-8 at 0.025 ms; RK4's error falls 16-fold per halved step, the
    # reference's own error (about 1e-8 by BDF) limits the ratio here to 8.8 (15.9 against Radau).
    scenario, plant = short_circle
    _, errors = project_errors(scenario, plant, (1e-3, *FINE_STEPS), reference=circle_reference)
    assert errors[5e-5] < 1e-6, errors
    assert errors[2.5e-5] < 1e-7, errors
    assert errors[5e-5] / errors[2.5e-5] > 4, errors  # converging to the reference at more than second order
    # P and the torques too (measured 1.2e-10 m and 3.1e-6 of the peak torque at 0.05 ms).
    run = uncertainty.Simulator.from_scenario(with_step(scenario, 5e-5)).run(plant)
    assert np.abs(run.xy[::20] - circle_reference.xy).max() < 1e-9
    assert np.abs(run.tau[::20] - circle_reference.tau).max() < 2e-5 * np.abs(circle_reference.tau).max()


def test_the_one_millisecond_step_is_far_off_on_the_stiff_run(short_circle, circle_reference):
    # Measured (0.2 s): 6.2e-3 of the peak |e| with the plant's Coulomb friction of joint 2 below the model's
    # (negative damping d2_hat / eps - d2 / eps = 250 N m s/rad near the reversal at 0.162 s), against
    # 5.0e-6 with the plant equal to the model (no friction mismatch: RK4's ordinary h^4 error).
    scenario, plant = short_circle
    _, stiff = project_errors(scenario, plant, (1e-3, 5e-5), reference=circle_reference)
    assert stiff[1e-3] > 5 * INTEGRATION_TOLERANCE, stiff
    assert stiff[1e-3] > 1000 * stiff[5e-5], stiff
    nominal_reference = reference_run(scenario, scenario.robot, method="BDF")
    _, nominal = project_errors(scenario, scenario.robot, (1e-3,), reference=nominal_reference)
    assert nominal[1e-3] < INTEGRATION_TOLERANCE / 10, nominal
    assert stiff[1e-3] > 100 * nominal[1e-3], (stiff, nominal)


def test_auto_substeps_meet_the_tolerance_against_the_reference(short_circle, circle_reference):
    # Measured (0.2 s): 4.3e-6 of the peak |e| (one step of 1 ms: 6.2e-3), with 1 to 16 steps per interval (mean 2.1).
    scenario, plant = short_circle
    error, run = auto_error(scenario, plant, circle_reference)
    assert error <= INTEGRATION_TOLERANCE, error
    assert run.integration.met and run.integration.mode == "auto"
    assert run.integration.substeps.max() > 1  # it did refine somewhere
    assert 0 < run.integration.largest <= INTEGRATION_TOLERANCE


@pytest.mark.slow
def test_bdf_agrees_with_radau(short_circle):
    scenario, plant = short_circle
    tight = reference_run(scenario, plant, method="Radau", rtol=1e-11)
    peak = np.abs(tight.e).max()
    for method in ("Radau", "BDF"):
        run = reference_run(scenario, plant, method=method)
        assert np.abs(run.e - tight.e).max() < 5e-8 * peak, method  # measured (0.3 s): Radau 1.1e-10, BDF 9e-9


@pytest.mark.slow
@pytest.mark.parametrize("index", range(5))
def test_full_runs_of_the_integration_table(index):
    """The runs of ``runs()`` in full (Radau): the fine step converges to the reference, the 1 ms step is off.

    Measured (``python -m tests.continuous_reference``), the error at 1 ms, 0.05 ms and 0.025 ms: the paper circle
    6.2e-3, 1.8e-7, 1.1e-8; pick_and_place.toml 5.1e-2, 1.6e-6, 1.0e-7; its line under gravity with
    feed-forward 3.3e-2, 9.3e-7, 6.0e-8; the vertical example (plant = model, or its link masses +5 %) 7.5e-6 and
    5.6e-6 at 1 ms, 1.9e-8 and 1.7e-8 at both fine steps (the reference's own error: RK4's is below it).  Where
    the plant's Coulomb friction differs from the model's, RK4 is still converging at 0.05 ms (the error falls
    15-16-fold to 0.025 ms, its fourth order); elsewhere the 1 ms step is already accurate.
    """
    name, scenario, plant, note = runs()[index]
    reference, errors = project_errors(scenario, plant, (1e-3, *FINE_STEPS))
    # substeps = "auto" (the acceptance of the integration issue): within its tolerance of the peak |e|.  Measured:
    # 1.1e-5, 7.0e-5, 7.3e-5, 4.5e-7, 3.4e-7.
    error, run = auto_error(scenario, plant, reference)
    assert error <= INTEGRATION_TOLERANCE, (name, note, error)
    assert run.integration.met, (name, note, run.integration)
    assert errors[2.5e-5] < 2e-7, (name, note, errors)
    if any(plant[INDEX[k]] != scenario.robot[INDEX[k]] for k in ("d1", "d2")):
        assert errors[5e-5] / errors[2.5e-5] > 8, (name, note, errors)  # fourth order towards the reference
        assert errors[1e-3] > 5 * INTEGRATION_TOLERANCE, (name, note, errors)
    else:
        assert errors[1e-3] < INTEGRATION_TOLERANCE / 10, (name, note, errors)
