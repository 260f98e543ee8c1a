"""Run a study: every case's analysis on an executor, each finished case kept, one labelled dataset.

``study`` takes any ``concurrent.futures.Executor``: a ``ProcessPoolExecutor``,
a Dask ``distributed.Client(...).get_executor()`` (or dask-jobqueue's), or
None to run the cases one after the other in this process.  A case's
analysis is deterministic given its scenario (the seed is part of it), so
the numbers do not depend on the executor, the order the cases finish in or
the threads a worker simulates on.

With a directory, every finished case is written whole into
``DIR/cases/<id>/`` (``uncertainty.studies.cases``) as soon as it arrives, a
rerun computes only the cases that have no directory of their settings yet,
and ``DIR/study.nc`` and ``DIR/study_summary.png`` (with ``DIR/controllers.png``
when the study sweeps ``controller.kind``) are assembled from the case
directories at the end.
"""

import contextlib
import dataclasses
import json
import os
import pathlib
import tempfile
import time
from concurrent.futures import BrokenExecutor, as_completed

from uncertainty.model.settings import POLISH_BUDGET
from uncertainty.simulation.simulate import THREADS_VARIABLE
from uncertainty.studies import cases as study_cases
from uncertainty.studies import description as descriptions
from uncertainty.studies.progress import CaseEvent, StudyProgress

#: Simulation threads of each case's analysis on an executor: its workers already occupy the cores.
EXECUTOR_THREADS = 1
#: The figures of a study directory: the summary always, the comparison of controllers when it sweeps their kind.
SUMMARY_FIGURE = "study_summary.png"
CONTROLLERS_FIGURE = "controllers.png"


class CaseFailed(RuntimeError):
    """A case's analysis raised; the message names the case and the error."""


@dataclasses.dataclass(frozen=True)
class CaseOutcome:
    """What a worker sends back: the result (without a directory) or the files of the case directory."""

    result: object = None
    files: dict = None
    wall_s: float = None


@contextlib.contextmanager
def simulation_threads(n_threads):
    """Fix the threads of the simulators built in the block (``$FIVEBAR_THREADS``); None changes nothing."""
    if n_threads is None:
        yield
        return
    previous = os.environ.get(THREADS_VARIABLE)
    os.environ[THREADS_VARIABLE] = str(int(n_threads))
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(THREADS_VARIABLE, None)
        else:
            os.environ[THREADS_VARIABLE] = previous


def run_case(scenario, polish_budget, n_threads=None, record=None, case_figures=True, magnification=None):
    """One case's analysis, in whatever process the executor chose.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario
    polish_budget : int
    n_threads : int, optional
        Simulation threads (default: as ``uncertainty.simulation.simulate.default_threads``).
    record : dict, optional
        The content of ``case.json``; when given the case directory's files are
        returned (``fivebar analyze``'s, with the figures if ``case_figures``),
        else the result itself.
    case_figures : bool
    magnification : float, optional
        Of Fig. 9's plane view.

    Returns
    -------
    CaseOutcome
    """
    from uncertainty.report import plots
    from uncertainty.report.output import write_result
    from uncertainty.search.analysis import analyze

    with simulation_threads(n_threads):
        result = analyze(scenario, progress=False, polish_budget=polish_budget)
    if record is None:
        return CaseOutcome(result=result, wall_s=result.wall_s)
    with tempfile.TemporaryDirectory(prefix="fivebar-case-") as tmp:
        write_result(result, pathlib.Path(tmp), magnification or plots.DEFAULT_MAGNIFICATION, figures=case_figures)
        files = {path.name: path.read_bytes() for path in sorted(pathlib.Path(tmp).iterdir())}
    files["case.json"] = (json.dumps(record, indent=2, default=descriptions.format_value) + "\n").encode()
    return CaseOutcome(files=files, wall_s=result.wall_s)


def _as_study(study):
    if isinstance(study, descriptions.Study):
        return study
    if isinstance(study, (str, os.PathLike)):
        return descriptions.load(study)
    if isinstance(study, dict):
        return descriptions.from_dict(study)
    raise TypeError(f"study must be a Study, a study file or a dict of study settings, got {type(study).__name__}")


def _reporter(progress):
    if progress is False:
        return None
    if progress is None or progress is True:
        return StudyProgress()
    if callable(progress):
        return progress
    raise TypeError(f"progress must be None, a bool or a callable, got {type(progress).__name__}")


def _message(report, text):
    if report is not None and hasattr(report, "message"):
        report.message(text)


def _record(case, identifier, digest, polish_budget, study):
    return {"case_id": identifier, "key_sha256": digest, "index": case.index, "coordinates": case.coordinates,
            "overrides": case.overrides, "settings": case.settings, "polish_budget": polish_budget,
            "source_sha256": study_cases.source_fingerprint(), "versions": study_cases.computing_versions(),
            "study_file": study.source}


def _positive_int(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return value


def study(study, executor=None, *, directory=None, polish_budget=POLISH_BUDGET, threads_per_case=None,
          case_figures=True, magnification=None, progress=None):
    """Run the analysis of every case of a study and stack the bounds in one labelled dataset.

    Parameters
    ----------
    study : uncertainty.studies.description.Study, str, os.PathLike or dict
        A study, a study file (TOML) or the settings of one
        (``uncertainty.studies.description.from_dict``); every case is validated
        before any runs.
    executor : concurrent.futures.Executor, optional
        Runs the cases, e.g. a ``ProcessPoolExecutor`` or a Dask client's
        ``get_executor()``; None runs them one after the other in this process.
        It is not shut down.
    directory : str or os.PathLike, optional
        Where to keep the cases (``cases/<id>/``, each as ``fivebar analyze``
        writes it), ``study.nc`` and the figures (``study_figures``): new, empty, or the
        directory of an earlier run, whose finished cases are used and not
        computed again.  Without it nothing is written.
    polish_budget : int
        As in ``uncertainty.analyze``; part of every case's id.
    threads_per_case : int, optional
        Simulation threads of each case's analysis.  Default: those of this
        process when serial; 1 on an executor, whose workers already occupy the
        cores.  The numbers do not depend on it.
    case_figures : bool
        Write Figs. 6-9 into each case directory (as ``fivebar analyze``); they
        cost more than a short case's analysis.
    magnification : float, optional
        Of Fig. 9's plane view.
    progress : None, bool or callable
        None or True: a ``StudyProgress`` on stderr (one line on a terminal,
        one log line per case otherwise); False: nothing; a callable gets a
        ``uncertainty.studies.progress.CaseEvent`` per case.

    Returns
    -------
    xarray.Dataset
        ``bounds`` (case, output, alpha, t, bound), the swept keys as
        coordinates along ``case``, ``n_simulations``, ``wall_s``, ``seed`` and
        ``settings`` per case, and the provenance as attributes
        (``uncertainty.report.xarray_io.study_dataset``).

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        A bad study (before anything runs or is written).
    uncertainty.report.output.OutputError
        A directory that cannot be used (before anything runs or is written).
    CaseFailed
        A case's analysis failed; the cases finished until then are kept.
    """
    study = _as_study(study)
    polish_budget = _positive_int("polish_budget", polish_budget, 0)
    if threads_per_case is not None:
        threads_per_case = _positive_int("threads_per_case", threads_per_case, 1)
    elif executor is not None:
        threads_per_case = EXECUTOR_THREADS
    report = _reporter(progress)
    digests = [study_cases.key_digest(case, polish_budget) for case in study.cases]
    identifiers = [study_cases.case_id(digest) for digest in digests]
    store = study_cases.CaseStore(directory) if directory is not None else None
    start = time.perf_counter()
    try:
        outcomes = _run(study, store, digests, identifiers, executor, polish_budget, threads_per_case,
                        case_figures, magnification, report, start)
        dataset = _assemble(study, store, identifiers, outcomes, polish_budget, executor)
        if store is not None:
            _write_study_files(dataset, store)
    finally:
        if report is not None and hasattr(report, "close"):
            report.close()
    return dataset


def _run(study, store, digests, identifiers, executor, polish_budget, threads, case_figures, magnification,
         report, start):
    """Reuse or compute every case; returns {index: dataset} of the cases computed without a directory."""
    total = len(study.cases)
    pending, notes, done = [], {}, 0
    if store is not None:
        store.open()
        strays = store.strays(identifiers)
        if strays:
            _message(report, f"{len(strays)} case directories in {store.cases} are not cases of this study (other "
                             f"settings or code); left as they are")
    found_done = []
    for case, identifier, digest in zip(study.cases, identifiers, digests):
        found, why = store.find(identifier, digest) if store is not None else (None, "")
        if found is None:
            pending.append(case)
            notes[case.index] = why
        else:
            found_done.append((case, found))
    if report is not None and hasattr(report, "begin"):
        report.begin(total, len(pending), "this process" if executor is None else type(executor).__name__)
    for case, found in found_done:
        done += 1
        if report is not None:
            report(CaseEvent(case, "reused", done, total, 0, 0, time.perf_counter() - start, directory=found))
    outcomes = {}
    computed, failure = 0, None
    compute_start = time.perf_counter()
    for case, outcome, error in _outcomes(pending, study, store, digests, identifiers, executor, polish_budget,
                                          threads, case_figures, magnification):
        if error is not None:
            failure = failure or (case, error)
            continue
        path = None
        if store is not None:
            path = store.write(identifiers[case.index], outcome.files)
        else:
            outcomes[case.index] = outcome.result.to_xarray()  # the bounds only, not the arguments
        done += 1
        computed += 1
        elapsed = time.perf_counter() - compute_start
        left = elapsed / computed * (len(pending) - computed)
        if report is not None:
            report(CaseEvent(case, "computed", done, total, computed, len(pending), time.perf_counter() - start,
                             left_s=left, wall_s=outcome.wall_s, directory=path, note=notes.get(case.index, "")))
    if failure is not None:
        case, error = failure
        kept = (f"; the {done} finished case{'s are' if done != 1 else ' is'} kept in {store.cases}"
                if store is not None and done else "")
        if isinstance(error, BrokenExecutor):
            # The pool fails every case it holds; the one that died may be any that was running.
            raise CaseFailed(f"{case.label} or a case running beside it: a worker process died abruptly (killed, "
                             f"e.g. by the out-of-memory killer){kept}") from error
        raise CaseFailed(f"{case.label}: {type(error).__name__}: {error}{kept}") from error
    return outcomes


def _outcomes(pending, study, store, digests, identifiers, executor, polish_budget, threads, case_figures,
              magnification):
    """Yield (case, outcome, None) per finished case, or (case, None, error) for a case that failed.

    Serially, the first failure ends the run.  On an executor a failure cancels
    the cases not started yet; those already running are still collected.
    """
    def arguments(case):
        record = None
        if store is not None:
            record = _record(case, identifiers[case.index], digests[case.index], polish_budget, study)
        return (case.scenario, polish_budget, threads, record, case_figures, magnification)

    if executor is None:
        for case in pending:
            try:
                outcome = run_case(*arguments(case))
            except Exception as error:  # reported with the case; a bug's traceback stays chained
                yield case, None, error
                return
            yield case, outcome, None
        return
    futures = {executor.submit(run_case, *arguments(case)): case for case in pending}
    try:
        for future in as_completed(futures):
            if future.cancelled():
                continue
            error = future.exception()
            if error is not None:
                for other in futures:
                    other.cancel()
            yield futures[future], (None if error is not None else future.result()), error
    finally:
        for future in futures:
            future.cancel()


def provenance(polish_budget, executor):
    """The attributes that say how a study was computed (package versions, toolkit commit, settings)."""
    from uncertainty.report import xarray_io

    commit = study_cases.toolkit_commit()
    return {"versions": xarray_io.package_versions(),
            "toolkit_commit": commit["commit"] if commit else "unknown (not a git checkout)",
            "toolkit_modified": int(commit["modified"]) if commit else -1,
            "toolkit_source_sha256": study_cases.source_fingerprint(),
            "polish_budget": int(polish_budget),
            "executor": "serial, in one process" if executor is None else type(executor).__name__}


def _assemble(study, store, identifiers, outcomes, polish_budget, executor):
    from uncertainty.report import xarray_io

    datasets = []
    for case, identifier in zip(study.cases, identifiers):
        if store is not None:
            datasets.append(xarray_io.read_netcdf(store.path(identifier) / "envelope.nc"))
        else:
            datasets.append(outcomes[case.index])
    return xarray_io.study_dataset(study, datasets, identifiers, provenance(polish_budget, executor))


def study_figures(study):
    """The file names of the figures a study's directory gets beside ``study.nc``, in the order they are written.

    Parameters
    ----------
    study : uncertainty.studies.description.Study

    Returns
    -------
    tuple of str
        ``study_summary.png``, and ``controllers.png`` when the study sweeps
        ``controller.kind`` (``uncertainty.report.controller_plots``).
    """
    from uncertainty.report import controller_plots

    return (SUMMARY_FIGURE,) + ((CONTROLLERS_FIGURE,) if controller_plots.sweeps_kind(study.keys) else ())


def _write_study_files(dataset, store):
    from uncertainty.report import controller_plots, study_plots, xarray_io
    from uncertainty.report.files import write_file_whole
    from uncertainty.report.output import interrupts_deferred

    figures = {SUMMARY_FIGURE: study_plots.summary(dataset)}
    if controller_plots.sweeps_kind(json.loads(dataset.attrs["swept_keys"])):
        figures[CONTROLLERS_FIGURE] = controller_plots.comparison(dataset)
    try:
        with interrupts_deferred():
            xarray_io.write_netcdf(dataset, store.directory / "study.nc")
            for name, figure in figures.items():
                write_file_whole(store.directory / name,
                                 lambda partial, figure=figure: figure.savefig(partial, dpi=130, format="png"))
            if CONTROLLERS_FIGURE not in figures:
                # An earlier study of another sweep in this directory: its comparison is not of this study.nc.
                with contextlib.suppress(FileNotFoundError):
                    (store.directory / CONTROLLERS_FIGURE).unlink()
    finally:
        for figure in figures.values():
            study_plots.plt.close(figure)
