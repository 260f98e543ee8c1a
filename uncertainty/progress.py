"""A one-line progress report for long runs, shown only on a terminal."""

import sys
import time


class Progress:
    """A one-line progress report on stderr, shown only on a terminal (or when forced)."""

    def __init__(self, enabled=None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = None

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
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()
