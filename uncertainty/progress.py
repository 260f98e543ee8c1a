"""A one-line progress report for long runs, shown only on a terminal."""

import sys
import time

from uncertainty import interrupts


class LineReport:
    """A report on a stream that may leave its last line open; ``close`` (or leaving a ``with``) ends it.

    Subclasses write through ``self.stream`` and set ``self._line_open`` when a
    line is left without its newline (a progress line rewritten in place).
    """

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self._line_open = False

    def close(self):
        """End an unfinished progress line."""
        if self._line_open:
            self.stream.write("\n")
            self.stream.flush()
            self._line_open = False

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, traceback):
        self.close()
        return False


class Progress(LineReport):
    """A one-line progress report on stderr, shown only on a terminal (or when forced).

    Parameters
    ----------
    enabled : bool or None
        Show the line; ``None``: only when ``stream`` is a terminal.
    stream : file-like, optional
        Where to write (default ``sys.stderr``).

    Notes
    -----
    Called as ``progress(stage, done, total)``.  Used as a context manager, it
    ends a line left unfinished (by an error or Ctrl-C), so that what is
    printed next starts on a line of its own.
    """

    def __init__(self, enabled=None, stream=None):
        super().__init__(stream)
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = None

    def __call__(self, stage, done, total):
        interrupts.checkpoint()  # every report, shown or not, is where a Ctrl-C lost in a library is found
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        if (stage, filled) == self._last and done < total:
            return
        self._last = (stage, filled)
        elapsed = time.perf_counter() - self.start
        self.stream.write(f"\r{stage:<28} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {elapsed:6.1f} s")
        self._line_open = done < total
        if not self._line_open:
            self.stream.write("\n")
        self.stream.flush()
