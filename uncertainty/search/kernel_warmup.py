"""Load (or build, the first time) the compiled kernels an analysis needs, saying so when it compiles.

The lane roll-outs and sensitivity kernels of ``uncertainty.simulation.lanes`` and the
IPOPT polish's roll-out are compiled once per configuration and cached
(``uncertainty.simulation.compiled.cache_directory``).  Loading a cached library takes
a fraction of a second; a build takes seconds, during which the analysis would
otherwise look stalled.  ``warm`` runs a builder in a worker thread and, when it
has not finished within ``NOTICE_AFTER_S``, reports ``compiling ...`` through
the analysis' progress callable until it has.  The calling thread only waits
meanwhile, so CasADi is never used from two threads at once.

The sensitivity kernels carry at most ``uncertainty.simulation.sensitivity.DIRECTIONS_PER_PASS``
directions whatever the number of uncertain parameters (full passes of that
many, and one kernel of fewer for the remainder), and the adjoint sweep
(``uncertainty.simulation.adjoint``) differentiates with respect to every parameter at
once, so what is compiled does not grow with them.  ``warm_kernels``
generates the C of every kernel an analysis needs (CasADi, one thread), the
largest first, and starts each compiler as soon as its C is ready, side by
side, one per core.

The polish's library is specialised to the scenario (its reference and
horizon), and an analysis builds it only when it polishes (many never do: the
vertical example's never did), on first use (``BoundPolisher``).  Only when the
kernels to build leave a core idle does ``warm_kernels`` build it beside them.
"""

import collections
import functools
import os
import time
from concurrent.futures import ThreadPoolExecutor, TimeoutError

import numpy as np

from uncertainty.search import native_segments
from uncertainty.search.polish import POLISH_FLAGS, polished_rows, selected_outputs
from uncertainty.simulation import adjoint, lane_source, lanes
from uncertainty.simulation.compiled import library_build
from uncertainty.simulation.sensitivity import pass_widths

#: A build still running after this many seconds is reported as compiling.
NOTICE_AFTER_S = 1.0
#: (label, wall seconds) of the latest ``warm`` calls of this process: the time an analysis waited for its
#: libraries to load or, the first time, to be built (what ``python -m bench compile`` adds up).
WAITS = collections.deque(maxlen=100)


def compile_workers():
    """Compilers run side by side: the CPUs of this machine."""
    return max(1, os.cpu_count() or 1)


def warm(build, label, progress=None):
    """``build()`` in a worker thread; reports ``compiling <label>`` when it takes longer than ``NOTICE_AFTER_S``.

    Returns
    -------
    object
        What ``build`` returns.
    """
    start = time.perf_counter()
    try:
        with ThreadPoolExecutor(1) as pool:
            future = pool.submit(build)
            try:
                return future.result(timeout=NOTICE_AFTER_S)
            except TimeoutError:
                if progress is not None:
                    progress(f"compiling {label} (first run; cached)", 0, 1)
                result = future.result()
                if progress is not None:
                    progress(f"compiling {label} (first run; cached)", 1, 1)
                return result
    finally:
        WAITS.append((label, time.perf_counter() - start))


def kernel_sources(simulator, plant, indices):
    """What an analysis of ``indices`` compiles: (label, sources, load) per kernel, the largest first.

    ``sources()`` returns the library names and C of the kernel (several for
    a sensitivity pass of more directions than one kernel carries,
    ``uncertainty.simulation.lane_source.KERNEL_DIRECTIONS``); ``load()`` loads
    (or builds) it.
    """
    # The analysis' plants differ from the model at most where the nominal one does and in ``indices``:
    # they run that variant (the nominal plant itself maybe a cheaper one); their gradients too.
    nominal = np.asarray(plant)[None]
    variant = str(simulator.variant_rows(nominal, indices)[0])
    used = {str(simulator.variant_rows(nominal)[0]), variant}
    variants = sorted(used, key=lanes.variant_rank, reverse=True)  # the costliest first
    kernels = [(f"the sensitivity kernel ({width} directions)",
                functools.partial(lane_source.sensitivity_sources, width, variant),
                functools.partial(lanes.sensitivity_kernel, width, variant))
               for width in sorted(set(pass_widths(len(indices))), reverse=True)]
    if adjoint.preferred(indices):
        kernels += [(f"the adjoint sweep ({n_seeds} seeds)",
                     lambda n_seeds=n_seeds: [adjoint.adjoint_source(n_seeds, variant)],
                     functools.partial(adjoint.adjoint_kernel, n_seeds, variant)) for n_seeds in adjoint.SEED_COUNTS]
    kernels += [("the roll-out", lambda name=name: [lane_source.rollout_source(name)],
                 functools.partial(lanes.rollout_kernel, name)) for name in variants]
    return kernels


def core_left_free(sizes, workers):
    """Whether builds of these sizes leave a core idle for at least half their time, shared out longest first.

    The sizes of the kernels' C stand for their compile times (gcc compiled 45 to 100 kB of them a second).

    >>> core_left_free([230, 32], 2), core_left_free([340, 151, 121, 99, 39, 31], 2)
    (True, False)
    """
    loads = [0] * workers
    for size in sorted(sizes, reverse=True):
        loads[loads.index(min(loads))] += size
    return min(loads) <= max(loads) / 2


def warm_kernels(simulator, plant, indices, progress=None, polish=False, outputs=None):
    """Load or build the roll-out and sensitivity kernels an analysis of ``indices`` runs.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    plant : ndarray (n_parameters,)
        The nominal plant (the values of the parameters that are not uncertain).
    indices : sequence of int
        The uncertain parameters.
    progress : callable, optional
    polish : bool
        Whether the analysis may polish: when the kernels to build leave a
        core free (`core_left_free`, on `compile_workers` cores), also build
        the library of the IPOPT polish (``uncertainty.search.polish.BoundPolisher``)
        beside them (not load it); else it is built when first needed.
    outputs : sequence of str, optional
        The analysis' outputs (with a torque, the polish's library selects the torques too).
    """
    kernels = kernel_sources(simulator, plant, indices)
    workers = compile_workers()

    def build_and_load():
        # CasADi's code generation in this thread alone; each compiler starts as soon as its C is
        # ready, side by side with the others.
        with ThreadPoolExecutor(workers) as pool:
            builds, sizes = [], {}
            for _, sources, _ in kernels:
                for name, source in sources():
                    if name not in sizes and not lanes.built(name, source):
                        sizes[name] = len(source)
                        builds.append(pool.submit(lanes.prebuild, name, source))
            if not native_segments.built():  # the segment search's small loop (a fraction of a second)
                builds.append(pool.submit(native_segments.prebuild))
            if polish and sizes and core_left_free(list(sizes.values()), workers):
                _, job = library_build(selected_outputs(simulator, plant, indices, polished_rows(outputs)),
                                       with_jacobian=True, flags=POLISH_FLAGS)
                if job is not None:
                    builds.append(pool.submit(job))
            for build in builds:
                build.result()
        return [load() for _, _, load in kernels]

    labels = [label for label, _, _ in kernels] + (["the IPOPT polish"] if polish else [])
    warm(build_and_load, ", ".join(labels), progress)
