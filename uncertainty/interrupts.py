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

Without ``install`` (a program using the package from Python) the latch is
never set and a checkpoint does nothing.  Imports nothing of the package.
"""

import signal
import threading

_received = threading.Event()


def _latch_and_raise(signum, frame):
    _received.set()
    raise KeyboardInterrupt


def install():
    """Handle SIGINT (in the main thread) by latching, then raising ``KeyboardInterrupt`` as Python does."""
    _received.clear()
    signal.signal(signal.SIGINT, _latch_and_raise)


def checkpoint():
    """Raise ``KeyboardInterrupt`` if SIGINT arrived since ``install``, even if its first raise was lost."""
    if _received.is_set():
        raise KeyboardInterrupt
