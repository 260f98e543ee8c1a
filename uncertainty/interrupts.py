"""Ctrl-C that no library can swallow: a latch the command line sets and the long runs check.

Python turns SIGINT into a ``KeyboardInterrupt`` raised wherever the main
thread happens to be.  When that is a callback from compiled code (CasADi's
SWIG layer calls back into Python while it builds expressions, and treats an
exception there as a failed overload to try the next one), the exception is
lost and the run goes on.  ``install`` sets a handler that raises as usual and
also latches; ``checkpoint`` raises ``KeyboardInterrupt`` when the latch is set.
The progress reports (``uncertainty.progress``) and the commit of an output
directory (``uncertainty.report.output``) are checkpoints, so an interrupt lost
inside a library stops the run at the next of them and nothing is written.
Compiled code may also turn the interrupt into another error (CasADi's
conversion to numpy raises ``SystemError``); ``received`` lets the command line
report any error after a SIGINT as the interrupt.

A SIGINT that arrives while a module loads only latches: raised inside the
initialisation of a compiled module (matplotlib's ``ft2font`` runs Python code
as it builds its enums), the ``KeyboardInterrupt`` leaves the module half-built
and the interpreter aborts at exit instead of exiting with 130.  The command
line checks the latch right after loading its machinery and once more before
it returns.

Without ``install`` (a program using the package from Python) the latch is
never set and a checkpoint does nothing.  Imports nothing of the package.
"""

import signal
import threading

_received = threading.Event()


_IMPORT_MACHINERY = ("<frozen importlib._bootstrap>", "<frozen importlib._bootstrap_external>")


def _loading_a_module(frame):
    """Whether ``frame`` runs inside an ``import`` (the import machinery is on its stack)."""
    while frame is not None:
        if frame.f_code.co_filename in _IMPORT_MACHINERY:
            return True
        frame = frame.f_back
    return False


def _latch_and_raise(signum, frame):
    _received.set()
    if not _loading_a_module(frame):
        raise KeyboardInterrupt


def install():
    """Handle SIGINT (in the main thread) by latching, then raising ``KeyboardInterrupt`` unless a module is loading."""
    _received.clear()
    signal.signal(signal.SIGINT, _latch_and_raise)


def received():
    """Whether SIGINT arrived since ``install``: an error raised after it is the interrupt's doing."""
    return _received.is_set()


def checkpoint():
    """Raise ``KeyboardInterrupt`` if SIGINT arrived since ``install``, even if its first raise was lost."""
    if _received.is_set():
        raise KeyboardInterrupt
