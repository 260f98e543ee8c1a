"""The case directories of a study: content-addressed, written whole, trusted only when they match.

A case's id is a hash of everything its numbers depend on (``case_key``): the
scenario exactly (``study_description.canonical``), the polish budget, the
toolkit's numeric source files and the versions of the packages that compute.
A case directory ``DIR/cases/<id>/`` holds what ``fivebar analyze`` writes plus
``case.json`` (the case, its coordinates and its full key hash).  It is
written into a hidden staging directory beside it and renamed into place
whole, so a killed run leaves at most a staging directory that no later run
reads (and that a later run removes).  A case whose settings changed has
another id, so it is computed afresh, never taken from an older directory.
"""

import contextlib
import functools
import hashlib
import json
import os
import pathlib
import platform
import re
import shutil
import subprocess
from importlib import metadata

from uncertainty.report.files import staging_name
from uncertainty.report.output import OutputError, interrupts_deferred
from uncertainty.studies.description import canonical

#: Modules whose source does not change a number, so it is not part of a case's key (every other file of
#: uncertainty/ and generated/ is): those that draw, print or parse the command line, and those that run
#: studies, whose every input to an analysis (the scenario, the polish budget) is itself part of the key.
PRESENTATION_MODULES = ("report/plots.py", "progress.py", "report/study_plots.py", "report/controller_plots.py",
                        "report/design_plots.py", "report/output.py", "cli/", "studies/", "designs/")
#: Packages whose versions are part of a case's key.
COMPUTING_PACKAGES = ("casadi", "numpy", "scipy")
#: Files a case directory must hold to be used (figures are optional).
CASE_FILES = ("case.json", "meta.json", "envelope.csv", "envelope.nc", "arrays.npz")
#: What a study directory may hold besides hidden staging entries.
STUDY_ENTRIES = ("cases", "study.nc", "study.json", "study_summary.png", "controllers.png")
#: Hidden staging names: ``.<name>.partial-<pid>-<token>`` (and ``.old-`` for a directory being replaced).
_STAGING = re.compile(r"^\.(?P<name>.+)\.(?:partial|old)-(?P<pid>\d+)-[0-9a-f]+$")


@functools.lru_cache(maxsize=1)
def source_fingerprint():
    """SHA-256 (hex) of the toolkit's numeric sources: ``generated/``, ``uncertainty/`` but ``PRESENTATION_MODULES``."""
    import generated
    import uncertainty

    digest = hashlib.sha256()
    for package in (uncertainty, generated):
        root = pathlib.Path(package.__file__).parent
        for path in sorted(root.rglob("*")):
            if not path.is_file() or "__pycache__" in path.parts or path.suffix in (".pyc", ".pyo"):
                continue
            relative = path.relative_to(root).as_posix()
            if package is uncertainty and relative.startswith(PRESENTATION_MODULES):
                continue
            digest.update(f"{package.__name__}/{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def toolkit_commit():
    """The git commit of the toolkit's source tree, or None when it is not a git checkout (or git is missing).

    Returns
    -------
    dict or None
        ``{"commit": sha, "modified": bool}``: ``modified`` when tracked files
        differ from the commit.
    """
    import uncertainty

    root = pathlib.Path(uncertainty.__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=30)
        if head.returncode != 0:
            return None
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head.stdout.strip(), "modified": bool(status.stdout.strip())}


def computing_versions():
    """Python and the versions of ``COMPUTING_PACKAGES``."""
    found = {"python": platform.python_version()}
    for package in COMPUTING_PACKAGES:
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = None
    return found


def case_key(case, polish_budget):
    """Everything the numbers of a case depend on, as plain data.

    Parameters
    ----------
    case : uncertainty.studies.description.Case
    polish_budget : int

    Returns
    -------
    dict
    """
    return {"scenario": canonical(case.scenario), "polish_budget": int(polish_budget),
            "source_sha256": source_fingerprint(), "versions": computing_versions()}


def key_digest(case, polish_budget):
    """SHA-256 (hex) of ``case_key``."""
    text = json.dumps(case_key(case, polish_budget), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def case_id(digest):
    """The directory name of a case: the first 16 hex digits of its key's digest."""
    return digest[:16]


def _alive(pid):
    """Whether a process of this id runs on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class CaseStore:
    """A study's output directory: the case directories, and the study's own files (or a design's: its evaluations).

    Creating the object checks the directory and writes nothing: it must be
    missing, empty, or a study directory (holding only ``STUDY_ENTRIES`` and
    hidden staging entries); ``open`` creates it.

    Parameters
    ----------
    directory : str or os.PathLike
    entries : tuple of str
        What the directory may hold besides hidden staging entries (a study's by default).
    required : tuple of str
        Files a case directory must hold to be used (a study case's by default).
    folder : str
        The subdirectory that holds the case directories.
    kind : str
        What the directory is, for messages ("study").

    Raises
    ------
    uncertainty.report.output.OutputError
        The path is a file, lies under one, cannot be created, or holds
        something that is not a study's.
    """

    def __init__(self, directory, entries=STUDY_ENTRIES, required=CASE_FILES, folder="cases", kind="study"):
        self.name = os.fspath(directory)
        self.directory = pathlib.Path(os.path.abspath(directory))
        self.entries, self.required, self.kind = tuple(entries), tuple(required), kind
        self.cases = self.directory / folder
        if os.path.lexists(self.directory):
            self._check_existing()
        else:
            ancestor = self.directory.parent
            while not os.path.lexists(ancestor) and ancestor.parent != ancestor:
                ancestor = ancestor.parent
            if not ancestor.is_dir():
                raise OutputError(f"{self.name}: cannot be created: {ancestor} is not a directory")
            if not os.access(ancestor, os.W_OK | os.X_OK):
                raise OutputError(f"{self.name}: cannot be created: no permission to write in {ancestor}")

    def _check_existing(self):
        if not self.directory.is_dir():
            raise OutputError(f"{self.name}: exists and is not a directory; --out names the {self.kind}'s directory")
        try:
            entries = sorted(entry.name for entry in self.directory.iterdir())
        except OSError as error:
            raise OutputError(f"{self.name}: cannot be read: {error.strerror or error}") from None
        foreign = [name for name in entries if name not in self.entries and not _STAGING.match(name)]
        if foreign:
            shown = ", ".join(foreign[:4]) + (", ..." if len(foreign) > 4 else "")
            raise OutputError(f"{self.name}: holds files that are not a fivebar {self.kind}'s ({shown}); a "
                              f"{self.kind} writes into a new or empty directory, or one of an earlier run of a "
                              f"{self.kind}")
        if os.path.lexists(self.cases) and not self.cases.is_dir():
            raise OutputError(f"{self.name}: {self.cases.name} exists and is not a directory")
        if not os.access(self.directory, os.W_OK | os.X_OK):
            raise OutputError(f"{self.name}: cannot be written: no permission")

    def open(self):
        """Create the directory and ``cases/``, and remove staging entries of runs that no longer run.

        Returns
        -------
        int
            How many staging entries of dead runs were removed.
        """
        try:
            self.cases.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise OutputError(f"{self.name}: cannot be created: {error.strerror or error}") from None
        removed = 0
        for folder in (self.directory, self.cases):
            for entry in folder.iterdir():
                match = _STAGING.match(entry.name)
                if match and not _alive(int(match.group("pid"))):
                    if entry.is_dir() and not entry.is_symlink():
                        shutil.rmtree(entry, ignore_errors=True)
                    else:
                        with contextlib.suppress(FileNotFoundError):
                            entry.unlink()
                    removed += 1
        return removed

    def path(self, identifier):
        """The directory of a case."""
        return self.cases / identifier

    def find(self, identifier, digest):
        """The directory of a finished case, if there is one whose key matches.

        Parameters
        ----------
        identifier : str
            ``case_id(digest)``.
        digest : str
            The full digest of the case's key, which its record (``case.json``, the first of the
            required files) must hold as ``key_sha256``.

        Returns
        -------
        (pathlib.Path or None, str)
            The directory, or None and why it is not used ("" when there is none).
        """
        path = self.path(identifier)
        if not os.path.lexists(path):
            return None, ""
        missing = [name for name in self.required if not (path / name).is_file()]
        if missing:
            return None, f"{path} lacks {', '.join(missing)}"
        try:
            recorded = json.loads((path / self.required[0]).read_text()).get("key_sha256")
        except (OSError, ValueError, AttributeError) as error:
            return None, f"{path / self.required[0]} cannot be read: {error}"
        if recorded != digest:
            return None, f"{path} was written for other settings (key {recorded!r})"
        return path, ""

    def write(self, identifier, files):
        """Write a case directory whole: into a staging directory, then renamed into place.

        An unusable directory of the same id (``find``) is replaced; one that another
        run wrote meanwhile is kept (this run's copy is discarded).

        Parameters
        ----------
        identifier : str
        files : dict
            File name -> bytes.

        Returns
        -------
        pathlib.Path
        """
        target = self.path(identifier)
        staging = staging_name(target, "partial")
        try:
            staging.mkdir()
            for name, content in files.items():
                (staging / name).write_bytes(content)
            with interrupts_deferred():
                self._commit(staging, target)
        except OSError as error:
            raise OutputError(f"{self.name}: cannot write {target.name}: {error.strerror or error}") from None
        finally:
            if staging.exists():
                shutil.rmtree(staging, ignore_errors=True)
        return target

    @staticmethod
    def _commit(staging, target):
        if os.path.lexists(target):
            aside = staging_name(target, "old")
            try:
                os.rename(target, aside)
            except FileNotFoundError:
                aside = None
            try:
                os.rename(staging, target)
            except OSError:
                if aside is not None:
                    os.rename(aside, target)
                raise
            if aside is not None:
                shutil.rmtree(aside, ignore_errors=True)
            return
        try:
            os.rename(staging, target)
        except OSError:
            if not target.is_dir():  # not another run's copy of the same case
                raise

    def strays(self, identifiers):
        """Case directories that are not among ``identifiers`` (cases of other settings), sorted."""
        keep = set(identifiers)
        return sorted(entry.name for entry in self.cases.iterdir()
                      if not entry.name.startswith(".") and entry.name not in keep)
