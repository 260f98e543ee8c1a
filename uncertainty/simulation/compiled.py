"""Compile CasADi functions to native code once, and reuse them from a cache.

CasADi evaluates an SX/MX function in its virtual machine; the integrators of
generated/ run several times faster as C.  ``compile_function`` writes the
function's C code, builds it with the system C compiler into a cache directory
keyed by a hash of that code and the flags, and loads it with
``casadi.external``.  A second process finds the library already built.

The cache is safe for several processes (a study's workers, say) that need
the same library at once: a library is compiled into a private partial file
and renamed into place whole, so none is ever read half-written, and its
build holds an exclusive lock (``build_lock``), so the others wait for it and
load the one library instead of compiling it again.
"""

import contextlib
import ctypes
import hashlib
import os
import pathlib
import shutil
import subprocess
import tempfile
import warnings

import casadi as ca
import numpy as np

CFLAGS = ("-O2", "-fPIC", "-shared")
#: Options of CasADi's code generator: no comments (CasADi prints every index list of an MX function's
#: operations in them, megabytes for a long roll-out that the compiler reads for nothing).
CODEGEN_OPTIONS = {"with_header": False, "verbose": False}


def cache_directory():
    """Directory of compiled libraries: ``$FIVEBAR_CACHE_DIR`` or ``~/.cache/fivebar-fuzzy``."""
    root = os.environ.get("FIVEBAR_CACHE_DIR")
    if root:
        return pathlib.Path(root)
    return pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "fivebar-fuzzy"


@contextlib.contextmanager
def build_lock(library):
    """Hold the exclusive lock for building ``library``: a ``flock`` on ``<library>.lock`` beside it.

    The kernel releases the lock when its holder exits, even when killed, so a
    crashed build never blocks another.  Where ``fcntl`` is missing (not POSIX)
    there is no lock: concurrent builds then compile twice, which the private
    partial files and the atomic rename keep harmless.

    Parameters
    ----------
    library : pathlib.Path
        The library to be built; its directory must exist.
    """
    try:
        import fcntl
    except ImportError:
        yield
        return
    # "a": create the lock file if needed, never truncate one that another process holds.
    with open(library.with_suffix(".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def remove_quietly(path):
    """Delete a file if it exists (a partial build left by an error)."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)


def write_whole(path, text, directory):
    """Write a small text file so that no reader ever sees part of it (private file, then rename)."""
    handle, partial = tempfile.mkstemp(prefix=f".{path.name}_", dir=directory)
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
        os.replace(partial, path)
    finally:
        remove_quietly(partial)


def compiler():
    """The C compiler used: ``$CC`` or the first of gcc, cc, clang on the PATH (None if none)."""
    for candidate in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if candidate and shutil.which(candidate):
            return candidate
    return None


def build_library(function, name=None, with_jacobian=False, flags=CFLAGS):
    """Write a CasADi function's C code and build it into the cache.

    Parameters
    ----------
    function : casadi.Function
    name : str, optional
        Name of the compiled function (default: the function's own name).
    with_jacobian : bool
        Also compile its derivatives, which ``casadi.external`` then uses: the
        Jacobian of every output with respect to every input (``jac_<name>``),
        and one reverse sweep (``adj1_<name>``), which CasADi takes for the
        gradient of a scalar (IPOPT's ``grad_f``) instead of the whole Jacobian.
    flags : tuple of str
        The compiler's options (default `CFLAGS`).

    Returns
    -------
    pathlib.Path or None
        The shared library, or None (with a warning) when no C compiler is
        available or compilation fails.
    """
    library, job = library_build(function, name, with_jacobian, flags)
    if library is None or job is None:
        return library
    return library if job() else None


def library_build(function, name=None, with_jacobian=False, flags=CFLAGS):
    """The cached library of a CasADi function, and what builds it if it is not there yet.

    The C is generated here (CasADi, in the calling thread); the returned job
    only runs the compiler, so that several can run side by side in threads.
    Parameters as for `build_library`.

    Returns
    -------
    (pathlib.Path or None, callable or None)
        The library's path (None, with a warning, without a C compiler) and a
        job without arguments that builds it and returns whether it could
        (None when the library is already built).
    """
    name = name or function.name()
    cc = compiler()
    if cc is None:
        warnings.warn("no C compiler found; running CasADi's virtual machine (slower)", stacklevel=3)
        return None, None
    if name != function.name():
        inputs = function.mx_in()
        function = ca.Function(name, inputs, function(inputs), function.name_in(), function.name_out())
    # The key is a hash of the function's serialisation (deterministic, and several times
    # cheaper than printing the C of a long roll-out, which is only done to build).
    fingerprint = (function.serialize() + ("+jacobian+adj1" if with_jacobian else "")
                   + repr(sorted(CODEGEN_OPTIONS.items())))
    key = hashlib.sha256((fingerprint + " ".join((cc, *flags)) + ca.__version__).encode()).hexdigest()[:20]
    directory = cache_directory()
    library = directory / f"{name}_{key}.so"
    if library.exists():
        return library, None
    tmp = tempfile.mkdtemp()
    source = pathlib.Path(tmp) / f"{name}.c"
    generator = ca.CodeGenerator(source.name, CODEGEN_OPTIONS)
    generator.add(function)
    if with_jacobian:
        # Named jac_<name> and adj1_<name>: casadi.external finds them.  The polish's jac_ differentiates two
        # outputs with respect to every input (the selection and the reference too: 19 numbers on the paper
        # preset), two reverse sweeps; the gradient of its objective needs one (the preset under passivity:
        # IPOPT's gradients 27 to 45 % faster, 0.55 s more to compile once).
        generator.add(function.jacobian())
        generator.add(function.reverse(1))
    generator.generate(tmp + os.sep)

    def build():
        try:
            directory.mkdir(parents=True, exist_ok=True)
            with build_lock(library):
                if library.exists():  # built by another process while this one waited for the lock
                    return True
                # A private partial file, renamed into place only once complete.
                handle, partial = tempfile.mkstemp(prefix=f".{name}_", suffix=".so", dir=directory)
                os.close(handle)
                try:
                    result = subprocess.run([cc, *flags, str(source), "-o", partial, "-lm"],
                                            capture_output=True, text=True)
                    if result.returncode != 0:
                        warnings.warn(f"compiling {name} failed; running CasADi's virtual machine:\n"
                                      f"{result.stderr[-2000:]}", stacklevel=3)
                        return False
                    os.replace(partial, library)
                    return True
                finally:
                    remove_quietly(partial)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    return library, build


def compile_function(function, name=None, with_jacobian=False, flags=CFLAGS):
    """Return a natively compiled equivalent of a CasADi function (``casadi.external``).

    Falls back to ``function`` itself, with a warning, when it cannot be compiled.
    Parameters as for `build_library`.
    """
    name = name or function.name()
    library = build_library(function, name, with_jacobian, flags)
    if library is None:
        return function
    return ca.external(name, str(library))


_INT = ctypes.c_longlong
_REAL_P = ctypes.POINTER(ctypes.c_double)


class NativeFunction:
    """A compiled CasADi function called through ctypes on numpy arrays, without copies.

    ctypes releases Python's global interpreter lock during the call, so
    several threads can run one ``NativeFunction`` at once; each call has its
    own work arrays.  Inputs and outputs must be dense.

    Parameters
    ----------
    function : casadi.Function
        The function (its C code is built with ``build_library``).
    """

    def __init__(self, function):
        self.function = function
        self.name = function.name()
        library = build_library(function, self.name)
        if library is None:
            raise RuntimeError(f"cannot compile {self.name}")
        self._library = ctypes.CDLL(str(library))
        self._entry = getattr(self._library, self.name)
        self._entry.restype = ctypes.c_int
        self._entry.argtypes = [ctypes.POINTER(_REAL_P), ctypes.POINTER(_REAL_P), ctypes.POINTER(_INT),
                                ctypes.POINTER(ctypes.c_double), ctypes.c_int]
        sizes = [_INT() for _ in range(4)]
        getattr(self._library, f"{self.name}_work")(*[ctypes.byref(v) for v in sizes])
        self._sizes = [v.value for v in sizes]
        for i in range(function.n_in()):
            if function.nnz_in(i) != function.numel_in(i):
                raise ValueError(f"{self.name}: input {i} is not dense")
        self.input_shapes = [function.size_in(i) for i in range(function.n_in())]
        self.output_shapes = [function.size_out(i) for i in range(function.n_out())]

    def __call__(self, *inputs, outputs=None):
        """Evaluate; inputs are array-likes of the function's input shapes (column-major).

        Returns the outputs as Fortran-ordered arrays (or fills ``outputs``).
        """
        n_arg, n_res, n_iw, n_w = self._sizes
        arrays = []
        for value, shape in zip(inputs, self.input_shapes):
            array = np.asarray(value, dtype=float)
            if array.shape != shape or not array.flags.f_contiguous:
                array = np.asfortranarray(array.reshape(shape, order="F"))
            arrays.append(array)
        if outputs is None:
            outputs = [np.empty(shape, order="F") for shape in self.output_shapes]
        arg = (_REAL_P * max(n_arg, len(arrays)))(*[a.ctypes.data_as(_REAL_P) for a in arrays])
        res = (_REAL_P * max(n_res, len(outputs)))(*[o.ctypes.data_as(_REAL_P) for o in outputs])
        iw = (_INT * max(n_iw, 1))()
        w = np.empty(max(n_w, 1))
        status = self._entry(arg, res, iw, w.ctypes.data_as(_REAL_P), 0)
        if status != 0:
            raise RuntimeError(f"{self.name} returned {status}")
        return outputs
