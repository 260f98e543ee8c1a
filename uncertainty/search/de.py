"""Differential Evolution DE/rand/1/bin (Storn & Price, 1997) for box-constrained, batched objectives.

The objective receives a whole population at once, ``objective(X)`` with ``X`` of shape
``(n_population, n_vars)``, and returns ``(n_population,)`` values to minimise. Each
generation is exactly one call (the caller can run one batched simulation per generation);
the initial population is one more call.

Algorithm (synchronous, "deferred" updating):

1. Population of ``max(4, population_per_variable * n_vars)`` points drawn uniformly in the
   box (or given by ``initial_population``), evaluated in one call.
2. Each generation, for every target ``i``: three distinct indices ``r1, r2, r3``, all different
   from ``i``, drawn uniformly; mutant ``v = x_r1 + F (x_r2 - x_r3)``; binomial crossover taking
   each component from ``v`` with probability ``CR`` and always at one index ``j_rand`` drawn
   uniformly.
3. Out-of-box handling: every trial component outside ``[lower_j, upper_j]`` is replaced by a
   value drawn uniformly in ``[lower_j, upper_j]`` (as ``scipy.optimize.differential_evolution``
   does). Trials therefore always lie in the box, and so does every evaluated point.
4. All trials of the generation are evaluated in one call; greedy selection: the trial replaces
   its target if ``f(trial) <= f(target)``.

Random numbers come only from a ``numpy.random.Generator`` (see :func:`make_rng`); numpy's
global random state is never used, and the same integer seed gives identical results.
"""

from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

__all__ = ["DEResult", "differential_evolution", "make_rng"]

MIN_POPULATION = 4


@dataclass(frozen=True)
class DEResult:
    """Outcome of :func:`differential_evolution`.

    Attributes
    ----------
    x : numpy.ndarray, shape (n_vars,)
        Best point found.
    fun : float
        Objective value at ``x``.
    n_evaluations : int
        Number of points evaluated, ``n_population * (n_generations + 1)``.
    n_generations : int
        Number of generations run.
    population : numpy.ndarray, shape (n_population, n_vars)
        Final population.
    population_f : numpy.ndarray, shape (n_population,)
        Objective values of the final population.
    evaluated_x : numpy.ndarray, shape (n_evaluations, n_vars)
        Every evaluated point, in evaluation order (initial population first, then the trials
        of each generation).
    evaluated_f : numpy.ndarray, shape (n_evaluations,)
        Objective value of each row of ``evaluated_x``.
    """

    x: np.ndarray
    fun: float
    n_evaluations: int
    n_generations: int
    population: np.ndarray
    population_f: np.ndarray
    evaluated_x: np.ndarray
    evaluated_f: np.ndarray


def make_rng(seed):
    """A ``numpy.random.Generator`` from a seed.

    Parameters
    ----------
    seed : None, int or numpy.random.Generator
        ``None`` for fresh OS entropy, a non-negative integer for a reproducible stream, or a
        generator, which is returned as is (and is advanced by its use).

    Returns
    -------
    numpy.random.Generator

    Raises
    ------
    TypeError
        If ``seed`` is of another type (booleans are not accepted as integers).
    ValueError
        If ``seed`` is a negative integer.
    """
    if seed is None:
        return np.random.default_rng()
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, Integral):
        raise TypeError(f"seed must be None, an int or a numpy.random.Generator, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.default_rng(int(seed))


# --------------------------------------------------------------------------- validation


def _positive_integer(value, name):
    """``value`` as an int if it is a positive integer, else an error naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be a positive integer, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _real_in(value, name, lower, upper, lower_open):
    """``value`` as a float if it lies in the stated interval, else an error naming ``name``."""
    interval = f"{'(' if lower_open else '['}{lower}, {upper}]"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number in {interval}, got {value!r}")
    number = float(value)
    above_lower = number > lower if lower_open else number >= lower
    if not (above_lower and number <= upper):  # also rejects NaN
        raise ValueError(f"{name} must be in {interval}, got {value!r}")
    return number


def _as_bounds(bounds):
    """Validated bounds as a float array of shape (n_vars, 2)."""
    try:
        box = np.array(bounds, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be an array of shape (n_vars, 2) of real numbers, got {bounds!r}") from None
    if box.ndim != 2 or box.shape[1] != 2 or box.shape[0] < 1:
        raise ValueError(f"bounds must have shape (n_vars, 2) with n_vars >= 1, got shape {box.shape}")
    if not np.all(np.isfinite(box)):
        raise ValueError(f"bounds must be finite, got {box.tolist()}")
    reversed_rows = np.flatnonzero(box[:, 0] > box[:, 1])
    if reversed_rows.size:
        row = int(reversed_rows[0])
        raise ValueError(f"bounds must have lower <= upper in every row, got bounds[{row}] = {box[row].tolist()}")
    return box


def _as_initial_population(initial_population, box, n_population):
    """Validated copy of a user-supplied initial population."""
    try:
        population = np.array(initial_population, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("initial_population must be an array of real numbers") from None
    expected = (n_population, box.shape[0])
    if population.shape != expected:
        raise ValueError(
            f"initial_population must have shape {expected} (population_per_variable * n_vars, n_vars), "
            f"got {population.shape}"
        )
    if not np.all(np.isfinite(population)):
        raise ValueError("initial_population must be finite")
    outside = (population < box[:, 0]) | (population > box[:, 1])
    if np.any(outside):
        row, column = (int(index) for index in np.argwhere(outside)[0])
        raise ValueError(
            f"initial_population must lie inside bounds, got initial_population[{row}, {column}] = "
            f"{population[row, column]!r} outside {box[column].tolist()}"
        )
    return population


# --------------------------------------------------------------------------- algorithm steps


def _evaluate(objective, points):
    """Values of ``objective`` at ``points`` (one batched call), checked for shape and NaN."""
    values = np.asarray(objective(points.copy()), dtype=float)
    expected = (points.shape[0],)
    if values.shape != expected:
        raise ValueError(
            f"objective must return an array of shape {expected} (one value per row of its input), "
            f"got shape {values.shape}"
        )
    if np.any(np.isnan(values)):
        raise ValueError(f"objective returned NaN for {int(np.isnan(values).sum())} of {values.size} points")
    return values.copy()


def _uniform_in_box(rng, box, n_points):
    """``n_points`` points drawn uniformly in the box."""
    lower, upper = box[:, 0], box[:, 1]
    points = lower + rng.random((n_points, box.shape[0])) * (upper - lower)
    return np.clip(points, lower, upper)  # guards against rounding past ``upper``


def _donor_indices(rng, n_population):
    """For each target ``i``: three distinct indices drawn uniformly from those other than ``i``.

    Returns
    -------
    numpy.ndarray, shape (n_population, 3)
    """
    keys = rng.random((n_population, n_population - 1))
    picks = np.argsort(keys, axis=1)[:, :3]
    targets = np.arange(n_population)[:, None]
    return picks + (picks >= targets)


def _trial_population(rng, population, box, crossover, mutation):
    """DE/rand/1/bin trials for every target, with out-of-box components resampled uniformly."""
    n_population, n_vars = population.shape
    donors = _donor_indices(rng, n_population)
    base, first, second = (population[donors[:, column]] for column in range(3))
    mutants = base + mutation * (first - second)
    take_mutant = rng.random((n_population, n_vars)) < crossover
    take_mutant[np.arange(n_population), rng.integers(n_vars, size=n_population)] = True
    trials = np.where(take_mutant, mutants, population)
    outside = (trials < box[:, 0]) | (trials > box[:, 1])
    if np.any(outside):
        trials = np.where(outside, _uniform_in_box(rng, box, n_population), trials)
    return trials


# --------------------------------------------------------------------------- driver


def differential_evolution(
    objective,
    bounds,
    *,
    population_per_variable=10,
    generations=100,
    crossover=0.8,
    mutation=0.8,
    seed=None,
    initial_population=None,
    callback=None,
):
    """Minimise a batched objective over a box with DE/rand/1/bin.

    Parameters
    ----------
    objective : callable
        ``objective(X) -> f`` with ``X`` of shape ``(n_population, n_vars)`` and ``f`` of shape
        ``(n_population,)``; called once for the initial population and once per generation.
        It receives a copy, so it may modify its argument. ``+inf`` and ``-inf`` are allowed,
        NaN is an error.
    bounds : array_like, shape (n_vars, 2)
        Finite ``(lower, upper)`` per variable, ``lower <= upper`` (equality fixes the variable).
    population_per_variable : int, optional
        Population size per variable; the population is
        ``max(4, population_per_variable * n_vars)``.
    generations : int, optional
        Number of generations (positive); the only other stopping rule is the callback's.
    crossover : float, optional
        Crossover probability ``CR`` in ``[0, 1]``.
    mutation : float, optional
        Differential weight ``F`` in ``(0, 2]``.
    seed : None, int or numpy.random.Generator, optional
        Source of randomness (see :func:`make_rng`).
    initial_population : array_like, shape (n_population, n_vars), optional
        Starting population inside the box; uniform random in the box if omitted.
    callback : callable, optional
        ``callback(generation, best_x, best_f)`` after each generation (``generation`` counts
        from 1); when it returns True the search stops after that generation.

    Returns
    -------
    DEResult

    Raises
    ------
    TypeError, ValueError
        For invalid arguments (the message names the argument) or an objective returning the
        wrong shape or NaN.
    """
    if not callable(objective):
        raise TypeError(f"objective must be callable, got {type(objective).__name__}")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable or None, got {type(callback).__name__}")
    box = _as_bounds(bounds)
    population_per_variable = _positive_integer(population_per_variable, "population_per_variable")
    generations = _positive_integer(generations, "generations")
    crossover = _real_in(crossover, "crossover", 0.0, 1.0, lower_open=False)
    mutation = _real_in(mutation, "mutation", 0.0, 2.0, lower_open=True)
    rng = make_rng(seed)
    n_population = max(MIN_POPULATION, population_per_variable * box.shape[0])

    if initial_population is None:
        population = _uniform_in_box(rng, box, n_population)
    else:
        population = _as_initial_population(initial_population, box, n_population)
    population_f = _evaluate(objective, population)
    evaluated_x, evaluated_f = [population.copy()], [population_f.copy()]

    generation = 0
    for generation in range(1, generations + 1):
        trials = _trial_population(rng, population, box, crossover, mutation)
        trials_f = _evaluate(objective, trials)
        evaluated_x.append(trials)
        evaluated_f.append(trials_f)
        accept = trials_f <= population_f
        population = np.where(accept[:, None], trials, population)
        population_f = np.where(accept, trials_f, population_f)
        if callback is not None:
            best = int(np.argmin(population_f))
            if callback(generation, population[best].copy(), float(population_f[best])) is True:
                break

    best = int(np.argmin(population_f))
    all_x, all_f = np.concatenate(evaluated_x), np.concatenate(evaluated_f)
    return DEResult(
        x=population[best].copy(),
        fun=float(population_f[best]),
        n_evaluations=int(all_f.size),
        n_generations=generation,
        population=population,
        population_f=population_f,
        evaluated_x=all_x,
        evaluated_f=all_f,
    )
