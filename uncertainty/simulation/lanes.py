"""Closed-loop RK4 roll-outs of several plants at once, one plant per SIMD lane.

The SX functions of ``generated.fivebar`` (the RK4 step and the outputs, and
their forward sensitivities) are printed as C by ``casadi.CodeGenerator``; the
straight-line body of each is then rewritten to run ``WIDTH`` plants in the
iterations of one ``#pragma omp simd`` loop: entry j of a lane-varying array
(state, plant parameters, results) is read at ``[j * WIDTH + lane]``, entries
of the arrays shared by all lanes (reference, model parameters, settings,
step, directions) at ``[j]``.  A small driver (``lanes_driver.c``) loops over
the steps of one block of ``WIDTH`` plants and writes every instant straight
into the caller's (n_runs, width, n_instants) arrays.

Built with ``-march=native`` and the SIMD variants of sin, cos, tanh of glibc's
libmvec, the loop runs as vector code.  Every lane executes the very same
instructions, so a run does not depend on its lane, its block's other plants,
the batch or the threads: the loop's trip count is exactly ``WIDTH``, so there
is no scalar prologue or epilogue, and a library whose code still calls scalar
sin, cos or tanh, or SIMD variants of two widths, is rejected (``build_kernel``
checks its imports).  Results
differ from the scalar roll-outs of ``uncertainty.simulation.compiled`` only by the last
bits of libmvec's functions (no fused multiply-adds).  Without libmvec (or the
SIMD variant of a function), a compiler that takes ``-march=native`` or code
that vectorises, the same source builds as portable scalar code (with a
warning), whose results equal the scalar roll-outs' bit for bit.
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
from uncertainty.simulation.compiled import build_lock, cache_directory, compiler, remove_quietly

#: Plants per block (doubles per 512-bit vector).
WIDTH = 8
#: The driver, appended to the generated kernels.
DRIVER = pathlib.Path(__file__).with_name("lanes_driver.c")
#: Vector build: AVX-512 (or whatever the machine has) and libmvec's SIMD math.  -fno-builtin-sin/cos:
#: GCC would otherwise fuse sin and cos into sincos, which has no SIMD declaration.  -ffp-contract=off:
#: no fused multiply-adds (they cost no measurable time here), so that the vector and portable builds and
#: the scalar roll-outs of uncertainty.simulation.compiled differ only by libmvec's last bits.  -fno-trapping-math:
#: without AVX-512's masked instructions GCC will not if-convert a branch of CasADi's selects that holds a
#: division ("could trap"), so AVX2 machines got no vector code; it only lets both sides of a select be
#: computed (no value changes).  -z defs: a SIMD variant missing from this glibc fails the build (and falls
#: back), not the loading.
VECTOR_FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp-simd", "-fno-math-errno",
                "-fno-trapping-math", "-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos",
                "-DFIVEBAR_SIMD_MATH", "-fPIC", "-shared", "-Wl,-z,defs")
VECTOR_LIBRARIES = ("-lmvec", "-lm")
#: Fallback: the same source as portable code calling the scalar math of libm.
PORTABLE_FLAGS = ("-O3", "-fopenmp-simd", "-fno-math-errno", "-ffp-contract=off", "-fPIC", "-shared")
PORTABLE_LIBRARIES = ("-lm",)
#: Functions the generated bodies may call: CasADi's helpers (defined in the header), C math.
_HELPERS = ("casadi_sq", "casadi_sign", "casadi_fmax", "casadi_fmin")
_SIMD_MATH = ("sin", "cos", "tan", "tanh", "exp", "log", "atan", "asin", "acos", "atan2", "pow", "sinh", "cosh")
_INLINE_MATH = ("sqrt", "fabs", "floor", "ceil")

_HEADER = """\
/* Lane-vectorised kernels of %(names)s, written by uncertainty/simulation/lanes.py from CasADi %(casadi)s. */
#include <math.h>

#define W %(width)d
#define NP %(n_parameters)d
#define NX %(nx)d
#define NX0 %(nx0)d
#define NY %(ny)d
#define NY1 %(ny1)d

#ifdef FIVEBAR_SIMD_MATH
/* glibc declares these SIMD variants only under -ffast-math, which would change the results;
   const (true under -fno-math-errno): a call that may write memory stops if-conversion, hence vectorisation. */
%(simd_declarations)s
#endif

static inline double casadi_sq(double x) { return x * x; }
static inline double casadi_sign(double x) { return x < 0 ? -1 : x > 0 ? 1 : x; }
/* fmax and fmin (NaN arguments ignored) as selects, which vectorise. */
static inline double casadi_fmax(double x, double y) { return (x > y || y != y) ? x : y; }
static inline double casadi_fmin(double x, double y) { return (x < y || y != y) ? x : y; }
"""

_READ = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_WRITE = re.compile(r"if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=")
_CALL = re.compile(r"\b([A-Za-z_]\w*)\(")


def lane_kernel(function, c_name, lane_inputs):
    """C of one SX function evaluated in ``WIDTH`` lanes.

    Parameters
    ----------
    function : casadi.Function
        An SX function with dense inputs and outputs and no calls to other functions.
    c_name : str
        Name of the C function: ``void c_name(in0, ..., out0, ...)``, all ``double *``.
    lane_inputs : sequence of bool
        Per input, whether it differs between lanes (read at ``[j * W + lane]``)
        or is shared (read at ``[j]``).  Outputs are always per lane.

    Returns
    -------
    str
    """
    if not function.is_a("SXFunction"):
        raise TypeError(f"{function.name()} is not an SX function")
    if len(lane_inputs) != function.n_in():
        raise ValueError(f"{function.name()}: {function.n_in()} inputs, {len(lane_inputs)} lane flags")
    for kind, count, nnz, numel in (("input", function.n_in(), function.nnz_in, function.numel_in),
                                    ("output", function.n_out(), function.nnz_out, function.numel_out)):
        for i in range(count):
            if nnz(i) != numel(i):
                raise ValueError(f"{function.name()}: {kind} {i} is not dense")
    with tempfile.TemporaryDirectory() as tmp:
        generator = ca.CodeGenerator("kernel.c", {"with_header": False})
        generator.add(function)
        generator.generate(tmp + os.sep)
        code = (pathlib.Path(tmp) / "kernel.c").read_text()
    match = re.search(r"static int casadi_f0\([^)]*\) \{\n(.*?)\n  return 0;\n\}", code, re.DOTALL)
    if match is None or "casadi_f1" in code:
        raise ValueError(f"{function.name()}: unexpected generated code (one straight-line body expected)")
    body = match.group(1).replace("casadi_real", "double")

    def read(m):
        i, j = int(m.group(1)), int(m.group(2))
        return f"in{i}[{j} * W + lane]" if lane_inputs[i] else f"in{i}[{j}]"

    body = _WRITE.sub(lambda m: f"out{m.group(1)}[{m.group(2)} * W + lane]=", _READ.sub(read, body))
    unknown = set(_CALL.findall(body)) - set(_HELPERS + _SIMD_MATH + _INLINE_MATH)
    leftover = re.search(r"\b(arg|res|iw|w)\[", body)
    if unknown or leftover:
        raise ValueError(f"{function.name()}: cannot run in lanes (calls {sorted(unknown)}, "
                         f"work arrays {leftover.group(0) if leftover else 'none'})")
    inputs = [f"const double *restrict in{i}" for i in range(function.n_in())]
    outputs = [f"double *restrict out{i}" for i in range(function.n_out())]
    # Lane-varying arrays are the driver's 64-byte-aligned buffers: whole-vector loads and stores.
    aligned = [f"in{i}" for i, lane in enumerate(lane_inputs) if lane] + [f"out{i}" for i in range(function.n_out())]
    indented = "\n".join("    " + line for line in body.splitlines())
    return (f"/* {function.name()} */\n"
            f"static __attribute__((noinline)) void {c_name}({', '.join(inputs + outputs)})\n{{\n"
            + "".join(f"  {name} = __builtin_assume_aligned({name}, 64);\n" for name in aligned)
            + "#pragma omp simd\n"
            f"  for (int lane = 0; lane < W; ++lane) {{\n{indented}\n  }}\n}}\n")


def kernel_symbols(n_directions):
    """The kernels' symbolic inputs: x, r3, r, p_plant, p_model, s, dt and directions (n_parameters x n_directions)."""
    x, r3, r = ca.SX.sym("x", 6), ca.SX.sym("r3", 18), ca.SX.sym("r", 6)
    p, p_model = ca.SX.sym("p_plant", fivebar.N_PARAMETERS), ca.SX.sym("p_model", fivebar.N_PARAMETERS)
    s, dt = ca.SX.sym("s", 5), ca.SX.sym("dt")
    directions = ca.SX.sym("directions", fivebar.N_PARAMETERS, n_directions)
    return x, r3, r, p, p_model, s, dt, directions


def rollout_functions(variant):
    """The step and output functions of the plain roll-out, in the driver's argument order.

    Parameters
    ----------
    variant : str
        Step with ``generated.fivebar.RK4_STEPS[variant]``.

    Returns
    -------
    (casadi.Function, casadi.Function)
        ``(x, r3, p_plant, p_model, s, dt, directions) -> x_next`` and
        ``(x, r, p_plant, p_model, s, directions) -> y``, SX, with an empty
        ``directions`` (n_parameters x 0) kept for the driver's common signature.
    """
    x, r3, r, p, p_model, s, dt, directions = kernel_symbols(0)
    x_next = fivebar.RK4_STEPS[variant](x, r3, p, p_model, s, dt)
    y = fivebar.closed_loop_outputs(x, r, p, p_model, s)
    options = {"cse": True}
    return (ca.Function("lanes_step", [x, r3, p, p_model, s, dt, directions], [ca.densify(x_next)], options),
            ca.Function("lanes_output", [x, r, p, p_model, s, directions], [ca.densify(y)], options))


def sensitivity_functions(n_directions, variant):
    """Step and output functions carrying forward sensitivities along ``n_directions`` directions.

    As ``generated.fivebar.rk4_sensitivity_rollout`` builds them (forward mode
    of the discrete RK4 map), with the state z = (x, vec(S)), S = dx/dp D
    (6 x n_directions), and the outputs (y, vec(dy^T)): per instant the
    6 x n_directions derivative row by row.

    Returns
    -------
    (casadi.Function, casadi.Function)
        ``(z, r3, p_plant, p_model, s, dt, directions) -> z_next`` and
        ``(z, r, p_plant, p_model, s, directions) -> (y, vec(dy^T))`` stacked.
    """
    m = int(n_directions)
    x, r3, r, p, p_model, s, dt, directions = kernel_symbols(m)
    sens = ca.SX.sym("S", 6, m)
    x_next = fivebar.RK4_STEPS[variant](x, r3, p, p_model, s, dt)
    sens_next = ca.jtimes(x_next, x, sens) + ca.jtimes(x_next, p, directions)
    y = fivebar.closed_loop_outputs(x, r, p, p_model, s)
    dy = ca.jtimes(y, x, sens) + ca.jtimes(y, p, directions)
    state = ca.vertcat(x, ca.vec(sens))
    options = {"cse": True}
    return (ca.Function("lanes_step", [state, r3, p, p_model, s, dt, directions],
                        [ca.densify(ca.vertcat(x_next, ca.vec(sens_next)))], options),
            ca.Function("lanes_output", [state, r, p, p_model, s, directions],
                        [ca.densify(ca.vertcat(y, ca.vec(dy.T)))], options))


def kernel_source(step, output, n_outputs_first):
    """The whole C file of one lane roll-out: header, both kernels, driver.

    Parameters
    ----------
    step, output : casadi.Function
        As returned by `rollout_functions` or `sensitivity_functions`.
    n_outputs_first : int
        Outputs written to the driver's first output array (the rest to the second).

    Returns
    -------
    str
    """
    lanes = (True, False, True, False, False, False, False)
    kernels = [lane_kernel(step, "lanes_step", lanes), lane_kernel(output, "lanes_output", lanes[:5] + lanes[6:])]
    return library_source(kernels, f"{step.name()}, {output.name()}", DRIVER.read_text(),
                          {"nx": step.nnz_out(0), "nx0": 6, "ny": output.nnz_out(0), "ny1": n_outputs_first})


def library_source(kernels, names, driver, sizes, macros=""):
    """One C file: the header (with the SIMD declarations the kernels need), the kernels, a driver.

    Parameters
    ----------
    kernels : sequence of str
        Lane kernels (`lane_kernel`).
    names : str
        What the header's comment says they are.
    driver : str
        C appended after the kernels.
    sizes : dict
        The header's ``nx``, ``nx0``, ``ny``, ``ny1`` (the roll-out driver's sizes).
    macros : str
        More C after the header's definitions, before the kernels.
    """
    used = sorted({name for kernel in kernels for name in _CALL.findall(kernel) if name in _SIMD_MATH})
    declarations = "\n".join(
        f"double {name}({', '.join(['double'] * (2 if name in ('atan2', 'pow') else 1))}) "
        f"__attribute__((simd(\"notinbranch\"), const));" for name in used)
    header = _HEADER % {"names": names, "casadi": ca.__version__, "width": WIDTH,
                        "n_parameters": fivebar.N_PARAMETERS, "simd_declarations": declarations, **sizes}
    return header + macros + "\n" + "\n".join(kernels) + "\n" + driver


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
            _write_whole(failed, error, directory)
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


def _write_whole(path, text, directory):
    """Write a small text file so that no reader ever sees part of it (private file, then rename)."""
    handle, partial = tempfile.mkstemp(prefix=f".{path.name}_", dir=directory)
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        os.replace(partial, path)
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
        Its C (`kernel_source`).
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
        self._entry.argtypes = [_INT, _INT] + [_POINTER] * 11

    @classmethod
    def from_functions(cls, name, step, output, n_outputs_first):
        """The kernel of ``step`` and ``output`` (as `rollout_functions` or `sensitivity_functions` return them)."""
        return cls(name, kernel_source(step, output, n_outputs_first),
                   (n_outputs_first, output.nnz_out(0) - n_outputs_first), step.size_in(6)[1])

    def blocks(self, rows, x0, r, plants, p_model, s, dt, directions, out_states, out_y1, out_y2=None):
        """Calls that run ``plants[rows]`` into ``out_*[rows]``, one per block of `WIDTH` rows.

        Parameters
        ----------
        rows : sequence of int
            Distinct rows of ``plants`` (and of the outputs) to run.
        x0 : ndarray (6,)
        r : ndarray (6, 2 n + 1), Fortran order
            Reference at the RK4 stage times; n is the number of steps.
        plants : ndarray (n_rows, n_parameters), C order
        p_model : ndarray (n_parameters,)
        s : ndarray (5,)
        dt : ndarray (1,) or (1, 1)
        directions : ndarray (n_parameters, n_directions), Fortran order, or None when there are none
        out_states : ndarray (n_rows, 6, n + 1) or None
        out_y1, out_y2 : ndarray (n_rows, k, n + 1)
            The two parts of the outputs (``out_y2`` None when there is one); each
            quantity's time series is contiguous.

        Returns
        -------
        list of callable
            Independent calls without arguments, for `run_blocks`; each writes only its own rows.
        """
        n_steps = (r.shape[1] - 1) // 2 if np.ndim(r) == 2 else 0
        n_instants, n_rows, n_parameters = n_steps + 1, len(plants), fivebar.N_PARAMETERS
        if directions is None:
            directions = np.zeros((n_parameters, 0), order="F")
        may_be_none = {"out_states": True, "out_y2": self.n_outputs[1] == 0}
        for name, array, shape, order in (
                ("x0", x0, (6,), "F"), ("r", r, (6, 2 * n_steps + 1), "F"),
                ("plants", plants, (n_rows, n_parameters), "C"), ("p_model", p_model, (n_parameters,), "F"),
                ("s", s, (5,), "F"), ("dt", dt, (1,), "F"),
                ("directions", directions, (n_parameters, self.n_directions), "F"),
                ("out_states", out_states, (n_rows, 6, n_instants), "C"),
                ("out_y1", out_y1, (n_rows, self.n_outputs[0], n_instants), "C"),
                ("out_y2", out_y2, (n_rows, self.n_outputs[1], n_instants), "C")):
            if array is None and may_be_none.get(name, False):
                continue
            good = isinstance(array, np.ndarray) and array.dtype == np.float64 and n_steps >= 1 \
                and array.flags[f"{order}_CONTIGUOUS"] \
                and (array.size == shape[0] if len(shape) == 1 else array.shape == shape)  # dt may be 1 x 1
            if not good:
                raise ValueError(f"{self.name}: {name} must be a {order}-ordered float64 array of shape {shape}")
        rows = np.asarray(rows, dtype=np.int64)
        if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= len(plants))):
            raise ValueError(f"{self.name}: rows out of range")
        if len(np.unique(rows)) != len(rows):
            raise ValueError(f"{self.name}: rows repeat (two blocks would write one row)")
        # The partial calls hold the arrays, so they stay alive as long as the calls may run.
        arrays = (x0, r, plants, p_model, s, dt, directions, out_states, out_y1, out_y2)
        return [functools.partial(self._run_block, n_steps, np.ascontiguousarray(rows[i:i + WIDTH]), arrays)
                for i in range(0, len(rows), WIDTH)]

    def _run_block(self, n_steps, rows, arrays):
        pointers = [None if array is None else array.ctypes.data for array in arrays]
        status = self._entry(n_steps, len(rows), rows.ctypes.data, *pointers)
        if status != 0:
            raise RuntimeError(f"{self.name} returned {status}")


def variant_groups(variants):
    """The rows of each roll-out variant present in ``variants`` (n,), in the order of ``generated.fivebar.VARIANTS``.

    Yields
    ------
    (str, numpy.ndarray)
        The variant and its rows (never empty).
    """
    for variant in fivebar.VARIANTS:
        rows = np.flatnonzero(variants == variant)
        if rows.size:
            yield variant, rows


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


#: What the C of the lane kernels is generated from: a change to any of these files makes `stored_source`
#: generate it again.
_SOURCE_INPUTS = tuple(pathlib.Path(__file__).parents[2] / name for name in (
    "generated/fivebar.py", "generated/expressions.py", "uncertainty/simulation/lanes.py",
    "uncertainty/simulation/lanes_driver.c", "uncertainty/simulation/adjoint.py",
    "uncertainty/simulation/adjoint_driver.c"))


@functools.lru_cache(maxsize=1)
def _source_inputs_digest():
    digest = hashlib.sha256(ca.__version__.encode())
    for path in _SOURCE_INPUTS:
        digest.update(path.read_bytes())
    return digest.hexdigest()


def stored_source(name, generate):
    """The C of library ``name``: from the cache when it was generated from the same inputs, else ``generate()``.

    Generating the C of a kernel (CasADi's code generation and the lane
    rewriting) takes up to half a second, and every analysis needs it for the
    key of the compiled library; the text is kept in the cache directory
    beside the libraries, keyed by ``name`` and a digest of the files it is
    generated from (``_SOURCE_INPUTS``) and the CasADi version.
    """
    directory = cache_directory()
    path = directory / f"{name}_{_source_inputs_digest()[:20]}.c"
    try:
        return path.read_text()
    except OSError:
        pass
    source = generate()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        _write_whole(path, source, directory)
    except OSError:
        pass  # a cache that cannot be written only costs the generation next time
    return source


def variant_suffix(variant):
    """The part of a library's name that says its roll-out variant ("" for the general one)."""
    if variant not in fivebar.VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(map(repr, fivebar.VARIANTS))}, got {variant!r}")
    return "" if variant == "general" else f"_{variant}"


@functools.lru_cache(maxsize=4)
def rollout_source(variant):
    """Library name and C of the plain lane roll-out (`rollout_kernel`), generated once (`stored_source`)."""
    name = f"lanes_rollout{variant_suffix(variant)}"
    return name, stored_source(name, lambda: kernel_source(*rollout_functions(variant), 6))


@functools.lru_cache(maxsize=16)
def sensitivity_source(n_directions, variant):
    """Library name and C of the lane sensitivity roll-out (`sensitivity_kernel`), generated once (`stored_source`)."""
    name = f"lanes_sensitivity{variant_suffix(variant)}_{int(n_directions)}"
    return name, stored_source(name, lambda: kernel_source(*sensitivity_functions(n_directions, variant), 6))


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
    LaneKernel
        Outputs: ``out_y1`` (y, 6 per instant) and ``out_y2`` (dy, 6 x n_directions per instant, row-major).
    """
    name, source = sensitivity_source(n_directions, variant)
    return LaneKernel(name, source, (6, 6 * int(n_directions)), n_directions)
