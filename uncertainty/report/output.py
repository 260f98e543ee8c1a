"""Where the sub-commands of ``fivebar`` and the studies write: output directories written whole, and their files.

An output directory is written whole or not at all (``StagedOutput``): it is
checked before any work, the result is written into a staging directory beside
it, and only a complete result is renamed into place, replacing an old one as
a whole.  A failure or Ctrl-C leaves the file system as it was.
"""

import contextlib
import os
import pathlib
import shutil
import signal
import threading

from uncertainty import interrupts
from uncertainty.report.files import staging_name

#: Files by which a directory is recognised as the result of an earlier run
#: (``analyze`` writes meta.json, ``simulate`` simulation.json); only such a
#: directory is replaced by ``--overwrite``.
RESULT_MARKERS = ("meta.json", "simulation.json")


class OutputError(Exception):
    """An output directory that cannot be used or written; the message names it."""


def save_figure(figure, path):
    """Write a figure as PNG (130 dpi) and close it."""
    import matplotlib.pyplot as plt

    figure.savefig(path, dpi=130)
    plt.close(figure)


@contextlib.contextmanager
def interrupts_deferred():
    """Hold back Ctrl-C (SIGINT) until the block is done, then raise ``KeyboardInterrupt``.

    For the few renames that put a result in place, which must not stop half-way.
    Outside the main thread (where no signal handler can be set) the block runs as is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        if callable(previous) and previous is not signal.default_int_handler:
            previous(signal.SIGINT, None)
        elif previous is not signal.SIG_IGN:
            raise KeyboardInterrupt


def _missing_ancestors(path):
    """The directories to create for ``path`` (outermost first) and the nearest existing ancestor."""
    missing = []
    current = path
    while not os.path.lexists(current):
        missing.append(current)
        if current.parent == current:
            break
        current = current.parent
    return missing[::-1], current


class StagedOutput:
    """An output directory, written whole or not at all.

    Creating the object checks the directory (before any work); ``with output
    as staging:`` creates a staging directory beside it, to be filled by the
    block.  When the block ends normally the staging directory replaces the
    output directory (the old one, if any, is renamed aside and deleted); when
    it raises (any exception, Ctrl-C included) the staging directory and any
    parent directories created for it are removed and the old directory is
    left as it was.  Wrap the writing itself in ``output.writing()``, so that
    a full disk is an ``OutputError`` naming the directory.

    Parameters
    ----------
    path : str or os.PathLike
        The output directory (``--out``).
    overwrite : bool
        Replace a directory that holds the result of an earlier run.  Without
        it only a missing or empty directory is accepted.
    inputs : sequence of path, optional
        Input files of the run (e.g. the scenario file), which must not lie in
        a directory that is to be replaced.

    Raises
    ------
    OutputError
        ``path`` is an existing file, lies under a file, cannot be created,
        holds files of another run (without ``overwrite``), or holds something
        that is not a result, the current directory or an input (with it).
    """

    def __init__(self, path, overwrite=False, inputs=()):
        self.name = os.fspath(path)
        target = pathlib.Path(os.path.abspath(path))
        if target.is_symlink():
            target = target.resolve()
        self.target = target
        self.overwrite = overwrite
        self.staging = None
        self._created = []
        if target.parent == target:
            raise OutputError(f"{self.name}: is the root of the file system; name a directory to write")
        if os.path.lexists(target):
            self._check_existing(inputs)
        else:
            self._check_creatable()

    def _check_existing(self, inputs):
        if not self.target.is_dir():
            raise OutputError(f"{self.name}: exists and is not a directory; --out names the directory to write")
        try:
            entries = sorted(entry.name for entry in self.target.iterdir())
        except OSError as error:
            raise OutputError(f"{self.name}: cannot be read: {error.strerror or error}") from None
        if entries and not self.overwrite:
            shown = ", ".join(entries[:4]) + (", ..." if len(entries) > 4 else "")
            raise OutputError(f"{self.name}: holds files of another run ({shown}); use --overwrite to replace "
                              f"the directory as a whole, or another --out")
        if entries:
            if not any(marker in entries for marker in RESULT_MARKERS):
                raise OutputError(f"{self.name}: holds files that are not a fivebar result (no "
                                  f"{' or '.join(RESULT_MARKERS)}); not replaced even with --overwrite")
            protected = [("the current directory", os.getcwd())] + [(f"the input {p}", p) for p in inputs if p]
            for what, path in protected:
                path = pathlib.Path(os.path.abspath(path))
                if path == self.target or self.target in path.parents:
                    relation = "is" if path == self.target else "holds"
                    raise OutputError(f"{self.name}: {relation} {what}; not replaced even with --overwrite")
        if not os.access(self.target.parent, os.W_OK | os.X_OK):
            raise OutputError(f"{self.name}: cannot be written: no permission to write in {self.target.parent}")

    def _check_creatable(self):
        _, ancestor = _missing_ancestors(self.target)
        if not ancestor.is_dir():
            raise OutputError(f"{self.name}: cannot be created: {ancestor} is not a directory")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise OutputError(f"{self.name}: cannot be created: no permission to write in {ancestor}")

    def __enter__(self):
        missing, _ = _missing_ancestors(self.target.parent)
        try:
            for directory in missing:
                directory.mkdir()
                self._created.append(directory)
            self.staging = self._new_name("partial")
            self.staging.mkdir()
        except OSError as error:
            self._discard()
            raise OutputError(f"{self.name}: cannot be created: {error.strerror or error}") from None
        return self.staging

    def __exit__(self, exc_type, exc, traceback):
        if exc_type is not None:
            with interrupts_deferred():
                self._discard()
            return False
        try:
            interrupts.checkpoint()
        except KeyboardInterrupt:  # one that a library swallowed during the run: nothing is written
            with interrupts_deferred():
                self._discard()
            raise
        try:
            with interrupts_deferred():
                self._commit()
        except OutputError:
            self._discard()
            raise
        except OSError as error:
            self._discard()
            raise OutputError(f"{self.name}: cannot be written: {error.strerror or error}") from None
        return False

    @contextlib.contextmanager
    def writing(self):
        """A block that writes into the staging directory: its ``OSError`` becomes an ``OutputError``."""
        interrupts.checkpoint()
        try:
            yield
        except OSError as error:
            raise OutputError(f"{self.name}: cannot be written: {error.strerror or error}") from None

    def _new_name(self, purpose):
        """A fresh hidden path beside the target (same file system, so renames are atomic)."""
        return staging_name(self.target, purpose)

    def _commit(self):
        if not os.path.lexists(self.target):
            os.rename(self.staging, self.target)
            self.staging = None
            return
        if not self.target.is_dir():
            raise OutputError(f"{self.name}: became a file during the run; the result is not written")
        if not self.overwrite and any(self.target.iterdir()):
            raise OutputError(f"{self.name}: got files during the run; the result is not written "
                              f"(use --overwrite to replace them)")
        aside = self._new_name("old")
        os.rename(self.target, aside)
        try:
            os.rename(self.staging, self.target)
        except BaseException:
            os.rename(aside, self.target)
            raise
        self.staging = None
        shutil.rmtree(aside, ignore_errors=True)

    def _discard(self):
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        for directory in reversed(self._created):
            with contextlib.suppress(OSError):
                directory.rmdir()
        self._created = []


def write_result(result, directory, magnification=None, figures=True):
    """The contract files of an analysis: ``FuzzyResult.save``, ``envelope.nc`` and the figures its outputs allow.

    ``figures=False`` writes the files without the figures (a study's cases, on request).
    """
    from uncertainty.report import xarray_io

    result.save(directory)
    xarray_io.write_netcdf(result.to_xarray(), directory / "envelope.nc")
    if not figures:
        return
    save_figure(result.plot_workspace(), directory / "fig6_workspace.png")
    save_figure(result.plot_joint_reference(), directory / "fig7_joint_reference.png")
    if {"e1", "e2"} <= set(result.outputs):
        save_figure(result.plot_joint_error(), directory / "fig8_joint_error.png")
    if "e_sum" in result.outputs:
        save_figure(result.plot_error_sum(), directory / "fig8b_error_sum.png")
    if {"xp", "yp"} <= set(result.outputs):
        save_figure(result.plot_end_effector(magnification=magnification), directory / "fig9_end_effector.png")
    if {"tau1", "tau2"} & set(result.outputs):
        save_figure(result.plot_torques(), directory / "fig9b_torques.png")
    save_figure(result.plot_contributions(), directory / "fig10_contributions.png")
