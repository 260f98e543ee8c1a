"""Parameter vectors of the five-bar by name (order of ``generated.fivebar.PARAMETERS``, Table I)."""

from collections.abc import Mapping

import numpy as np

from generated import table

PARAMETERS = table.PARAMETERS
INDEX = {name: i for i, name in enumerate(PARAMETERS)}


def paper_vector():
    """The paper preset's parameter vector (Table I as read in docs/model.md)."""
    return np.array([table.PAPER[name] for name in PARAMETERS], dtype=float)


def parameter_index(name, what="parameter"):
    """Index of a parameter name; ``KeyError`` naming it and the valid names otherwise."""
    try:
        return INDEX[name]
    except KeyError:
        raise KeyError(f"unknown {what} {name!r}; valid names: {', '.join(PARAMETERS)}") from None


def with_values(base, values, what="parameter"):
    """A copy of a parameter vector with some entries set by name.

    Parameters
    ----------
    base : array_like, shape (n_parameters,)
        The vector to start from.
    values : Mapping[str, float]
        New values by parameter name.
    what : str
        How the names are called in error messages.

    Returns
    -------
    numpy.ndarray
    """
    vector = as_parameter_vector(base)
    if not isinstance(values, Mapping):
        raise TypeError(f"{what} values must be a mapping of name to value, got {type(values).__name__}")
    for name, value in values.items():
        index = parameter_index(name, what)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise TypeError(f"{what} {name!r} must be a number, got {value!r}")
        if not np.isfinite(value):
            raise ValueError(f"{what} {name!r} must be finite, got {value!r}")
        vector[index] = float(value)
    return vector


def as_parameter_vector(vector, name="parameter vector"):
    """Validate and copy one parameter vector (finite, of the right length)."""
    array = np.array(vector, dtype=float)
    if array.shape != (len(PARAMETERS),):
        raise ValueError(f"{name} must have shape ({len(PARAMETERS)},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has non-finite entries: {dict(zip(PARAMETERS, array))}")
    return array


def parse_assignments(text, what="plant parameter"):
    """Parse ``"v1=105,d2=47.5"`` into a dict, naming any malformed or unknown entry."""
    values = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"{what} assignment {item!r} must look like name=value")
        parameter_index(name, what)
        if name in values:
            raise ValueError(f"{what} {name!r} is given twice")
        try:
            values[name] = float(value)
        except ValueError:
            raise ValueError(f"{what} {name!r}: {value.strip()!r} is not a number") from None
    return values
