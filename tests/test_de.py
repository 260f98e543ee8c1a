"""Tests of ``uncertainty.search.de`` (DE/rand/1/bin on batched objectives), partly against SciPy.

The reference is ``scipy.optimize.differential_evolution`` with the same strategy and
settings (``rand1bin``, ``popsize=10``, ``mutation=0.8``, ``recombination=0.8``,
``polish=False``, ``tol=0``). For the statistical comparison it runs with
``updating='deferred'`` (and ``vectorized=True``), i.e. synchronous generations like ours;
SciPy's default ``updating='immediate'`` is a different, asynchronous variant that converges
faster per generation, so it is only required to reach the same optimum tolerances.

Tolerances (errors are ``f(best) - f*``, over ``N_SEEDS`` seeds):

* reaching the optimum: median error of ours and of SciPy (both variants) below the case's
  ``tolerance``, and ours below it in at least ``MIN_SUCCESS`` of the runs;
* not worse than SciPy: the median of ``log10(error)`` of ours at most ``MAX_DECADES_BEHIND``
  decades above SciPy's (deferred), and our success count at most ``MAX_SUCCESS_DEFICIT`` below.

On these seeds the correct algorithm is 0.04 to 0.7 decades behind SciPy (deferred) and has the
same success counts. The comparison tests were checked to fail for deliberately broken variants:
trial always accepted (no greedy selection), crossover probability inverted, the target as base
vector (DE/current/1), a differential weight of 0.3 instead of 0.8, and no crossover at all
(Rastrigin only). Donors drawn with replacement and a wrong crossover are caught by the
structural tests with ``crossover`` 1 and 0.
"""

import functools
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.optimize

from uncertainty.search.de import DEResult, differential_evolution, make_rng

N_SEEDS = 15
SEEDS = tuple(range(N_SEEDS))
N_IMMEDIATE_SEEDS = 3
MIN_SUCCESS = 13
MAX_SUCCESS_DEFICIT = 1
MAX_DECADES_BEHIND = 1.5
ERROR_FLOOR = 1e-300


# --------------------------------------------------------------------------- test functions


def sphere(points):
    """Sum of squares; minimum 0 at the origin."""
    return np.sum(points**2, axis=-1)


def rosenbrock(points):
    """Rosenbrock in 2-D; minimum 0 at (1, 1)."""
    return 100.0 * (points[..., 1] - points[..., 0] ** 2) ** 2 + (1.0 - points[..., 0]) ** 2


def rastrigin(points):
    """Rastrigin; minimum 0 at the origin, many local minima."""
    return 10.0 * points.shape[-1] + np.sum(points**2 - 10.0 * np.cos(2.0 * np.pi * points), axis=-1)


def ackley(points):
    """Ackley; minimum 0 at the origin."""
    n_vars = points.shape[-1]
    radius = np.sqrt(np.sum(points**2, axis=-1) / n_vars)
    waves = np.sum(np.cos(2.0 * np.pi * points), axis=-1) / n_vars
    return -20.0 * np.exp(-0.2 * radius) - np.exp(waves) + 20.0 + np.e


BOUNDARY_CENTRE = np.array([2.0, -3.0, 0.5])


def shifted_sphere(points):
    """Sphere centred outside the box [-1, 1]^3; constrained minimum 5 at (1, -1, 0.5)."""
    return np.sum((points - BOUNDARY_CENTRE) ** 2, axis=-1)


@dataclass(frozen=True)
class Case:
    """A test problem with its known constrained optimum and tolerance on ``f - f*``."""

    name: str
    function: object
    bounds: tuple
    generations: int
    x_star: tuple
    f_star: float
    tolerance: float
    x_tolerance: float


CASES = {
    case.name: case
    for case in (
        Case("sphere", sphere, ((-5.0, 5.0),) * 3, 100, (0.0, 0.0, 0.0), 0.0, 1e-7, 1e-3),
        Case("rosenbrock", rosenbrock, ((-2.0, 2.0),) * 2, 150, (1.0, 1.0), 0.0, 1e-14, 1e-6),
        Case("rastrigin", rastrigin, ((-5.12, 5.12),) * 2, 100, (0.0, 0.0), 0.0, 1e-6, 1e-3),
        Case("ackley", ackley, ((-5.0, 5.0),) * 2, 100, (0.0, 0.0), 0.0, 1e-6, 1e-6),
        Case("boundary", shifted_sphere, ((-1.0, 1.0),) * 3, 100, (1.0, -1.0, 0.5), 5.0, 1e-3, 1e-2),
    )
}


def scipy_reference(case, seed, updating):
    """SciPy's DE/rand/1/bin with our settings; returns its best (x, f)."""
    if updating == "deferred":
        function, vectorized = (lambda points: case.function(points.T)), True
    else:
        function, vectorized = (lambda point: float(case.function(point[None, :])[0])), False
    result = scipy.optimize.differential_evolution(
        function,
        case.bounds,
        strategy="rand1bin",
        popsize=10,
        maxiter=case.generations,
        mutation=0.8,
        recombination=0.8,
        polish=False,
        tol=0,
        seed=seed,
        updating=updating,
        vectorized=vectorized,
    )
    return result.x, result.fun


@functools.lru_cache(maxsize=None)
def runs(case_name):
    """Errors ``f - f*`` and best points of ours and of SciPy (deferred) on every seed, and SciPy immediate."""
    case = CASES[case_name]
    ours = [differential_evolution(case.function, case.bounds, generations=case.generations, seed=s) for s in SEEDS]
    deferred = [scipy_reference(case, seed, "deferred") for seed in SEEDS]
    immediate = [scipy_reference(case, seed, "immediate") for seed in SEEDS[:N_IMMEDIATE_SEEDS]]
    return {
        "ours_error": np.array([result.fun for result in ours]) - case.f_star,
        "ours_x": np.array([result.x for result in ours]),
        "deferred_error": np.array([fun for _, fun in deferred]) - case.f_star,
        "immediate_error": np.array([fun for _, fun in immediate]) - case.f_star,
    }


def median_log_error(errors):
    """Median over runs of ``log10`` of the error (floored to stay finite)."""
    return float(np.median(np.log10(np.maximum(errors, ERROR_FLOOR))))


# --------------------------------------------------------------------------- comparisons with SciPy


@pytest.mark.parametrize("case_name", list(CASES))
def test_reaches_known_optimum_like_scipy(case_name):
    case, results = CASES[case_name], runs(case_name)
    ours = results["ours_error"]
    assert np.all(ours >= -1e-12), "below the known minimum: bounds violated or wrong f*"
    assert np.median(ours) <= case.tolerance
    assert np.sum(ours <= case.tolerance) >= MIN_SUCCESS
    assert np.median(results["deferred_error"]) <= case.tolerance
    assert np.median(results["immediate_error"]) <= case.tolerance
    median_run = int(np.argsort(ours)[N_SEEDS // 2])
    np.testing.assert_allclose(results["ours_x"][median_run], case.x_star, rtol=0, atol=case.x_tolerance)


@pytest.mark.parametrize("case_name", list(CASES))
def test_not_worse_than_scipy(case_name):
    case, results = CASES[case_name], runs(case_name)
    ours, reference = results["ours_error"], results["deferred_error"]
    assert median_log_error(ours) <= median_log_error(reference) + MAX_DECADES_BEHIND
    successes_ours = int(np.sum(ours <= case.tolerance))
    successes_reference = int(np.sum(reference <= case.tolerance))
    assert successes_ours >= successes_reference - MAX_SUCCESS_DEFICIT


# --------------------------------------------------------------------------- algorithm structure


class RecordingObjective:
    """A batched objective that records every call."""

    def __init__(self, function):
        self.function = function
        self.calls = []

    def __call__(self, points):
        self.calls.append(np.array(points, copy=True))
        return self.function(points)


def replay_targets(result, n_population):
    """Targets (population before each generation) reconstructed from the evaluations by greedy selection."""
    blocks_x = result.evaluated_x.reshape(-1, n_population, result.evaluated_x.shape[1])
    blocks_f = result.evaluated_f.reshape(-1, n_population)
    population, population_f = blocks_x[0], blocks_f[0]
    targets = []
    for trials, trials_f in zip(blocks_x[1:], blocks_f[1:], strict=True):
        targets.append(population)
        accept = trials_f <= population_f
        population = np.where(accept[:, None], trials, population)
        population_f = np.where(accept, trials_f, population_f)
    return targets, population, population_f


def test_one_call_per_generation_and_population_size():
    objective = RecordingObjective(sphere)
    result = differential_evolution(objective, [(-1.0, 1.0)] * 3, generations=7, population_per_variable=5, seed=1)
    assert len(objective.calls) == 7 + 1
    assert all(call.shape == (15, 3) for call in objective.calls)
    assert result.n_evaluations == 15 * 8 == result.evaluated_x.shape[0] == result.evaluated_f.shape[0]
    assert result.n_generations == 7
    assert result.population.shape == (15, 3)
    small = RecordingObjective(sphere)
    differential_evolution(small, [(-1.0, 1.0)], generations=2, population_per_variable=1, seed=1)
    assert [call.shape for call in small.calls] == [(4, 1)] * 3


def test_evaluations_consistent_with_objective():
    objective = RecordingObjective(rastrigin)
    result = differential_evolution(objective, [(-3.0, 2.0), (-1.0, 4.0)], generations=20, seed=3)
    np.testing.assert_array_equal(result.evaluated_x, np.concatenate(objective.calls))
    np.testing.assert_array_equal(result.evaluated_f, rastrigin(result.evaluated_x))
    np.testing.assert_array_equal(result.population_f, rastrigin(result.population))
    assert result.fun == result.evaluated_f.min() == result.population_f.min()
    np.testing.assert_array_equal(result.x, result.evaluated_x[np.argmin(result.evaluated_f)])
    assert isinstance(result, DEResult)
    with pytest.raises(AttributeError):
        result.fun = 0.0


def test_greedy_selection_replayed_from_evaluations():
    result = differential_evolution(ackley, [(-5.0, 5.0)] * 2, generations=30, seed=11)
    _, population, population_f = replay_targets(result, 20)
    np.testing.assert_array_equal(population, result.population)
    np.testing.assert_array_equal(population_f, result.population_f)
    assert np.all(result.population_f <= result.evaluated_f[:20])


def test_binomial_crossover_changes_exactly_one_component_when_cr_is_zero():
    initial = np.random.default_rng(0).uniform(-1.0, 1.0, size=(20, 4))
    result = differential_evolution(
        sphere,
        [(-1e6, 1e6)] * 4,
        population_per_variable=5,
        generations=10,
        crossover=0.0,
        seed=5,
        initial_population=initial,
    )
    targets, _, _ = replay_targets(result, 20)
    trials = result.evaluated_x[20:].reshape(10, 20, 4)
    changed = np.sum(trials != np.array(targets), axis=2)
    assert np.all(changed == 1)


def test_mutant_is_rand_1_with_distinct_donors_when_cr_is_one():
    """With CR = 1 each trial is x_r1 + F (x_r2 - x_r3), r1, r2, r3 distinct and different from i."""
    n_population, mutation = 4, 0.65
    initial = np.random.default_rng(2).uniform(-1.0, 1.0, size=(n_population, 2))
    result = differential_evolution(
        sphere,
        [(-1e6, 1e6)] * 2,
        population_per_variable=2,
        generations=15,
        crossover=1.0,
        mutation=mutation,
        seed=9,
        initial_population=initial,
    )
    targets, _, _ = replay_targets(result, n_population)
    trials = result.evaluated_x[n_population:].reshape(15, n_population, 2)
    for population, generation_trials in zip(targets, trials, strict=True):
        for target, trial in enumerate(generation_trials):
            others = [index for index in range(n_population) if index != target]
            candidates = [
                population[r1] + mutation * (population[r2] - population[r3])
                for r1 in others
                for r2 in others
                for r3 in others
                if len({r1, r2, r3}) == 3
            ]
            assert min(np.max(np.abs(candidate - trial)) for candidate in candidates) <= 1e-12


def test_every_evaluated_point_inside_bounds_and_degenerate_dimension():
    bounds = np.array([(0.0, 1.0), (2.0, 2.0), (-3.0, -2.5)])
    objective = RecordingObjective(lambda points: np.sum((points - 10.0) ** 2, axis=1))
    result = differential_evolution(objective, bounds, generations=60, seed=4)
    evaluated = np.concatenate(objective.calls)
    assert np.all(evaluated >= bounds[:, 0]) and np.all(evaluated <= bounds[:, 1])
    assert np.all(evaluated[:, 1] == 2.0)
    np.testing.assert_allclose(result.x, [1.0, 2.0, -2.5], atol=1e-3)
    pinned = differential_evolution(sphere, [(0.5, 0.5)] * 2, generations=3, seed=0)
    assert np.all(pinned.evaluated_x == 0.5)
    assert pinned.fun == 0.5


def test_initial_population_is_used():
    initial = np.linspace(-1.0, 1.0, 20).reshape(10, 2)
    objective = RecordingObjective(sphere)
    differential_evolution(
        objective, [(-1.0, 1.0)] * 2, population_per_variable=5, generations=2, seed=0, initial_population=initial
    )
    np.testing.assert_array_equal(objective.calls[0], initial)


def test_callback_called_after_each_generation():
    seen = []
    result = differential_evolution(
        rosenbrock,
        [(-2.0, 2.0)] * 2,
        generations=12,
        seed=8,
        callback=lambda generation, best_x, best_f: seen.append((generation, best_x.copy(), best_f)),
    )
    assert [generation for generation, _, _ in seen] == list(range(1, 13))
    values = [best_f for _, _, best_f in seen]
    assert all(later <= earlier for earlier, later in zip(values, values[1:], strict=False))
    assert values[-1] == result.fun
    np.testing.assert_array_equal(seen[-1][1], result.x)
    for _, best_x, best_f in seen:
        assert rosenbrock(best_x) == best_f


def test_objective_may_modify_its_argument():
    def destructive(points):
        values = sphere(points)
        points[:] = np.nan
        return values

    result = differential_evolution(destructive, [(-1.0, 1.0)] * 2, generations=5, seed=0)
    assert np.all(np.isfinite(result.evaluated_x))


# --------------------------------------------------------------------------- seeding


def assert_same_result(first, second):
    for name in ("x", "population", "population_f", "evaluated_x", "evaluated_f"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    assert first.fun == second.fun


def test_same_seed_same_result_and_different_seed_differs():
    bounds = [(-5.12, 5.12)] * 2
    first = differential_evolution(rastrigin, bounds, generations=20, seed=42)
    second = differential_evolution(rastrigin, bounds, generations=20, seed=42)
    assert_same_result(first, second)
    other = differential_evolution(rastrigin, bounds, generations=20, seed=43)
    assert not np.array_equal(first.evaluated_x, other.evaluated_x)


def test_generator_seed_and_global_state_untouched():
    bounds = [(-1.0, 1.0)] * 2
    np.random.seed(12345)  # noqa: NPY002 (the global state is what is checked)
    before = np.random.get_state()  # noqa: NPY002
    from_int = differential_evolution(sphere, bounds, generations=10, seed=7)
    from_generator = differential_evolution(sphere, bounds, generations=10, seed=np.random.default_rng(7))
    differential_evolution(sphere, bounds, generations=10, seed=None)
    after = np.random.get_state()  # noqa: NPY002
    assert_same_result(from_int, from_generator)
    assert before[0] == after[0]
    np.testing.assert_array_equal(before[1], after[1])
    assert before[2:] == after[2:]


def test_generator_is_advanced():
    generator = np.random.default_rng(3)
    first = differential_evolution(sphere, [(-1.0, 1.0)], generations=3, seed=generator)
    second = differential_evolution(sphere, [(-1.0, 1.0)], generations=3, seed=generator)
    assert not np.array_equal(first.evaluated_x, second.evaluated_x)


def test_make_rng():
    generator = np.random.default_rng(0)
    assert make_rng(generator) is generator
    assert isinstance(make_rng(None), np.random.Generator)
    assert make_rng(5).random() == np.random.default_rng(5).random()
    assert make_rng(np.int64(5)).random() == np.random.default_rng(5).random()
    for invalid in (True, 1.5, "3", np.random.RandomState(0)):
        with pytest.raises(TypeError, match="seed"):
            make_rng(invalid)
    with pytest.raises(ValueError, match="seed"):
        make_rng(-1)


# --------------------------------------------------------------------------- validation


GOOD_BOUNDS = [(-1.0, 1.0), (0.0, 2.0)]

INVALID_ARGUMENTS = [
    ({"bounds": [(-1.0, 1.0, 2.0)]}, ValueError, "bounds"),
    ({"bounds": [-1.0, 1.0]}, ValueError, "bounds"),
    ({"bounds": np.zeros((0, 2))}, ValueError, "bounds"),
    ({"bounds": [(1.0, -1.0)]}, ValueError, "bounds"),
    ({"bounds": [(-np.inf, 1.0)]}, ValueError, "bounds"),
    ({"bounds": [(np.nan, 1.0)]}, ValueError, "bounds"),
    ({"bounds": [("a", "b")]}, ValueError, "bounds"),
    ({"population_per_variable": 0}, ValueError, "population_per_variable"),
    ({"population_per_variable": 2.5}, TypeError, "population_per_variable"),
    ({"population_per_variable": True}, TypeError, "population_per_variable"),
    ({"generations": 0}, ValueError, "generations"),
    ({"generations": -3}, ValueError, "generations"),
    ({"generations": 10.0}, TypeError, "generations"),
    ({"crossover": -0.1}, ValueError, "crossover"),
    ({"crossover": 1.5}, ValueError, "crossover"),
    ({"crossover": np.nan}, ValueError, "crossover"),
    ({"crossover": "0.5"}, TypeError, "crossover"),
    ({"mutation": 0.0}, ValueError, "mutation"),
    ({"mutation": 2.1}, ValueError, "mutation"),
    ({"mutation": np.nan}, ValueError, "mutation"),
    ({"seed": 1.0}, TypeError, "seed"),
    ({"seed": False}, TypeError, "seed"),
    ({"initial_population": np.zeros((19, 2))}, ValueError, "initial_population"),
    ({"initial_population": np.zeros((20, 3))}, ValueError, "initial_population"),
    ({"initial_population": np.full((20, 2), 1.5)}, ValueError, "initial_population"),
    ({"initial_population": np.full((20, 2), np.nan)}, ValueError, "initial_population"),
    ({"callback": 3}, TypeError, "callback"),
    ({"objective": "sphere"}, TypeError, "objective"),
]


@pytest.mark.parametrize("overrides, error, argument", INVALID_ARGUMENTS)
def test_invalid_arguments_name_the_argument(overrides, error, argument):
    arguments = {"objective": sphere, "bounds": GOOD_BOUNDS, "generations": 2, "seed": 0} | overrides
    objective, bounds = arguments.pop("objective"), arguments.pop("bounds")
    with pytest.raises(error, match=argument):
        differential_evolution(objective, bounds, **arguments)


@pytest.mark.parametrize(
    "objective, message",
    [
        (lambda points: np.sum(points), "shape"),
        (lambda points: points, "shape"),
        (lambda points: sphere(points)[:-1], "shape"),
        (lambda points: np.full(points.shape[0], np.nan), "NaN"),
    ],
)
def test_objective_with_wrong_output(objective, message):
    with pytest.raises(ValueError, match=message):
        differential_evolution(objective, GOOD_BOUNDS, generations=2, seed=0)


def test_nan_in_a_later_generation_is_reported():
    calls = []

    def objective(points):
        calls.append(None)
        values = sphere(points)
        if len(calls) == 3:
            values[0] = np.nan
        return values

    with pytest.raises(ValueError, match="NaN"):
        differential_evolution(objective, GOOD_BOUNDS, generations=5, seed=0)


def test_infinite_values_are_allowed():
    result = differential_evolution(
        lambda points: np.where(points[:, 0] > 0.5, np.inf, sphere(points)), GOOD_BOUNDS, generations=20, seed=0
    )
    assert np.isfinite(result.fun)


def test_a_callback_returning_true_stops_the_search():
    objective = RecordingObjective(sphere)
    seen = []

    def stop_at_three(generation, best_x, best_f):
        seen.append(generation)
        return generation == 3

    result = differential_evolution(objective, [(-1.0, 1.0)] * 2, generations=50, population_per_variable=4,
                                    seed=2, callback=stop_at_three)
    assert seen == [1, 2, 3]
    assert result.n_generations == 3
    assert len(objective.calls) == 3 + 1 and result.n_evaluations == 8 * 4
    # Any other return value (None, 1, "yes") does not stop it.
    counted = differential_evolution(sphere, [(-1.0, 1.0)] * 2, generations=5, population_per_variable=4,
                                     seed=2, callback=lambda *args: 1)
    assert counted.n_generations == 5
