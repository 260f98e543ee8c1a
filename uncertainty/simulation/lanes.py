"""Closed-loop RK4 roll-outs of several plants at once, one plant per SIMD lane: building and calling the kernels.

``uncertainty.simulation.lane_source`` writes the C of a lane kernel (CasADi's
straight-line code of the step and the outputs, run for ``WIDTH`` plants in the
iterations of one ``#pragma omp simd`` loop, and a driver that loops over the
steps of one block of ``WIDTH`` plants and writes every instant straight into
the caller's (n_runs, width, n_instants) arrays).  This module compiles it into
the cache and calls it.

Built with ``-march=native`` and the SIMD variants of sin, cos, tanh of glibc's
libmvec, the loop runs as vector code.  Every lane executes the very same
instructions, so a run does not depend on its lane, its block's other plants,
the batch or the threads: the loop's trip count is exactly ``WIDTH``, so there
is no scalar prologue or epilogue, and a library whose code still calls scalar
sin, cos or tanh, or SIMD variants of two widths, is rejected (``build_kernel``
checks its imports).  Results differ from the scalar roll-outs of
``uncertainty.simulation.compiled`` only by the last bits of libmvec's functions (no
fused multiply-adds).  Without libmvec (or the SIMD variant of a function), a
compiler that takes ``-march=native`` or code that vectorises, the same source
builds as portable scalar code (with a warning), whose results equal the scalar
roll-outs' bit for bit.
"""

import ctypes
import functools
import hashlib
import os
import pathlib
import platform
import re
import subprocess
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np

from generated import fivebar
from uncertainty.simulation.compiled import build_lock, cache_directory, compiler, remove_quietly, write_whole
from uncertainty.simulation.lane_source import (
    _SIMD_MATH,
    WIDTH,
    kernel_source,
    kernel_widths,
    rollout_source,
    sensitivity_source,
)

#: Vector build: AVX-512 (or whatever the machine has) and libmvec's SIMD math.  -O1: a kernel is one
#: straight-line loop body, which -O1 vectorises (``omp simd``) as -O3 does; with --param
#: lra-max-considered-reload-pseudos=100 (default 500), which cuts the register allocator's search for
#: spills, quadratic in the live values of such a body (24.7 s of the 33 s of the general variant's
#: 4-direction sensitivity kernel), the sensitivity kernels and adjoint sweeps compile in 0.4 to 0.6 of
#: -O3's time (the payload variant's 4-direction sensitivity kernel in 4.4 s instead of 8.9 s) and run
#: within 3 % of it, with the same bits (the adjoint sweep's small driver asks for -O3 itself).
#: -fno-builtin-sin/cos:
#: GCC would otherwise fuse sin and cos into sincos, which has no SIMD declaration.  -ffp-contract=off:
#: no fused multiply-adds (they cost no measurable time here), so that the vector and portable builds and
#: the scalar roll-outs of uncertainty.simulation.compiled differ only by libmvec's last bits.  -fno-trapping-math:
#: without AVX-512's masked instructions GCC will not if-convert a branch of CasADi's selects that holds a
#: division ("could trap"), so AVX2 machines got no vector code; it only lets both sides of a select be
#: computed (no value changes).  -z defs: a SIMD variant missing from this glibc fails the build (and falls
#: back), not the loading.  -fno-tree-loop-im: GCC 12 will not vectorise a select whose condition and value
#: are both lane-invariant once loop-invariant motion has moved them apart (the feed-forward law's friction
#: at the reference velocity); the loop runs once per block of W lanes, so there is nothing to hoist.
VECTOR_FLAGS = ("-O1", "-fno-tree-loop-im", "--param=lra-max-considered-reload-pseudos=100", "-march=native",
                "-mprefer-vector-width=512", "-fopenmp-simd", "-fno-math-errno", "-fno-trapping-math",
                "-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos", "-DFIVEBAR_SIMD_MATH", "-fPIC", "-shared",
                "-Wl,-z,defs")
VECTOR_LIBRARIES = ("-lmvec", "-lm")
#: Fallback: the same source as portable code calling the scalar math of libm.
PORTABLE_FLAGS = ("-O3", "-fopenmp-simd", "-fno-math-errno", "-ffp-contract=off", "-fPIC", "-shared")
PORTABLE_LIBRARIES = ("-lm",)


@functools.lru_cache(maxsize=4)
def _toolchain(cc):
    """Text identifying the compiler and the machine code -march=native selects (the cache may be shared)."""
    parts = [platform.machine()]
    for arguments in (["--version"], ["-march=native", "-Q", "--help=target"]):
        try:
            done = subprocess.run([cc, *arguments], capture_output=True, text=True, timeout=60)
            parts.append(done.stdout)
        except (OSError, subprocess.SubprocessError) as error:
            parts.append(repr(error))
    return "\n".join(parts)


def math_imports(library):
    """The SIMD variants and the scalar functions of ``_SIMD_MATH`` a shared library calls.

    Read from the names in the file (its dynamic string table).

    Returns
    -------
    (list of str, list of str)
        The vector-ABI prefixes of the libmvec functions called (e.g.
        ``["_ZGVeN8v"]``: AVX-512, unmasked, 8 lanes) and the scalar functions called.
    """
    data = pathlib.Path(library).read_bytes()
    variants = sorted({m.decode() for m in re.findall(rb"_ZGV[a-zA-Z][NM]\d+v+(?=_)", data)})
    scalar = [name for name in _SIMD_MATH if b"\0" + name.encode() + b"\0" in data]
    return variants, scalar


def _compile(name, source, flags, libraries, check):
    """Build ``source`` into the cache (or find it there); returns (path or None, error text).

    Several processes may need the same library at once: one builds it under
    ``build_lock`` into a private partial file renamed into place whole, and
    the others wait and load it.  A build that fails is recorded in a
    ``.failed`` marker (written whole, like the library), so that other
    processes do not retry it, only when the failure is a property of the
    source and the toolchain: the compiler failed twice in a row with a
    diagnostic, or the built library failed ``check``.  A compiler killed by a
    signal (the out-of-memory killer, Ctrl-C) records nothing, so a passing
    accident never turns into a slower (and bitwise different) portable
    build for every later process.
    """
    cc = compiler()
    if cc is None:
        return None, "no C compiler found"
    library = _library_path(name, source, flags, libraries, cc)
    directory = library.parent
    failed = library.with_suffix(".failed")

    def cached():
        if library.exists():  # checked again: the cache may hold a build of an older check
            error = check(library) if check else ""
            return (None, error) if error else (library, "")
        if failed.exists():  # this very build failed before: do not try again in every process
            return None, failed.read_text()
        return None

    found = cached()
    if found is not None:
        return found
    directory.mkdir(parents=True, exist_ok=True)
    with build_lock(library):
        found = cached()  # another process may have built it while this one waited
        if found is not None:
            return found
        with tempfile.TemporaryDirectory() as tmp:
            path = pathlib.Path(tmp) / f"{name}.c"
            path.write_text(source)
            error, lasting = _build(cc, path, flags, libraries, check, directory, name, library)
            if error and lasting and not error.startswith(_CHECK_FAILED):
                # A diagnostic is confirmed by a second attempt before it is recorded.
                error, lasting = _build(cc, path, flags, libraries, check, directory, name, library)
        if not error:
            return library, ""
        if lasting:
            write_whole(failed, error, directory)
        return None, error


def _library_path(name, source, flags, libraries, cc):
    """Where the cache keeps the build of ``source`` with ``flags`` and ``libraries`` by compiler ``cc``."""
    key = hashlib.sha256("\n".join([source, cc, *flags, *libraries, ca.__version__, _toolchain(cc)]).encode())
    return cache_directory() / f"{name}_{key.hexdigest()[:20]}.so"


def built(name, source):
    """Whether the cache already holds the outcome of `build_kernel` for ``source`` (a build or a failure)."""
    cc = compiler()
    if cc is None:
        return True  # nothing to build
    vector = _library_path(name, source, VECTOR_FLAGS, VECTOR_LIBRARIES, cc)
    portable = _library_path(name, source, PORTABLE_FLAGS, PORTABLE_LIBRARIES, cc)
    return vector.exists() or (vector.with_suffix(".failed").exists() and
                               (portable.exists() or portable.with_suffix(".failed").exists()))


#: Prefix of the error of a library that was built but failed its check (a property of the code).
_CHECK_FAILED = "built, but "


def _build(cc, source, flags, libraries, check, directory, name, library):
    """One compilation of ``source`` into ``library``; returns (error text or "", whether the error lasts).

    An error "lasts" when the compiler exited with a diagnostic or the library
    failed ``check``; not when the compiler could not run or was killed by a signal.
    """
    handle, partial = tempfile.mkstemp(prefix=f".{name}_", suffix=".so", dir=directory)
    os.close(handle)
    try:
        try:
            done = subprocess.run([cc, *flags, str(source), "-o", partial, *libraries], capture_output=True,
                                  text=True)
        except OSError as error:
            return f"cannot run {cc}: {error}", False
        if done.returncode != 0:
            reason = done.stderr[-2000:] or f"{cc} exited with status {done.returncode}"
            return reason, done.returncode > 0
        error = check(partial) if check else ""
        if error:
            return _CHECK_FAILED + error, True
        os.replace(partial, library)
        return "", False
    finally:
        remove_quietly(partial)


def _vectorised(library):
    """Why the lanes of a vector build might not compute alike ("" if they do)."""
    variants, scalar = math_imports(library)
    if not variants:
        return "the code does not call libmvec (not vectorised)"
    # A scalar or narrower remainder of a loop would give some lanes other last bits.
    if scalar:
        return f"the code still calls scalar {', '.join(scalar)}"
    if len(variants) > 1:
        return f"the code calls SIMD variants of several widths ({', '.join(variants)})"
    return ""


def build_kernel(name, source):
    """Build one lane roll-out: vectorised if possible, else portable with a warning.

    Returns
    -------
    (pathlib.Path, bool)
        The shared library and whether it is the vectorised build.

    Raises
    ------
    RuntimeError
        When not even the portable build succeeds.
    """
    library, error = _compile(name, source, VECTOR_FLAGS, VECTOR_LIBRARIES, _vectorised)
    if library is not None:
        return library, True
    warnings.warn(f"{name}: vectorised build unavailable, using portable scalar lanes (slower): {error}",
                  stacklevel=3)
    library, error = _compile(name, source, PORTABLE_FLAGS, PORTABLE_LIBRARIES, None)
    if library is None:
        raise RuntimeError(f"cannot compile {name}: {error}")
    return library, False


def prebuild(name, source):
    """Build one lane library into the cache as `build_kernel` would (no warning; `build_kernel` gives it).

    Runs only the compiler, no CasADi, so that several builds can run side by side in threads.
    """
    library, _ = _compile(name, source, VECTOR_FLAGS, VECTOR_LIBRARIES, _vectorised)
    if library is None:
        _compile(name, source, PORTABLE_FLAGS, PORTABLE_LIBRARIES, None)


_INT = ctypes.c_longlong
_POINTER = ctypes.c_void_p


class LaneKernel:
    """A compiled lane roll-out, called through ctypes (which releases the interpreter lock).

    Parameters
    ----------
    name : str
        Library name in the cache.
    source : str
        Its C (``uncertainty.simulation.lane_source.kernel_source``).
    n_outputs : (int, int)
        Outputs written to ``out_y1`` and to ``out_y2``.
    n_directions : int
        Columns of the calls' ``directions``.
    """

    def __init__(self, name, source, n_outputs, n_directions):
        self.name = name
        self.n_outputs = tuple(int(n) for n in n_outputs)
        self.n_directions = int(n_directions)
        self.library, self.vectorised = build_kernel(name, source)
        self._dll = ctypes.CDLL(str(self.library))
        if self._dll.fivebar_lanes_width() != WIDTH:
            raise RuntimeError(f"{self.library} has {self._dll.fivebar_lanes_width()} lanes, not {WIDTH}")
        self._entry = self._dll.fivebar_lanes_rollout
        self._entry.restype = ctypes.c_int
        self._entry.argtypes = [_INT, _INT] + [_POINTER] * 11 + [_INT, _INT] + [_POINTER] * 3

    @classmethod
    def from_functions(cls, name, step, output, n_outputs_first):
        """The kernel of ``step`` and ``output`` (as ``lane_source.rollout_functions`` returns them)."""
        return cls(name, kernel_source(step, output, n_outputs_first),
                   (n_outputs_first, output.nnz_out(0) - n_outputs_first), step.size_in(6)[1])

    def blocks(self, rows, x0, r, plants, p_model, s, dt, directions, out_states, out_y1, out_y2=None,
               substeps=None, r_half=None, out_local=None):
        """Calls that run ``plants[rows]`` into ``out_*[rows]``, one per block of `WIDTH` rows.

        Parameters
        ----------
        rows : sequence of int
            Distinct rows of ``plants`` (and of the outputs) to run.
        x0 : ndarray (6,)
        r : ndarray (6, 2 F + 1), Fortran order
            Reference at the RK4 stage times of the F = sum(substeps) steps.
        plants : ndarray (n_rows, n_parameters), C order
        p_model : ndarray (n_parameters,)
        s : ndarray (N_SETTINGS,)
        dt : ndarray (1,) or (1, 1)
        directions : ndarray (n_parameters, n_directions), Fortran order, or None when there are none
        out_states : ndarray (n_rows, 6, n + 1) or None
        out_y1, out_y2 : ndarray (n_rows, k, n + 1)
            The two parts of the outputs (``out_y2`` None when there is one); each
            quantity's time series is contiguous.
        substeps : ndarray (n,) of int64, optional
            RK4 steps in each of the n output intervals (default: one, n from ``r``).
        r_half, out_local : ndarray, optional
            A probe of the local error (``lanes_driver.c``): the reference of twice
            ``substeps`` (6, 4 F + 1), Fortran order, and (n_rows, 6, n), C order,
            for the change of each interval's end state under one more halving.

        Returns
        -------
        list of callable
            Independent calls without arguments, for `run_blocks`; each writes only its own rows.
        """
        n_steps, rows, arrays = checked_arrays(self.name, self.n_outputs, self.n_directions, rows, x0, r, plants,
                                               p_model, s, dt, directions, out_states, out_y1, out_y2,
                                               substeps, r_half, out_local)
        return [functools.partial(self._run_block, n_steps, np.ascontiguousarray(rows[i:i + WIDTH]), arrays)
                for i in range(0, len(rows), WIDTH)]

    def _run_block(self, n_steps, rows, arrays, first_column=0, n_columns=None, write_y1=True):
        """One block: the kernel's directions are columns ``first_column..`` of ``n_columns`` in ``arrays``."""
        pointers = [None if array is None else array.ctypes.data for array in arrays]
        pointers[6] += 8 * fivebar.N_PARAMETERS * first_column  # directions: column-major
        if not write_y1:
            pointers[8] = None
        status = self._entry(n_steps, len(rows), rows.ctypes.data, *pointers[:10],
                             self.n_directions if n_columns is None else n_columns, first_column, *pointers[10:])
        if status != 0:
            raise RuntimeError(f"{self.name} returned {status}")


class DirectionParts:
    """A sensitivity kernel of many directions run as kernels of fewer, one after the other on each block.

    Each part's kernel takes the next columns of the calls' ``directions`` and
    writes its derivatives straight into their rows of ``out_y2``; the first
    part also writes the outputs y (the same numbers in every part).  Calls as
    `LaneKernel.blocks`.

    Parameters
    ----------
    parts : sequence of LaneKernel
        Sensitivity kernels, in the order of the columns they take.
    """

    def __init__(self, parts):
        self.parts = list(parts)
        self.n_directions = sum(part.n_directions for part in self.parts)
        self.n_outputs = (6, 6 * self.n_directions)
        self.name = "+".join(part.name for part in self.parts)
        self.vectorised = all(part.vectorised for part in self.parts)

    def blocks(self, rows, x0, r, plants, p_model, s, dt, directions, out_states, out_y1, out_y2=None,
               substeps=None, r_half=None, out_local=None):
        """Calls that run ``plants[rows]`` into ``out_*[rows]``, one per block: as `LaneKernel.blocks`."""
        n_steps, rows, arrays = checked_arrays(self.name, self.n_outputs, self.n_directions, rows, x0, r, plants,
                                               p_model, s, dt, directions, out_states, out_y1, out_y2,
                                               substeps, r_half, out_local)
        return [functools.partial(self._run_block, n_steps, np.ascontiguousarray(rows[i:i + WIDTH]), arrays)
                for i in range(0, len(rows), WIDTH)]

    def _run_block(self, n_steps, rows, arrays):
        first = 0
        for part in self.parts:
            part._run_block(n_steps, rows, arrays, first, self.n_directions, write_y1=first == 0)
            first += part.n_directions


def checked_arrays(name, n_outputs, n_directions, rows, x0, r, plants, p_model, s, dt, directions, out_states,
                   out_y1, out_y2, substeps=None, r_half=None, out_local=None):
    """The arguments of `LaneKernel.blocks`, checked: (number of steps, rows as int64, the arrays in order).

    Raises
    ------
    ValueError
        Naming the array that the driver cannot read (wrong type, order or shape), or rows out of range or repeated.
    """
    if substeps is None:
        n_steps = (r.shape[1] - 1) // 2 if np.ndim(r) == 2 else 0
        substeps = np.ones(n_steps, dtype=np.int64)
    substeps = np.ascontiguousarray(substeps, dtype=np.int64)
    n_steps, n_fine = len(substeps), int(substeps.sum())
    if substeps.ndim != 1 or (n_steps and substeps.min() < 1):
        raise ValueError(f"{name}: substeps must be whole numbers >= 1, one per output interval")
    n_instants, n_rows, n_parameters = n_steps + 1, len(plants), fivebar.N_PARAMETERS
    if directions is None:
        directions = np.zeros((n_parameters, 0), order="F")
    if (r_half is None) != (out_local is None):
        raise ValueError(f"{name}: a probe takes both r_half and out_local")
    may_be_none = {"out_states": True, "out_y2": n_outputs[1] == 0, "r_half": True, "out_local": True}
    for label, array, shape, order in (
            ("x0", x0, (6,), "F"), ("r", r, (6, 2 * n_fine + 1), "F"),
            ("plants", plants, (n_rows, n_parameters), "C"), ("p_model", p_model, (n_parameters,), "F"),
            ("s", s, (fivebar.N_SETTINGS,), "F"), ("dt", dt, (1,), "F"),
            ("directions", directions, (n_parameters, n_directions), "F"),
            ("out_states", out_states, (n_rows, 6, n_instants), "C"),
            ("out_y1", out_y1, (n_rows, n_outputs[0], n_instants), "C"),
            ("out_y2", out_y2, (n_rows, n_outputs[1], n_instants), "C"),
            ("r_half", r_half, (6, 4 * n_fine + 1), "F"), ("out_local", out_local, (n_rows, 6, n_steps), "C")):
        if array is None and may_be_none.get(label, False):
            continue
        good = isinstance(array, np.ndarray) and array.dtype == np.float64 and n_steps >= 1 \
            and array.flags[f"{order}_CONTIGUOUS"] \
            and (array.size == shape[0] if len(shape) == 1 else array.shape == shape)  # dt may be 1 x 1
        if not good:
            raise ValueError(f"{name}: {label} must be a {order}-ordered float64 array of shape {shape}")
    rows = np.asarray(rows, dtype=np.int64)
    if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= len(plants))):
        raise ValueError(f"{name}: rows out of range")
    if len(np.unique(rows)) != len(rows):
        raise ValueError(f"{name}: rows repeat (two blocks would write one row)")
    # The partial calls hold the arrays, so they stay alive as long as the calls may run.
    return n_steps, rows, (x0, r, plants, p_model, s, dt, directions, out_states, out_y1, out_y2, substeps, r_half,
                           out_local)


def variant_rank(variant):
    """The place of a roll-out variant's base in ``generated.fivebar.VARIANTS`` (cheapest first), whatever its law."""
    return list(fivebar.VARIANTS).index(fivebar.split_variant(variant)[1])


def variant_groups(variants):
    """The rows of each roll-out variant present in ``variants`` (n,), in the order of ``generated.fivebar.VARIANTS``.

    Yields
    ------
    (str, numpy.ndarray)
        The variant and its rows (never empty).
    """
    variants = np.asarray(variants)
    for variant in sorted(set(variants.tolist()), key=variant_rank):
        yield variant, np.flatnonzero(variants == variant)


def horizon_blocks(rows, horizons):
    """Blocks of `WIDTH` of ``rows`` in the order of their ``horizons``, each with its largest horizon.

    For runs that stop at the last instant they are needed at: a block of
    lanes runs to its latest, so similar horizons share a block.

    Yields
    ------
    (numpy.ndarray, int)
        The block's rows and the number of steps it runs (at least 1).
    """
    rows = np.asarray(rows)
    rows = rows[np.argsort(horizons[rows], kind="stable")]
    for first in range(0, len(rows), WIDTH):
        block = rows[first:first + WIDTH]
        yield block, max(int(horizons[block].max()), 1)


def run_blocks(calls, n_threads):
    """Run the calls of `LaneKernel.blocks` on up to ``n_threads`` threads (serially for one)."""
    n_workers = min(n_threads, len(calls))
    if n_workers <= 1:
        for call in calls:
            call()
        return
    with ThreadPoolExecutor(n_workers) as pool:
        list(pool.map(lambda call: call(), calls))


@functools.lru_cache(maxsize=4)
def rollout_kernel(variant):
    """The lane roll-out of states and outputs (``generated.fivebar.rk4_rollout`` in lanes).

    Parameters
    ----------
    variant : str
        As in ``generated.fivebar.rk4_rollout``.

    Returns
    -------
    LaneKernel
        Outputs: ``out_states`` (x) and ``out_y1`` (y); the number of steps is an argument of each call.
    """
    name, source = rollout_source(variant)
    return LaneKernel(name, source, (6, 0), 0)


@functools.lru_cache(maxsize=16)
def sensitivity_kernel(n_directions, variant):
    """The lane roll-out of outputs and their forward sensitivities (``rk4_sensitivity_rollout`` in lanes).

    Parameters
    ----------
    n_directions : int
        Number of parameter directions (columns of the calls' ``directions``).
    variant : str
        As in ``generated.fivebar.rk4_sensitivity_rollout``.

    Returns
    -------
    LaneKernel or DirectionParts
        Outputs: ``out_y1`` (y, 6 per instant) and ``out_y2`` (dy, 6 x n_directions per instant, row-major).
        More directions than one compiled kernel of the variant carries
        (``uncertainty.simulation.lane_source.KERNEL_DIRECTIONS``) run as kernels of fewer.
    """
    widths = kernel_widths(n_directions, variant)
    parts = [LaneKernel(*_sensitivity_part(width, variant)) for width in widths]
    return parts[0] if len(parts) == 1 else DirectionParts(parts)


def _sensitivity_part(n_directions, variant):
    name, source = sensitivity_source(n_directions, variant)
    return name, source, (6, 6 * int(n_directions)), n_directions
