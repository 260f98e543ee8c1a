"""``fivebar study``: many analyses (a sweep or a list of cases) on local processes or a Dask cluster.

``fivebar study STUDY.toml --out DIR`` validates every case, then runs the
cases that ``DIR`` does not hold yet on ``--workers N`` local processes (the
number of usable CPUs by default), a local Dask cluster (``--dask-local N``)
or a running Dask scheduler (``--scheduler ADDRESS``), keeping each finished
case in ``DIR/cases/<id>/``; rerunning the command computes only the missing
cases.  At the end it writes ``DIR/study.nc`` and ``DIR/study_summary.png``, and
``DIR/controllers.png`` when the study sweeps ``controller.kind``.
The studies' machinery is imported when the command runs.
"""

import argparse
import contextlib
import signal
import sys
import time

from uncertainty import interrupts
from uncertainty.cli.arguments import non_negative_int
from uncertainty.model.settings import POLISH_BUDGET
from uncertainty.report.magnification import DEFAULT_MAGNIFICATION, check_magnification


def positive_int(text):
    """``argparse`` type: an integer >= 1."""
    value = non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_executor_arguments(parser, what):
    """``--workers | --dask-local | --scheduler``, ``--threads-per-case`` and ``--polish-budget``.

    ``what`` names what the workers run (``"cases"``, ``"evaluations"``).
    """
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, metavar="N",
                       help=f"local worker processes (default: the number of usable CPUs; 1 runs the {what} one "
                            f"after the other in this process)")
    where.add_argument("--dask-local", type=positive_int, metavar="N",
                       help="run on a local Dask cluster of N worker processes")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on the Dask cluster of this scheduler (e.g. tcp://10.0.0.5:8786); its workers "
                            "need fivebar-fuzzy installed")
    parser.add_argument("--threads-per-case", type=positive_int, metavar="N",
                        help="simulation threads of each case (default: the usable CPUs divided among the local "
                             "workers; 1 per case on a --scheduler's workers); the numbers do not depend on it")
    parser.add_argument("--polish-budget", type=non_negative_int, default=POLISH_BUDGET, metavar="N",
                        help=f"as for fivebar analyze (default {POLISH_BUDGET}); part of each case's id")


def add_parser(commands):
    """Register the ``study`` sub-command."""
    parser = commands.add_parser(
        "study", help="many analyses (a sweep or a list of cases), resumable: study.nc",
        description="Run the fuzzy analysis of every case of a study (a base scenario and a [sweep] or "
                    "[[cases]] of dotted keys) on local processes or a Dask cluster; each finished case is kept "
                    "in DIR/cases/<id>/, a rerun computes only the missing cases, and DIR/study.nc holds all "
                    "bounds (dimensions case, output, alpha, t, bound; the swept keys as coordinates of case), "
                    "DIR/study_summary.png their peak widths and, when the study sweeps controller.kind, "
                    "DIR/controllers.png the envelopes of the kinds side by side.")
    parser.add_argument("study_file", metavar="STUDY.toml", help="the study file (see the README)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="the study's directory: new, empty, or that of an earlier run of a study (whose "
                             "finished cases are used, not computed again)")
    add_executor_arguments(parser, "cases")
    parser.add_argument("--no-case-figures", action="store_true",
                        help="write each case directory without Figs. 6-9 (they cost more than a short case)")
    parser.add_argument("--magnification", type=float, default=DEFAULT_MAGNIFICATION,
                        help=f"of Fig. 9's plane view in the case directories (default {DEFAULT_MAGNIFICATION:g})")
    parser.add_argument("--quiet", action="store_true",
                        help="print nothing on stdout and no progress (errors still go to stderr)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress line or case log lines on stderr")
    parser.set_defaults(run=run)


def ignore_interrupts():
    """Initializer of local worker processes: Ctrl-C goes to the command, which stops the workers itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _interrupts_ignored():
    """Ignore Ctrl-C while the block starts processes, which keep ignoring it (it stays ignored across exec)."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _quiet_cancelled_futures():
    """Python 3.11's pool manager thread raises ``InvalidStateError`` when it fails the futures we cancelled
    (fixed in 3.12); keep that traceback off the terminal of a command that is stopping anyway."""
    import threading
    from concurrent.futures import InvalidStateError

    previous = threading.excepthook

    def hook(arguments):
        if not issubclass(arguments.exc_type, InvalidStateError):
            previous(arguments)

    threading.excepthook = hook


def _stop_pool(pool):
    """Stop a process pool now: cancel the cases not started, end the workers running the others."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())
    if sys.version_info < (3, 12):
        _quiet_cancelled_futures()
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()


@contextlib.contextmanager
def executor_of(args):
    """The executor the arguments ask for, and the simulation threads per case: (executor or None, threads)."""
    from uncertainty.simulation.simulate import default_threads

    cores = default_threads()
    if args.scheduler or args.dask_local:
        from distributed import Client

        from uncertainty.studies.dask_cluster import local_cluster

        if args.scheduler:
            client, cluster, threads = Client(args.scheduler), None, args.threads_per_case or 1
        else:
            with _interrupts_ignored():  # inherited by the worker processes: Ctrl-C goes to the command
                cluster = local_cluster(args.dask_local)
            client = Client(cluster)
            threads = args.threads_per_case or max(1, cores // args.dask_local)
        try:
            yield client.get_executor(), threads
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return
    workers = args.workers or cores
    if workers == 1:
        yield None, args.threads_per_case
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=ignore_interrupts)
    try:
        yield pool, args.threads_per_case or max(1, cores // workers)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


class _Counting:
    """Passes events on to a reporter (if any) and counts the cases computed and found done."""

    def __init__(self, reporter):
        self.reporter = reporter
        self.counts = {"computed": 0, "reused": 0}

    def __call__(self, event):
        self.counts[event.status] += 1
        if self.reporter is not None:
            self.reporter(event)

    def begin(self, total, to_compute, where):
        if self.reporter is not None:
            self.reporter.begin(total, to_compute, where)

    def message(self, text):
        if self.reporter is not None:
            self.reporter.message(text)

    def close(self):
        if self.reporter is not None:
            self.reporter.close()


def run(args):
    """Validate the study and the directory, run the missing cases, write study.nc and the summary figure."""
    from uncertainty.studies import description as descriptions
    from uncertainty.studies.cases import CaseStore
    from uncertainty.studies.progress import StudyProgress

    start = time.perf_counter()
    description = descriptions.load(args.study_file)
    check_magnification(args.magnification)
    CaseStore(args.out)  # checked before any worker starts; nothing is written yet
    from uncertainty.studies.run import CaseFailed, study, study_figures  # after every refusal: it loads the analysis
    interrupts.checkpoint()  # a Ctrl-C while CasADi built its expressions may have been swallowed
    counting = _Counting(None if args.quiet or args.no_progress else StudyProgress())
    with executor_of(args) as (executor, threads):
        try:
            dataset = study(description, executor, directory=args.out, polish_budget=args.polish_budget,
                            threads_per_case=threads, case_figures=not args.no_case_figures,
                            magnification=args.magnification, progress=counting)
        except CaseFailed as error:
            print(f"fivebar study: error: {error}", file=sys.stderr)
            return 1
    if not args.quiet:
        print(f"{len(description)} cases: {counting.counts['computed']} computed, {counting.counts['reused']} "
              f"found done; {dataset.sizes['output']} outputs x {dataset.sizes['alpha']} alpha-levels x "
              f"{dataset.sizes['t']} instants each; {time.perf_counter() - start:.1f} s")
        written = [f"{args.out}/{name}" for name in ("study.nc", *study_figures(description))]
        print(f"wrote {', '.join(written)} and {args.out}/cases/ (one directory per case)")
    return 0
