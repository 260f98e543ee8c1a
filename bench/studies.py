"""Benchmark of a study: 24 analyses serial, on 2 local processes and on a local Dask cluster of 2 workers.

The study sweeps the controller's bandwidth omega_r (6 values) against the
dispersion of the four friction parameters (4 values, linked) on the paper's
circle shortened to 1 s (one velocity reversal of each joint): 24 cases of a few
seconds each (their cost varies several times over with the number of
simulations the segment search needs).  Every run is the
same ``uncertainty.study`` call, in memory (no case directories, so no figures),
with another executor:

- serial, in this process, its simulations on the usable CPUs (the default);
- serial with 1 simulation thread, the work one case does per core;
- a ``ProcessPoolExecutor`` of 2 processes (spawned), 1 simulation thread per case;
- a Dask ``LocalCluster`` of 2 worker processes, 1 thread each
  (``uncertainty.studies.dask_cluster.local_cluster``, as ``fivebar study --dask-local``),
  through ``Client.get_executor()``, 1 simulation thread per case.

The times include starting the workers (they import the toolkit and load the
compiled kernels from the cache), not building the kernels (done before).
Every run must give the serial run's numbers exactly; the table says so.
"""

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bench import Table
from uncertainty.studies import description as study_description
from uncertainty.studies.dask_cluster import local_cluster
from uncertainty.studies.run import study

N_WORKERS = 2
STUDY = {
    "base": {"trajectory": {"duration": 1.0}},
    "sweep": {"controller.omega_r": [40, 55, 70, 85, 100, 130], "fuzzy.dispersion.v1": [4, 5, 6, 8]},
    "linked": {"fuzzy.dispersion.v2": "fuzzy.dispersion.v1", "fuzzy.dispersion.d1": "fuzzy.dispersion.v1",
               "fuzzy.dispersion.d2": "fuzzy.dispersion.v1"},
}


def _timed(description, executor=None, threads=None):
    start = time.perf_counter()
    dataset = study(description, executor=executor, threads_per_case=threads, progress=False)
    return time.perf_counter() - start, dataset


def _on_processes(description):
    start = time.perf_counter()
    with ProcessPoolExecutor(N_WORKERS, mp_context=multiprocessing.get_context("spawn")) as pool:
        dataset = study(description, executor=pool, threads_per_case=1, progress=False)
    return time.perf_counter() - start, dataset


def _on_dask(description):
    from distributed import Client

    start = time.perf_counter()
    with local_cluster(N_WORKERS) as cluster, Client(cluster) as client:
        dataset = study(description, executor=client.get_executor(), threads_per_case=1, progress=False)
    return time.perf_counter() - start, dataset


def _identical(one, other):
    return all(np.array_equal(one[name].values, other[name].values) for name in ("bounds", "nominal",
                                                                                  "n_simulations"))


def run():
    """Run the four variants of the study; returns the table of wall times and ratios.

    Returns
    -------
    bench.Table
    """
    description = study_description.from_dict(STUDY)
    # Build (or load) every kernel the cases need before anything is timed.
    study(study_description.from_dict({**STUDY, "sweep": {"controller.omega_r": [70],
                                                          "fuzzy.dispersion.v1": [5]}}), progress=False)
    serial_s, serial = _timed(description)
    single_s, single = _timed(description, threads=1)
    processes_s, processes = _on_processes(description)
    dask_s, dask = _on_dask(description)
    case_s = serial.wall_s.values
    table = Table(f"A study of {len(description)} analyses (omega_r x friction dispersion, 1 s of the paper's "
                  f"circle), serial and on {N_WORKERS} workers",
                  ("run", "wall s", "cases / min", "serial / this", "serial 1 thread / this", "numbers"))
    differing = []
    for name, seconds, dataset in (("serial, in this process (default threads)", serial_s, serial),
                                   ("serial, 1 simulation thread", single_s, single),
                                   (f"{N_WORKERS} local processes (ProcessPoolExecutor)", processes_s, processes),
                                   (f"local Dask cluster, {N_WORKERS} workers", dask_s, dask)):
        identical = _identical(serial, dataset)
        if not identical:
            differing.append(name)
        table.add_row(name, f"{seconds:.1f}", f"{60 * len(description) / seconds:.1f}", f"{serial_s / seconds:.2f}",
                      f"{single_s / seconds:.2f}", "identical" if identical else "DIFFERENT")
    table.notes += [
        f"cases: {case_s.min():.1f}-{case_s.max():.1f} s each serially ({case_s.sum():.0f} s in all), "
        f"{int(serial.n_simulations.sum())} simulations",
        "parallel times include starting the workers (spawned processes import the toolkit); the kernels are built "
        "before",
        "numbers: bounds, nominal runs and simulation counts equal to the serial run's, bit for bit" if not differing
        else f"numbers: DIFFERENT from the serial run's (bounds, nominal runs or simulation counts) in: "
             f"{'; '.join(differing)}",
        "reproduce: python -m bench studies",
    ]
    return table
