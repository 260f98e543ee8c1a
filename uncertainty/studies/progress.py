"""How a study reports its progress: one line on a terminal, one log line per case otherwise."""

import dataclasses
import time

from uncertainty import interrupts
from uncertainty.progress import LineReport


@dataclasses.dataclass(frozen=True)
class CaseEvent:
    """A case of a study has finished, or was found finished in its directory.

    Attributes
    ----------
    case : uncertainty.studies.description.Case
    status : {"computed", "reused"}
        Computed in this run, or taken from the case directory of an earlier one.
    done, total : int
        Cases finished so far (this one included) and in the study.
    computed, to_compute : int
        Cases computed so far in this run, and to be computed in it.
    elapsed_s : float
        Seconds since the study started.
    left_s : float or None
        Estimated seconds until the last case is done (None before any case was computed).
    wall_s : float or None
        The case's own analysis time (s).
    directory : pathlib.Path or None
        The case's directory, ``DIR/cases/<id>`` (None for a study without one).
    note : str
        Why an earlier directory of the case was not used, if it was not.
    """

    case: object
    status: str
    done: int
    total: int
    computed: int
    to_compute: int
    elapsed_s: float
    left_s: float = None
    wall_s: float = None
    directory: object = None
    note: str = ""


def _duration(seconds):
    if seconds is None:
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class StudyProgress(LineReport):
    """Reports a study on a stream (stderr by default).

    On a terminal one line is kept up to date (cases done of total, elapsed
    time, time left); otherwise every case writes one log line as it finishes.

    Parameters
    ----------
    stream : file-like, optional
        Default ``sys.stderr``.
    terminal : bool, optional
        Force the one-line (True) or the log-line (False) form; default: the
        one-line form when ``stream`` is a terminal.

    Notes
    -----
    Called with ``begin(total, to_compute, where)`` once, a `CaseEvent` per
    case, and ``message(text)`` for notes (e.g. case directories of other
    settings left in place).  ``close`` ends an unfinished line.
    """

    def __init__(self, stream=None, terminal=None):
        super().__init__(stream)
        self.terminal = self.stream.isatty() if terminal is None else terminal
        self.start = time.perf_counter()

    def __call__(self, event):
        interrupts.checkpoint()
        if self.terminal:
            width = 30
            filled = int(width * event.done / max(event.total, 1))
            reused = event.done - event.computed
            text = (f"\rstudy: {event.done}/{event.total} cases"
                    + (f" ({reused} found done)" if reused else "")
                    + f" [{'#' * filled}{'.' * (width - filled)}] {_duration(event.elapsed_s)} elapsed"
                    + (f", about {_duration(event.left_s)} left" if event.done < event.total else ""))
            self.stream.write(f"{text:<100}")
            self._line_open = event.done < event.total
            if not self._line_open:
                self.stream.write("\n")
        else:
            self.stream.write(log_line(event) + "\n")
        self.stream.flush()

    def begin(self, total, to_compute, where):
        """Before the first case runs: how many cases there are, how many are to be computed, and where."""
        done = total - to_compute
        if self.terminal:
            self.stream.write(f"\rstudy: {done}/{total} cases" + (f" ({done} found done)" if done else "")
                              + f", computing {to_compute} on {where}")
            self._line_open = True
        else:
            self.stream.write(f"study: {total} cases, {done} found done, {to_compute} to compute on {where}\n")
        self.stream.flush()

    def message(self, text):
        """A note on a line of its own."""
        self.close()
        self.stream.write(text + "\n")
        self.stream.flush()


def log_line(event):
    """``case 3 computed in 4.2 s (5/12 done, 12 s elapsed, about 20 s left): controller.omega_r = 40, ...``."""
    if event.status == "computed":
        what = f"computed in {event.wall_s:.1f} s" if event.wall_s is not None else "computed"
    else:
        what = "found done in its directory, not computed again"
    timing = f"{event.done}/{event.total} done, {_duration(event.elapsed_s)} elapsed"
    if event.done < event.total and event.status == "computed":
        timing += f", about {_duration(event.left_s)} left"
    where = f" -> cases/{event.directory.name}" if event.directory is not None else ""
    note = f" [{event.note}]" if event.note else ""
    return f"case {event.case.index} {what} ({timing}): {event.case.describe() or 'the base'}{where}{note}"
