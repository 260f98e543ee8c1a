"""A one-line progress report for long runs, shown only on a terminal."""

import sys
import time


class Progress:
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
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = None
        self._line_open = False

    def __call__(self, stage, done, total):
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
