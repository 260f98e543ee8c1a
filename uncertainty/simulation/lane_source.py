"""The C of the lane kernels: CasADi's code of an SX function, rewritten to run ``WIDTH`` plants at once.

The SX functions of ``generated.fivebar`` (the RK4 step and the outputs, and
their forward sensitivities or adjoints) are printed as C by
``casadi.CodeGenerator``; the straight-line body of each is then rewritten to
run ``WIDTH`` plants in the iterations of one ``#pragma omp simd`` loop: entry
j of a lane-varying array (state, plant parameters, results) is read at
``[j * WIDTH + lane]``, entries of the arrays shared by all lanes (reference,
model parameters, settings, step, directions) at ``[j]``.  A small driver
(``lanes_driver.c``, ``adjoint_driver.c``) is appended; ``uncertainty.simulation.lanes``
compiles the file and calls it.

Generating the C takes CasADi up to half a second per kernel, so the text is
kept in the cache directory (``stored_source``), keyed by a digest of the files
it is generated from.
"""

import functools
import hashlib
import os
import pathlib
import re
import tempfile

import casadi as ca

from generated import fivebar
from uncertainty.simulation.compiled import cache_directory, write_whole

#: Plants per block (doubles per 512-bit vector).
WIDTH = 8
#: The driver of the roll-out and sensitivity kernels, appended to the generated kernels.
DRIVER = pathlib.Path(__file__).with_name("lanes_driver.c")
#: The most directions one compiled sensitivity kernel carries, per roll-out variant; a pass of more
#: (``uncertainty.simulation.sensitivity.pass_widths``) runs kernels of at most this many, one after
#: the other, each writing its own columns (the same numbers: each direction's derivative is the same
#: arithmetic whatever the others).  gcc's time grows faster than the C: the general step's kernel of
#: 4 directions took 15.5 s to compile, of 2 directions 5.1 s, and two passes of 2 ran as fast as one
#: of 4 (0.96 times the time: it has more live values than registers).  The friction and payload
#: kernels of 4 directions compile in 2.7 s and 4.4 s, and two passes of 2 took 1.28 and 1.22 times
#: as long as one of 4.
KERNEL_DIRECTIONS = {"friction": 4, "payload": 4, "general": 2}

#: Functions the generated bodies may call: CasADi's helpers (defined in the header), C math.
_HELPERS = ("casadi_sq", "casadi_sign", "casadi_fmax", "casadi_fmin")
_SIMD_MATH = ("sin", "cos", "tan", "tanh", "exp", "log", "atan", "asin", "acos", "atan2", "pow", "sinh", "cosh")
_INLINE_MATH = ("sqrt", "fabs", "floor", "ceil")

_HEADER = """\
/* Lane-vectorised kernels of %(names)s, written by uncertainty/simulation/lane_source.py from CasADi %(casadi)s. */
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
    s, dt = ca.SX.sym("s", fivebar.N_SETTINGS), ca.SX.sym("dt")
    directions = ca.SX.sym("directions", fivebar.N_PARAMETERS, n_directions)
    return x, r3, r, p, p_model, s, dt, directions


def rollout_functions(variant):
    """The step and output functions of the plain roll-out, in the driver's argument order.

    Parameters
    ----------
    variant : str
        Step with ``generated.fivebar.LAW_STEPS[variant]``, outputs of its law.

    Returns
    -------
    (casadi.Function, casadi.Function)
        ``(x, r3, p_plant, p_model, s, dt, directions) -> x_next`` and
        ``(x, r, p_plant, p_model, s, directions) -> y``, SX, with an empty
        ``directions`` (n_parameters x 0) kept for the driver's common signature.
    """
    x, r3, r, p, p_model, s, dt, directions = kernel_symbols(0)
    x_next = fivebar.LAW_STEPS[variant](x, r3, p, p_model, s, dt)
    y = fivebar.LAW_OUTPUTS[fivebar.split_variant(variant)[0]](x, r, p, p_model, s)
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
    x_next = fivebar.LAW_STEPS[variant](x, r3, p, p_model, s, dt)
    sens_next = ca.jtimes(x_next, x, sens) + ca.jtimes(x_next, p, directions)
    y = fivebar.LAW_OUTPUTS[fivebar.split_variant(variant)[0]](x, r, p, p_model, s)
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
                          {"nx": step.nnz_out(0), "nx0": 6, "ny": output.nnz_out(0), "ny1": n_outputs_first},
                          f"#define ND {max(1, step.size_in(6)[1])}\n")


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


#: What the C of the lane kernels is generated from: a change to any of these files makes `stored_source`
#: generate it again.
_SOURCE_INPUTS = tuple(pathlib.Path(__file__).parents[2] / name for name in (
    "generated/fivebar.py", "generated/expressions.py", "uncertainty/simulation/lane_source.py",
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
        write_whole(path, source, directory)
    except OSError:
        pass  # a cache that cannot be written only costs the generation next time
    return source


def variant_suffix(variant):
    """The part of a library's name that says its roll-out variant ("" for computed torque's general one)."""
    return fivebar.function_suffix(variant)


@functools.lru_cache(maxsize=4)
def rollout_source(variant):
    """Library name and C of the plain lane roll-out (``lanes.rollout_kernel``), generated once (`stored_source`)."""
    name = f"lanes_rollout{variant_suffix(variant)}"
    return name, stored_source(name, lambda: kernel_source(*rollout_functions(variant), 6))


@functools.lru_cache(maxsize=16)
def sensitivity_source(n_directions, variant):
    """Library name and C of a lane sensitivity roll-out (``lanes.sensitivity_kernel``), generated once."""
    name = f"lanes_sensitivity{variant_suffix(variant)}_{int(n_directions)}"
    return name, stored_source(name, lambda: kernel_source(*sensitivity_functions(n_directions, variant), 6))


def kernel_widths(n_directions, variant):
    """The directions of each kernel a sensitivity pass of ``n_directions`` runs (at most ``KERNEL_DIRECTIONS``).

    >>> kernel_widths(4, "general"), kernel_widths(3, "general"), kernel_widths(4, "payload")
    ([2, 2], [2, 1], [4])
    """
    n, most = int(n_directions), KERNEL_DIRECTIONS[fivebar.split_variant(variant)[1]]
    return [most] * (n // most) + ([n % most] if n % most else [])


def sensitivity_sources(n_directions, variant):
    """Library names and C of the distinct kernels of a sensitivity pass (`kernel_widths`)."""
    return [sensitivity_source(width, variant) for width in sorted(set(kernel_widths(n_directions, variant)),
                                                                  reverse=True)]
