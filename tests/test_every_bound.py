"""SLSQP from every uncertified bound's incumbent, in lockstep (``[analysis] polish_every_bound``).

The lockstep driver (``uncertainty.search.lockstep``) against SciPy's SLSQP run
alone on each problem, and the stage on a short paper preset under the joint
PID: by default ("auto") off there, where the refinement settles, and where
it runs its bounds contain the bounds without it, each attained by its
argument.
"""

import dataclasses
import threading

import numpy as np
import pytest
from scipy.optimize import minimize

import uncertainty
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario_file import from_dict
from uncertainty.model.settings import ControllerSettings
from uncertainty.search import every_bound, lockstep
from uncertainty.search.envelope import output_values
from uncertainty.simulation.simulate import Simulator

OPTIONS = {"maxiter": 50, "ftol": 1e-12}


def _objective(centre, curvature):
    """A smooth objective with a curved ridge (a Rosenbrock valley, negated) and its gradient."""
    def value_and_gradient(u):
        x, y = u[0] - centre[0], u[1] - centre[1]
        value = -(curvature * (y - x * x) ** 2 + (1 - x) ** 2 * 0.1 + 0.5 * u[2] ** 2)
        gradient = -np.array([curvature * 2 * (y - x * x) * (-2 * x) - 0.2 * (1 - x),
                              curvature * 2 * (y - x * x), u[2]])
        return value, gradient
    return value_and_gradient


def _evaluated(objectives, indices, points):
    """Values (n,) and gradients (n, 3) of the problems ``indices`` at ``points``, as lockstep asks for them."""
    values, gradients = zip(*(objectives[i](point) for i, point in zip(indices, points)))
    return np.array(values), np.array(gradients)


@pytest.fixture(scope="module")
def problems():
    rng = np.random.default_rng(11)
    n = lockstep.GROUP + 7  # two groups
    objectives = [_objective(rng.uniform(-0.5, 0.5, 2), rng.uniform(1.0, 30.0)) for _ in range(n)]
    starts = rng.uniform(0.0, 1.0, (n, 3))
    bounds = [[(0.0, 1.0), (0.0, 1.0), (0.0, 0.0) if i % 5 == 0 else (0.0, 1.0)] for i in range(n)]
    return objectives, starts, bounds


def test_lockstep_ends_where_each_problem_s_slsqp_ends_alone(problems):
    objectives, starts, bounds = problems
    batches = []

    def evaluate(indices, points):
        batches.append(indices.copy())
        return _evaluated(objectives, indices, points)

    finals = lockstep.maximise_in_lockstep(starts, bounds, evaluate, OPTIONS)
    for i, (objective, start) in enumerate(zip(objectives, starts)):
        alone = minimize(lambda u, f=objective: -f(u)[0], start, jac=lambda u, f=objective: -f(u)[1],
                         method="SLSQP", bounds=bounds[i], options=OPTIONS)
        np.testing.assert_array_equal(finals[i], np.clip(alone.x, *np.array(bounds[i]).T))
    assert all(np.all(np.diff(batch) > 0) for batch in batches)  # each problem once per batch, in order
    assert max(len(batch) for batch in batches) == lockstep.GROUP
    assert sum(len(batch) for batch in batches) > len(starts)  # SLSQP asked each for several points


def test_lockstep_s_batches_are_the_same_in_every_run(problems):
    objectives, starts, bounds = problems

    def recorded():
        batches = []

        def evaluate(indices, points):
            batches.append((indices.copy(), points.copy()))
            return _evaluated(objectives, indices, points)
        lockstep.maximise_in_lockstep(starts, bounds, evaluate, OPTIONS)
        return batches

    first, second = recorded(), recorded()
    assert len(first) == len(second)
    for (i1, p1), (i2, p2) in zip(first, second):
        np.testing.assert_array_equal(i1, i2)
        np.testing.assert_array_equal(p1, p2)


def test_an_evaluation_that_fails_is_raised_and_leaves_no_thread_behind(problems):
    objectives, starts, bounds = problems
    calls = []

    def evaluate(indices, points):
        calls.append(len(indices))
        if len(calls) == 3:
            raise FloatingPointError("the roll-out of plant 7 is not finite")
        return _evaluated(objectives, indices, points)

    before = threading.active_count()
    with pytest.raises(FloatingPointError, match="plant 7"):
        lockstep.maximise_in_lockstep(starts[:20], bounds[:20], evaluate, OPTIONS)
    assert len(calls) == 3
    assert threading.active_count() == before


SETTINGS = {"preset": "paper", "trajectory": {"duration": 0.3},
            "analysis": {"outputs": ["e1", "e2", "e_sum", "xp", "yp"]}}


def _scenario(polish_every_bound):
    scenario = from_dict(SETTINGS)
    return dataclasses.replace(scenario, controller=ControllerSettings(kind="pid"),
                               analysis=dataclasses.replace(scenario.analysis, polish_every_bound=polish_every_bound))


@pytest.fixture(scope="module")
def results():
    return {setting: uncertainty.analyze(_scenario(setting), progress=False) for setting in (False, True, "auto")}


def test_the_stage_runs_when_asked_for_and_by_default_where_the_refinement_does_not_settle(results):
    assert from_dict({"preset": "paper"}).analysis.polish_every_bound == "auto"
    assert from_dict({"preset": "paper", "analysis": {"polish_every_bound": True}}).analysis.polish_every_bound is True
    assert from_dict(SETTINGS).to_dict()["analysis"]["polish_every_bound"] == "auto"
    assert "every_bound_polishes" not in results[False].counts
    assert "every_bound" not in results[False].counts["stage_seconds"]
    counts = results[True].counts
    assert counts["every_bound_polishes"] > 0 and counts["every_bound_rounds"] >= 1
    assert counts["improved_by_every_bound_polish"] <= counts["every_bound_polishes"]
    assert "every_bound" in counts["stage_seconds"]
    # Here the refinement settles, so "auto" skips the stage: the bounds are those without it, bit for bit.
    assert results["auto"].counts["refinement_settled"] is True
    assert "every_bound_polishes" not in results["auto"].counts
    np.testing.assert_array_equal(results["auto"].bounds, results[False].bounds)
    np.testing.assert_array_equal(results["auto"].arguments, results[False].arguments)


def test_auto_runs_the_stage_exactly_when_the_refinement_ran_out_of_rounds():
    assert every_bound.stage_runs("auto", {"settled": False})
    assert not every_bound.stage_runs("auto", {"settled": True})
    assert every_bound.stage_runs(True, {"settled": True}) and not every_bound.stage_runs(False, {"settled": False})
    with pytest.raises(ValueError, match="polish_every_bound: expected True, False or 'auto', got 'yes'"):
        every_bound.stage_runs("yes", {"settled": True})


def test_its_bounds_contain_those_without_it_and_are_attained(results):
    without, with_stage = results[False], results[True]
    assert np.all(with_stage.bounds[..., 1] >= without.bounds[..., 1])
    assert np.all(with_stage.bounds[..., 0] <= without.bounds[..., 0])
    assert np.any(with_stage.bounds != without.bounds)
    scenario = _scenario(True)
    simulator = Simulator.from_scenario(scenario, substeps=with_stage.substeps)
    indices = [INDEX[name] for name in scenario.uncertain]
    rng = np.random.default_rng(3)
    for _ in range(8):
        o, k, side = rng.integers(len(with_stage.outputs)), rng.integers(1, len(with_stage.t)), rng.integers(2)
        plant = np.array(scenario.robot, dtype=float)
        plant[indices] = with_stage.arguments[o, 0, k, side]
        raw = simulator.outputs(plant[None])[1][0]
        value = output_values(raw, with_stage.outputs)[o, k]
        assert value == pytest.approx(with_stage.bounds[o, 0, k, side], rel=0, abs=1e-15)
