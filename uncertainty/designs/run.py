"""Run a design: the optimiser's batches of designs evaluated on an executor, every evaluation kept.

``design`` asks the optimiser (``uncertainty.designs.optimiser.Search``) for a
batch, evaluates the designs of the batch that no earlier run has evaluated
(on any ``concurrent.futures.Executor``, as a study does), tells the optimiser
their criteria and goes on until its budget is spent.  The base design is
analysed beside the first batch.  Since the optimiser is seeded and every evaluation is
deterministic, a rerun asks for the same designs, finds the evaluations done
in ``DIR/evaluations/`` and computes only the missing ones; the executor never
changes a number.

At the end it writes (``write_outputs``) ``DIR/design.nc``, ``DIR/best.toml``,
the figure (``pareto.png`` for several objectives, ``convergence.png`` for
one) and, in ``DIR/best/`` (a study directory), the full analysis of the
chosen designs at the base's alpha-levels and outputs.
"""

import dataclasses
import os
import pathlib
import tempfile
import time
from concurrent.futures import as_completed

import numpy as np

from uncertainty.designs import description as descriptions
from uncertainty.designs import evaluations as evaluation_module
from uncertainty.designs.optimiser import Search
from uncertainty.designs.outputs import DESIGN_ENTRIES, write_outputs
from uncertainty.model.settings import POLISH_BUDGET
from uncertainty.studies import cases as study_cases
from uncertainty.studies.description import format_value
from uncertainty.studies.run import EXECUTOR_THREADS


class DesignFailed(RuntimeError):
    """An evaluation raised an error that is not the design's infeasibility (a bug, or a worker that died)."""


@dataclasses.dataclass(frozen=True)
class DesignOutcome:
    """Everything a design run found; its rows are those of ``design.nc``.

    Attributes
    ----------
    design : uncertainty.designs.description.Design
    rows : tuple of uncertainty.designs.evaluations.Evaluation
        The base design first, then every design the optimiser asked for, in
        order (repeats included).
    origins : tuple of str
        ``"base"`` or ``"optimiser"`` per row.
    batches : tuple of int
        The optimiser's batch (generation) of each row, -1 for the base.
    feasible : numpy.ndarray of bool
        Valid and within every constraint.
    ranks : numpy.ndarray of int
        Pareto rank among the feasible rows (0: the front; -1: infeasible).
    best : int or None
        The row of the chosen design (None when no design is feasible).
    chosen : tuple of int
        The rows analysed in full (the best first; with several objectives
        also the front's best in each objective).
    wall_s : float
    counts : dict
        The optimiser's evaluations ``computed`` here, ``reused`` from an
        earlier run, asked again (``repeat``) and ``refused`` when read.
    """

    design: object
    rows: tuple
    origins: tuple
    batches: tuple
    feasible: object
    ranks: object
    best: object
    chosen: tuple
    wall_s: float
    counts: dict

    @property
    def base(self):
        """The base design's evaluation."""
        return self.rows[0]

    def values(self, row):
        """Variable key -> value of a row (the base's as read off its scenario)."""
        return dict(self.design.base_values) if self.origins[row] == "base" else dict(self.rows[row].values)


def pareto_ranks(objectives, feasible):
    """Non-dominated sorting: rank 0 is the front, rank 1 the front of the rest, ...; -1 for infeasible rows.

    Parameters
    ----------
    objectives : numpy.ndarray
        (designs, objectives), minimised.
    feasible : numpy.ndarray of bool

    Returns
    -------
    numpy.ndarray of int
    """
    objectives = np.asarray(objectives, dtype=float)
    ranks = np.full(len(objectives), -1, dtype=int)
    remaining = [i for i in range(len(objectives)) if feasible[i]]
    rank = 0
    while remaining:
        front = [i for i in remaining
                 if not any(np.all(objectives[j] <= objectives[i]) and np.any(objectives[j] < objectives[i])
                            for j in remaining)]
        ranks[front] = rank
        remaining = [i for i in remaining if i not in front]
        rank += 1
    return ranks


def choose(objectives, ranks, rule="compromise", reference=None):
    """The chosen design of the front, and the designs to analyse in full.

    Parameters
    ----------
    objectives : numpy.ndarray
        (designs, objectives).
    ranks : numpy.ndarray of int
        ``pareto_ranks``.
    rule : str
        ``"compromise"``: with one objective the feasible design of least
        objective; with several, the front design nearest the ideal point (each
        objective's least value on the front) once each objective is divided by
        its magnitude at ``reference`` (the base design: a relative change), or,
        without a usable reference, by its range over the front.  An index
        ``k`` (int): the front's best in objective ``k``.
    reference : numpy.ndarray, optional
        The base design's objectives (None or non-finite when it is infeasible).

    Returns
    -------
    (int or None, tuple of int)
        The chosen row (the first evaluated among equals; None when no design is
        feasible), then the rows to analyse in full: the chosen one first and,
        with several objectives, the front's best in each objective.
    """
    front = np.flatnonzero(ranks == 0)
    if front.size == 0:
        return None, ()
    values = np.asarray(objectives, dtype=float)[front]
    ends = [int(front[np.argmin(values[:, k])]) for k in range(values.shape[1])]
    if not isinstance(rule, str):
        best = ends[int(rule)]
    elif values.shape[1] == 1:
        best = ends[0]
    else:
        low = values.min(axis=0)
        if reference is not None and np.all(np.isfinite(reference)) and np.all(np.asarray(reference) != 0):
            scale = np.abs(np.asarray(reference, dtype=float))
        else:
            scale = np.where(values.max(axis=0) > low, values.max(axis=0) - low, 1.0)
        best = int(front[np.argmin(np.linalg.norm((values - low) / scale, axis=1))])
    return best, tuple(dict.fromkeys([best] + (ends if values.shape[1] > 1 else [])))


def _as_design(design):
    if isinstance(design, descriptions.Design):
        return design
    if isinstance(design, (str, os.PathLike)):
        return descriptions.load(design)
    if isinstance(design, dict):
        return descriptions.from_dict(design)
    raise TypeError(f"design must be a Design, a design file or a dict of design settings, got "
                    f"{type(design).__name__}")


class _Evaluator:
    """Evaluates batches of designs: reuses what this run or an earlier one analysed, runs the rest."""

    def __init__(self, design, store, executor, polish_budget, threads, report):
        self.design, self.store, self.executor = design, store, executor
        self.polish_budget, self.threads, self.report = polish_budget, threads, report
        self.known = {}  # case id -> Evaluation, of this run
        self.seen = set()  # case ids already returned by this run
        self.counts = {"computed": 0, "reused": 0, "repeat": 0, "refused": 0}

    def __call__(self, batch_values, uncounted=0):
        """The ``Evaluation`` of each design of a batch (variable key -> value dicts), analysed together;
        the first ``uncounted`` are not the optimiser's (the base design)."""
        prepared = [evaluation_module.prepare(self.design, values, self.polish_budget) for values in batch_values]
        pending = {}
        for item in prepared:
            if item.case_id is None or item.case_id in self.known or item.case_id in pending:
                continue
            found, _ = self.store.find(item.case_id, item.digest) if self.store is not None else (None, "")
            if found is not None:
                try:
                    self.known[item.case_id] = evaluation_module.read(found, item, self.design.criteria, "reused")
                    continue
                except ValueError:
                    pass  # an unusable directory: computed again and replaced
            pending[item.case_id] = item
        self._compute(pending)
        results = []
        for position, item in enumerate(prepared):
            if item.case_id is None:
                evaluation = evaluation_module.refused(item, self.design.criteria)
            else:
                evaluation = dataclasses.replace(self.known[item.case_id], values=item.values)
                if item.case_id in self.seen:
                    evaluation = dataclasses.replace(evaluation, status="repeat")
                self.seen.add(item.case_id)
            if position >= uncounted:
                self.counts[evaluation.status] += 1
            results.append(evaluation)
        return results

    def _arguments(self, item):
        record = evaluation_module.record_of(item, self.polish_budget)
        return item.scenario, self.polish_budget, record, self.threads

    def _compute(self, pending):
        if not pending:
            return
        outcomes = self._serial(pending) if self.executor is None else self._collected(
            {self.executor.submit(evaluation_module.evaluate, *self._arguments(item)): item
             for item in pending.values()})
        for item, files in outcomes:
            self._keep(item, files)

    def _serial(self, pending):
        for item in pending.values():
            try:
                files = evaluation_module.evaluate(*self._arguments(item))
            except Exception as error:  # reported with the design; a bug's traceback stays chained
                raise DesignFailed(f"the evaluation of {_describe(item.values)}: {type(error).__name__}: "
                                   f"{error}") from error
            yield item, files

    @staticmethod
    def _collected(futures):
        try:
            for future in as_completed(futures):
                error = future.exception()
                if error is not None:
                    for other in futures:
                        other.cancel()
                    raise DesignFailed(f"the evaluation of {_describe(futures[future].values)}: "
                                       f"{type(error).__name__}: {error}") from error
                yield futures[future], future.result()
        finally:
            for future in futures:
                future.cancel()

    def _keep(self, item, files):
        if self.store is not None:
            self.known[item.case_id] = evaluation_module.read(self.store.write(item.case_id, files), item,
                                                              self.design.criteria, "computed")
            return
        with tempfile.TemporaryDirectory(prefix="fivebar-design-") as scratch:
            path = pathlib.Path(scratch)
            for name, content in files.items():
                (path / name).write_bytes(content)
            self.known[item.case_id] = evaluation_module.read(path, item, self.design.criteria, "computed")


def _describe(values):
    if not values:
        return "the base design"
    return ", ".join(f"{key} = {format_value(value)}" for key, value in values.items())


def _values(design, numbers):
    return {item.key: item.value(number) for item, number in zip(design.variables, numbers)}


def design(design, executor=None, *, directory=None, polish_budget=POLISH_BUDGET, threads_per_case=None,
           progress=None, full_analyses=True, case_figures=True):
    """Search the design whose worst case is best: every evaluation an exact fuzzy analysis.

    Parameters
    ----------
    design : uncertainty.designs.description.Design, str, os.PathLike or dict
        A design, a design file (TOML) or the settings of one; checked before anything runs.
    executor : concurrent.futures.Executor, optional
        Evaluates each batch's designs (a ``ProcessPoolExecutor``, a Dask
        client's ``get_executor()``); None evaluates them one after the other here.
    directory : str or os.PathLike, optional
        Where to keep the evaluations and write the results (``write_outputs``):
        new, empty, or the directory of an earlier run of a design, whose
        evaluations are used, not computed again.  Without it nothing is written.
    polish_budget : int
        As in ``uncertainty.analyze``; part of every evaluation's id.
    threads_per_case : int, optional
        Simulation threads of each evaluation (default: this process's when
        serial, 1 on an executor).  The numbers do not depend on it.
    progress : None, bool or callable
        None or True: a line on stderr when it is a terminal; False: nothing; a
        callable gets ``(evaluations done, budget, best objective so far)``.
    full_analyses : bool
        With a directory: analyse the chosen designs in full in ``DIR/best/``.
    case_figures : bool
        Figs. 6-9 in each of ``DIR/best/``'s case directories.

    Returns
    -------
    DesignOutcome

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        A bad design file (before anything runs or is written).
    uncertainty.report.output.OutputError
        A directory that cannot be used (before anything runs or is written).
    DesignFailed
        An evaluation failed for another reason than the design's infeasibility;
        the evaluations finished until then are kept.
    """
    design = _as_design(design)
    if isinstance(polish_budget, bool) or not isinstance(polish_budget, int) or polish_budget < 0:
        raise ValueError(f"polish_budget: expected an integer >= 0, got {polish_budget!r}")
    if threads_per_case is None and executor is not None:
        threads_per_case = EXECUTOR_THREADS
    store = None
    if directory is not None:
        store = study_cases.CaseStore(directory, entries=DESIGN_ENTRIES, required=(evaluation_module.RECORD,),
                                      folder="evaluations", kind="design")
        store.open()
    report = _reporter(progress, design)
    start = time.perf_counter()
    evaluator = _Evaluator(design, store, executor, polish_budget, threads_per_case, report)
    try:
        search = Search(design.variables, len(design.objectives), len(design.constraints) + 1, design.optimiser,
                        design.start())
        base, evaluations, batches, batch = None, [], [], 0
        while search.has_next():
            values = [_values(design, row) for row in search.ask()]
            if base is None:  # the base scenario itself, analysed beside the first batch
                base, *found = evaluator([{}] + values, uncounted=1)
            else:
                found = evaluator(values)
            objectives, constraints = evaluation_module.objectives_and_constraints(found, design)
            search.tell(objectives, constraints)
            evaluations += found
            batches += [batch] * len(found)
            batch += 1
            if report is not None:
                report.batch(search.evaluations, design.optimiser.evaluations, _best_so_far(evaluations, design))
        if base is None:
            base = evaluator([{}], uncounted=1)[0]
    finally:
        if report is not None:
            report.close()
    rows = (base, *evaluations)
    objectives, constraints = evaluation_module.objectives_and_constraints(rows, design)
    feasible = np.all(constraints <= 0.0, axis=1)
    ranks = pareto_ranks(objectives, feasible)
    rule = design.optimiser.choose
    rule = rule if rule == "compromise" else [c.name for c in design.objectives].index(rule)
    best, chosen = choose(objectives, ranks, rule, objectives[0] if feasible[0] else None)
    outcome = DesignOutcome(design, rows, ("base",) + ("optimiser",) * len(evaluations), (-1, *batches), feasible,
                            ranks, best, chosen, time.perf_counter() - start, dict(evaluator.counts))
    if store is not None:
        write_outputs(outcome, store.directory, executor=executor, polish_budget=polish_budget,
                      threads_per_case=threads_per_case, full_analyses=full_analyses, case_figures=case_figures)
    return outcome


def _best_so_far(evaluations, design):
    values = [item.criteria[design.objectives[0].name] for item in evaluations if item.valid
              and all(c.violation(item.criteria[c.name]) <= 0 for c in design.constraints)]
    return min(values) if values else None


class _LineReport:
    """The design's progress on stderr: one line rewritten on a terminal."""

    def __init__(self, design):
        from uncertainty.progress import Progress

        self.progress = Progress()
        self.name = design.objectives[0].name

    def batch(self, done, budget, best):
        shown = "none feasible yet" if best is None else f"best {self.name} {best:.4g}"
        self.progress(f"design, {shown}", min(done, budget), budget)

    def close(self):
        self.progress.close()


class _CallbackReport:
    def __init__(self, callback):
        self.callback = callback

    def batch(self, done, budget, best):
        self.callback(done, budget, best)

    def close(self):
        pass


def _reporter(progress, design):
    if progress is False:
        return None
    if progress is None or progress is True:
        return _LineReport(design)
    if callable(progress):
        return _CallbackReport(progress)
    raise TypeError(f"progress must be None, a bool or a callable, got {type(progress).__name__}")
