"""Load (or build, the first time) the compiled kernels an analysis needs, saying so when it compiles.

The lane roll-outs and sensitivity kernels of ``uncertainty.simulation.lanes`` and the
IPOPT polish's roll-out are compiled once per configuration and cached
(``uncertainty.simulation.compiled.cache_directory``).  Loading a cached library takes
a fraction of a second; a build takes seconds to a minute, during which the
analysis would otherwise look stalled.  ``warm`` runs a builder in a worker
thread and, when it has not finished within ``NOTICE_AFTER_S``, reports
``compiling ...`` through the analysis' progress callable until it has.  The
calling thread only waits meanwhile, so CasADi is never used from two
threads at once.

The sensitivity kernels carry at most ``uncertainty.simulation.sensitivity.DIRECTIONS_PER_PASS``
directions whatever the number of uncertain parameters (full passes of that
many, and one kernel of fewer for the remainder), and the adjoint sweep
(``uncertainty.simulation.adjoint``) differentiates with respect to every parameter at
once, so what is compiled does not grow with them.  ``warm_kernels``
generates the C of every kernel an analysis needs (CasADi, one thread), then
runs the compilers side by side, one per core.
"""

import functools
import os
from concurrent.futures import ThreadPoolExecutor, TimeoutError

import numpy as np

from uncertainty.search.polish import selected_outputs
from uncertainty.simulation import adjoint, lanes
from uncertainty.simulation.compiled import library_build
from uncertainty.simulation.sensitivity import pass_widths

#: A build still running after this many seconds is reported as compiling.
NOTICE_AFTER_S = 1.0


def warm(build, label, progress=None):
    """``build()`` in a worker thread; reports ``compiling <label>`` when it takes longer than ``NOTICE_AFTER_S``.

    Returns
    -------
    object
        What ``build`` returns.
    """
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


def warm_kernels(simulator, plant, indices, progress=None, polish=False):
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
        When some kernel has to be built, also build the library of the IPOPT
        polish (``uncertainty.search.polish.BoundPolisher``) beside them (not load it).
    """
    # The analysis' plants differ from the model at most where the nominal one does and in ``indices``:
    # they run that variant (the nominal plant itself maybe a cheaper one); their gradients too.
    nominal = np.asarray(plant)[None]
    variant = str(simulator.variant_rows(nominal, indices)[0])
    variants = sorted({str(simulator.variant_rows(nominal)[0]), variant})
    # Largest first: their compilers start first (the 4-direction kernel alone takes gcc about 40 s).
    kernels = [(f"the sensitivity kernel ({width} directions)",
                functools.partial(lanes.sensitivity_source, width, variant),
                functools.partial(lanes.sensitivity_kernel, width, variant))
               for width in sorted(set(pass_widths(len(indices))), reverse=True)]
    if adjoint.preferred(indices):
        kernels += [(f"the adjoint sweep ({n_seeds} seeds)",
                     functools.partial(adjoint.adjoint_source, n_seeds, variant),
                     functools.partial(adjoint.adjoint_kernel, n_seeds, variant)) for n_seeds in adjoint.SEED_COUNTS]
    kernels += [("the roll-out", functools.partial(lanes.rollout_source, name),
                 functools.partial(lanes.rollout_kernel, name)) for name in variants]

    def build_and_load():
        # CasADi's code generation in this thread alone; each compiler starts as soon as its C is
        # ready, side by side with the others.
        with ThreadPoolExecutor(max(1, os.cpu_count() or 1)) as pool:
            builds = []
            for _, source, _ in kernels:
                named = source()
                if not lanes.built(*named):
                    builds.append(pool.submit(lanes.prebuild, *named))
            if polish and builds:  # a first run: the polish's build too (else it is found, or built, when needed)
                _, job = library_build(selected_outputs(simulator, plant, indices), with_jacobian=True)
                if job is not None:
                    builds.append(pool.submit(job))
            for build in builds:
                build.result()
        return [load() for _, _, load in kernels]

    labels = [label for label, _, _ in kernels] + (["the IPOPT polish"] if polish else [])
    warm(build_and_load, ", ".join(labels), progress)
