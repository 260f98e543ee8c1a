"""The search of a design: pymoo's algorithms, asked for batches of designs and told their criteria.

``[optimiser]`` of a design file::

    algorithm = "auto"     # "pattern_search" | "ga" | "nsga2"; auto: pattern search for one objective over
                           # intervals only, a genetic algorithm for one objective with choices, NSGA-II for several
    evaluations = 40       # designs the optimiser may ask for (repeats included; a repeat is not analysed again)
    population = 10        # of the genetic algorithms (ga, nsga2)
    seed = 1               # the same seed gives the same designs, serial or parallel
    resolution = 1e-3      # pattern search: stop when its step is below this fraction of every interval

Why these: one objective over a few intervals is smooth in practice (the worst
case of a tracking error over the gains), and Hooke and Jeeves' pattern search
converges to within its step on a budget of tens of analyses where a
population method spends the budget sampling.  Choices (a controller's kind)
and several objectives need a population: pymoo's GA and NSGA-II, whose
choices are indices rounded by a repair.  Every algorithm is seeded; the
initial population (or pattern search's start) is the base design when it lies
within the variables, the rest a Latin hypercube sample.
"""

import dataclasses

import numpy as np

from uncertainty.designs.variables import Choice
from uncertainty.model.scenario import ScenarioError

ALGORITHMS = ("auto", "pattern_search", "ga", "nsga2")
OPTIMISER_KEYS = ("algorithm", "evaluations", "population", "seed", "resolution", "choose")
EVALUATIONS = 40
POPULATION = 10
SEED = 1
RESOLUTION = 1e-3


@dataclasses.dataclass(frozen=True)
class OptimiserSettings:
    """``[optimiser]``, checked; ``algorithm`` is resolved (never "auto")."""

    algorithm: str
    evaluations: int = EVALUATIONS
    population: int = POPULATION
    seed: int = SEED
    resolution: float = RESOLUTION
    choose: str = "compromise"

    def to_dict(self):
        """The settings as their design-file table."""
        return dataclasses.asdict(self)


def _integer(key, value, minimum):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ScenarioError(f"optimiser.{key}: expected a whole number >= {minimum}, got {value!r}")
    return value


def settings(table, variables, objective_names):
    """The optimiser's settings of a ``[optimiser]`` table.

    Parameters
    ----------
    table : dict
    variables : tuple of Interval or Choice
    objective_names : tuple of str

    Returns
    -------
    OptimiserSettings

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        Naming the key: unknown, of a wrong type or value, or an algorithm that
        cannot search these variables and objectives.
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"optimiser: expected a table, got {table!r}")
    unknown = sorted(set(table) - set(OPTIMISER_KEYS))
    if unknown:
        raise ScenarioError(f"optimiser.{unknown[0]}: unknown key; allowed: {', '.join(OPTIMISER_KEYS)}")
    algorithm = table.get("algorithm", "auto")
    if algorithm not in ALGORITHMS:
        raise ScenarioError(f"optimiser.algorithm: unknown algorithm {algorithm!r}; known: {', '.join(ALGORITHMS)}")
    n_objectives = len(objective_names)
    has_choices = any(isinstance(item, Choice) for item in variables)
    if algorithm == "auto":
        algorithm = "nsga2" if n_objectives > 1 else "ga" if has_choices else "pattern_search"
    if algorithm == "pattern_search" and (has_choices or n_objectives > 1):
        why = "a choice among [variables]" if has_choices else "several objectives"
        raise ScenarioError(f"optimiser.algorithm: pattern_search searches intervals for one objective; this design "
                            f"has {why}: use \"ga\" or \"nsga2\"")
    if algorithm == "ga" and n_objectives > 1:
        raise ScenarioError("optimiser.algorithm: ga minimises one objective; this design has "
                            f"{n_objectives}: use \"nsga2\"")
    evaluations = _integer("evaluations", table.get("evaluations", EVALUATIONS), 1)
    population = _integer("population", table.get("population", POPULATION), 2)
    seed = _integer("seed", table.get("seed", SEED), 0)
    resolution = table.get("resolution", RESOLUTION)
    if isinstance(resolution, bool) or not isinstance(resolution, (int, float)) or not 0 < resolution < 1:
        raise ScenarioError(f"optimiser.resolution: expected a number in (0, 1) (a fraction of each interval), got "
                            f"{resolution!r}")
    choose = table.get("choose", "compromise")
    if choose != "compromise" and choose not in objective_names:
        raise ScenarioError(f"optimiser.choose: expected \"compromise\" or the name of an objective "
                            f"({', '.join(objective_names)}), got {choose!r}")
    return OptimiserSettings(algorithm, evaluations, population, seed, float(resolution), choose)


def _pattern_search_class():
    from pymoo.algorithms.soo.nonconvex.pattern import PatternSearch, exploration_move, pattern_move
    from pymoo.core.population import Population
    from pymoo.core.replacement import is_better

    class SeededPatternSearch(PatternSearch):
        """pymoo's Hooke and Jeeves search with its exploration order drawn from the algorithm's seeded
        random state (pymoo 0.6.2 draws it from a fresh unseeded one, so two runs could differ)."""

        def _next(self):
            if not is_better(self._explr, self._center):
                self.n_not_improved += 1
                self._rho = self.init_rho ** self.n_not_improved
                self._explr = yield from exploration_move(self.problem, self._center, self._sign, self._delta,
                                                          self._rho, random_state=self.random_state)
            else:
                self._direction = self._explr.X - self._center.X
                self._center = self._explr
                self._trial = yield pattern_move(self.problem, self._center, self._direction, self.step_size)
                self._sign = np.where(np.sign(self._direction) == 0, -1.0, np.sign(self._direction))
                self._explr = yield from exploration_move(self.problem, self._trial, self._sign, self._delta,
                                                          self._rho, random_state=self.random_state)
            self.pop = Population.create(self._center, self._explr)

        @property
        def step(self):
            """The current exploration step of each variable (None before the first)."""
            return None if self._delta is None else self._rho * self._delta

    return SeededPatternSearch


def _round_choices_repair(columns):
    from pymoo.core.repair import Repair

    class RoundChoices(Repair):
        """Rounds the choices' numbers to whole indices, so that one design has one number."""

        def _do(self, problem, X, **kwargs):
            X = np.array(X, dtype=float)
            X[:, columns] = np.rint(X[:, columns])
            return X

    return RoundChoices()


class Search:
    """A seeded pymoo algorithm over the variables' numbers, asked and told batch by batch.

    Parameters
    ----------
    variables : tuple of Interval or Choice
    n_objectives, n_constraints : int
        ``n_constraints`` counts every inequality the optimiser sees (the
        design's constraints and the validity of its scenario).
    settings : OptimiserSettings
    start : numpy.ndarray or None
        The base design's numbers, when they lie within the variables.
    """

    def __init__(self, variables, n_objectives, n_constraints, settings, start=None):
        from pymoo.core.problem import Problem
        from pymoo.operators.sampling.lhs import LatinHypercubeSampling
        from pymoo.termination.max_eval import MaximumFunctionCallTermination

        self.variables, self.settings = variables, settings
        lower = np.array([item.bounds[0] for item in variables])
        upper = np.array([item.bounds[1] for item in variables])
        self.problem = Problem(n_var=len(variables), n_obj=n_objectives, n_ieq_constr=n_constraints, xl=lower,
                               xu=upper)
        columns = [i for i, item in enumerate(variables) if isinstance(item, Choice)]
        if settings.algorithm == "pattern_search":
            x0 = start if start is not None else (lower + upper) / 2
            self.algorithm = _pattern_search_class()(x0=np.asarray(x0, dtype=float))
            self.resolution = settings.resolution * (upper - lower)
        else:
            from pymoo.algorithms.moo.nsga2 import NSGA2
            from pymoo.algorithms.soo.nonconvex.ga import GA

            n_sampled = settings.population - (start is not None)
            sample = LatinHypercubeSampling().do(self.problem, n_sampled,
                                                 random_state=np.random.default_rng(settings.seed)).get("X")
            initial = np.vstack([np.asarray(start, dtype=float)[None, :], sample]) if start is not None else sample
            initial[:, columns] = np.rint(initial[:, columns])
            kind = NSGA2 if settings.algorithm == "nsga2" else GA
            self.algorithm = kind(pop_size=settings.population, sampling=initial,
                                  repair=_round_choices_repair(columns), eliminate_duplicates=True)
            self.resolution = None
        self.algorithm.setup(self.problem, termination=MaximumFunctionCallTermination(settings.evaluations),
                             seed=settings.seed, verbose=False)
        self._asked = None

    @property
    def evaluations(self):
        """Designs asked for and told so far."""
        return self.algorithm.evaluator.n_eval

    def has_next(self):
        """Whether the optimiser asks for more: budget left and, for pattern search, a step above the resolution."""
        if self.evaluations >= self.settings.evaluations or not self.algorithm.has_next():
            return False  # the budget is checked here too: pymoo's local searches overrun their termination
        step = getattr(self.algorithm, "step", None)
        return not (self.resolution is not None and step is not None and np.all(step < self.resolution))

    def ask(self):
        """The next batch of designs: an array (designs x variables) of the variables' numbers."""
        from pymoo.core.population import Population

        self._asked = self.algorithm.ask()
        batch = self._asked if isinstance(self._asked, Population) else Population.create(self._asked)
        self._batch = batch
        return np.atleast_2d(np.asarray(batch.get("X"), dtype=float))

    def tell(self, objectives, constraints):
        """Tell the asked batch its objectives (designs x objectives) and constraints (<= 0 when met)."""
        from pymoo.problems.static import StaticProblem

        static = StaticProblem(self.problem, F=np.asarray(objectives, dtype=float),
                               G=np.asarray(constraints, dtype=float))
        self.algorithm.evaluator.eval(static, self._batch)
        self.algorithm.tell(infills=self._asked)
        self._asked = self._batch = None
