"""Compile CasADi functions to native code once, and reuse them from a cache.

CasADi evaluates an SX/MX function in its virtual machine; the integrators of
generated/ run several times faster as C.  ``compile_function`` writes the
function's C code, builds it with the system C compiler into a cache directory
keyed by a hash of that code and the flags, and loads it with
``casadi.external``.  A second process finds the library already built.
"""

import hashlib
import os
import pathlib
import shutil
import subprocess
import tempfile
import warnings

import casadi as ca

CFLAGS = ("-O2", "-fPIC", "-shared")


def cache_directory():
    """Directory of compiled libraries: ``$FIVEBAR_CACHE_DIR`` or ``~/.cache/fivebar-fuzzy``."""
    root = os.environ.get("FIVEBAR_CACHE_DIR")
    if root:
        return pathlib.Path(root)
    return pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "fivebar-fuzzy"


def compiler():
    """The C compiler used: ``$CC`` or the first of gcc, cc, clang on the PATH (None if none)."""
    for candidate in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if candidate and shutil.which(candidate):
            return candidate
    return None


def compile_function(function, name=None):
    """Return a natively compiled equivalent of a CasADi function.

    Parameters
    ----------
    function : casadi.Function
        The function to compile.
    name : str, optional
        Name of the compiled function (default: the function's own name).

    Returns
    -------
    casadi.Function
        The compiled function, or ``function`` itself (with a warning) when no
        C compiler is available or compilation fails.
    """
    name = name or function.name()
    cc = compiler()
    if cc is None:
        warnings.warn("no C compiler found; running CasADi's virtual machine (slower)", stacklevel=2)
        return function
    with tempfile.TemporaryDirectory() as tmp:
        source = pathlib.Path(tmp) / f"{name}.c"
        generator = ca.CodeGenerator(source.name, {"with_header": False})
        generator.add(function.rename(name) if name != function.name() else function)
        generator.generate(tmp + os.sep)
        code = source.read_bytes()
        key = hashlib.sha256(code + " ".join((cc,) + CFLAGS).encode() + ca.__version__.encode()).hexdigest()[:20]
        directory = cache_directory()
        library = directory / f"{name}_{key}.so"
        if not library.exists():
            directory.mkdir(parents=True, exist_ok=True)
            partial = directory / f".{library.name}.{os.getpid()}"
            result = subprocess.run([cc, *CFLAGS, str(source), "-o", str(partial), "-lm"],
                                    capture_output=True, text=True)
            if result.returncode != 0:
                warnings.warn(f"compiling {name} failed; running CasADi's virtual machine:\n{result.stderr[-2000:]}",
                              stacklevel=2)
                return function
            os.replace(partial, library)
    return ca.external(name, str(library))
