"""The error of a bad scenario setting, and the reading of the input files a scenario names."""


class ScenarioError(ValueError):
    """An invalid scenario setting; the message names the key."""


class InfeasibleScenarioError(ScenarioError):
    """A well-formed scenario whose robot cannot follow its path: a point out of reach, out of the working
    mode or within the singularity margin (a design that asks for it is infeasible, not a bad input)."""


def file_error(path, error, key=None):
    """A one-line ``ScenarioError`` for an input file that cannot be read.

    Parameters
    ----------
    path : str or os.PathLike
        The file, as the user named it.
    error : OSError
        What opening or reading it raised.
    key : str, optional
        The dotted key that names the file (e.g. ``"trajectory.file"``); the
        message starts with it when given, else with the path.

    Returns
    -------
    ScenarioError
        ``"<key>: <path>: no such file"``, ``"... is a directory, not a file"`` or
        ``"... cannot be read: <reason>"``.
    """
    if isinstance(error, FileNotFoundError):
        reason = "no such file"
    elif isinstance(error, IsADirectoryError):
        reason = "is a directory, not a file"
    else:
        reason = f"cannot be read: {error.strerror or error}"
    prefix = f"{key}: " if key else ""
    return ScenarioError(f"{prefix}{path}: {reason}")


def read_input_file(path, key=None):
    """The bytes of an input file; a missing or unreadable file raises ``ScenarioError`` (``file_error``).

    Parameters
    ----------
    path : str or os.PathLike
    key : str, optional
        The dotted key that names the file, for the message.

    Returns
    -------
    bytes
    """
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except OSError as error:
        raise file_error(path, error, key) from None
