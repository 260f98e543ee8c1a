"""Benchmarks of the toolkit, run by ``python -m bench`` (``make bench``).

Each benchmark module has a ``run()`` that measures everything it compares in
one process and returns a `Table`; ``bench.__main__`` lists the modules and
prints their tables under one header describing the machine.
"""

import datetime
import os
import platform
import time
from dataclasses import dataclass, field


@dataclass
class Table:
    """A printed benchmark result: a title, aligned columns and free-text notes.

    Parameters
    ----------
    title : str
        First line of the printed table.
    columns : tuple of str
        Column headers.
    rows : list of tuple of str
        Cells, already formatted, one tuple per row.
    notes : list of str
        Lines printed below the table.
    """

    title: str
    columns: tuple
    rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def add_row(self, *cells):
        """Append one row; the number of cells must match the columns.

        Parameters
        ----------
        *cells : str
            The formatted cells.
        """
        if len(cells) != len(self.columns):
            raise ValueError(f"a row needs {len(self.columns)} cells, got {len(cells)}")
        self.rows.append(tuple(str(cell) for cell in cells))

    def render(self):
        """The table as text: title, header, rule, rows (text left, numbers right), notes.

        Returns
        -------
        str
        """
        widths = [max(len(row[i]) for row in [self.columns, *self.rows]) for i in range(len(self.columns))]

        def line(cells):
            return "  ".join(cell.ljust(w) if i == 0 else cell.rjust(w)
                             for i, (cell, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

        rule = "  ".join("-" * w for w in widths)
        body = [self.title, "", line(self.columns), rule, *(line(row) for row in self.rows), rule]
        return "\n".join(body + [f"  {note}" for note in self.notes])


def best_of(function, repeats):
    """Best wall time of several calls of ``function()``.

    Parameters
    ----------
    function : callable
        Called without arguments.
    repeats : int
        Number of timed calls (at least 1).

    Returns
    -------
    (float, object)
        The smallest wall time (s) and the result of the last call.
    """
    best, result = float("inf"), None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def machine_header():
    """Date, time, platform and CPUs of this run, as the lines printed above all tables.

    Returns
    -------
    str
    """
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    return "\n".join([
        f"benchmark run {now}",
        f"machine: {platform.platform()} ({platform.machine()}), os.cpu_count() = {os.cpu_count()}, "
        f"usable CPUs = {usable}",
        f"python {platform.python_version()} ({platform.python_implementation()})",
    ])
