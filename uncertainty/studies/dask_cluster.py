"""A local Dask cluster whose workers run analyses as fast as a plain process does.

Dask's nanny starts each worker with ``MALLOC_TRIM_THRESHOLD_=65536``
(``distributed.nanny.pre-spawn-environ``), so that idle workers hand memory
back to the system.  Setting any of glibc's malloc variables also switches off
its dynamic mmap threshold: every array above 128 KiB is then mapped afresh
and faulted in page by page.  An analysis allocates such arrays in every batch
of simulations, and on this toolkit's 24-case benchmark study the cases ran
about 25 % slower on such workers than in plain processes.  The cluster made
here leaves glibc's defaults alone.  Workers started by ``dask worker`` on a
cluster can do the same with that configuration key set to null.
"""

import logging

#: The configuration under which the cluster's nannies spawn their workers.
WORKER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


def local_cluster(n_workers, threads_per_worker=1):
    """A ``distributed.LocalCluster`` of worker processes with glibc's malloc defaults.

    Parameters
    ----------
    n_workers : int
    threads_per_worker : int

    Returns
    -------
    distributed.LocalCluster
        No dashboard; logs below ERROR silenced.  Close it (or use it as a
        context manager) when done.
    """
    import dask
    from distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG):  # read by each nanny as it is created
        return LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker, processes=True,
                            dashboard_address=None, silence_logs=logging.ERROR)
