"""The ``[fuzzy.parameters]`` table of a scenario: fuzzy numbers of any shape, one parser per shape.

Each entry names a parameter and gives its fuzzy number in the parameter's own unit,
as exactly one of::

    m_payload = { triangular = [0.4, 0.5, 0.7] }            # left, peak, right
    m2_1 = { trapezoidal = [0.95, 0.98, 1.02, 1.05] }       # support [a, d], core [b, c]
    l2_1 = { points = [0.24, 0.243, 0.244, 0.246], memberships = [0, 0.5, 1, 0] }

A piecewise-linear number must be convex with a peak of exactly 1 (``FuzzyNumber``
checks it); every error raises ``ScenarioError`` naming ``fuzzy.parameters.<name>``.
"""

import math
from numbers import Real

from uncertainty.model.fuzzy import FuzzyNumber
from uncertainty.model.inputs import ScenarioError


def _numbers(key, value, length=None):
    """A list of finite numbers (of ``length`` items when given); ``ScenarioError`` naming ``key`` otherwise."""
    if not isinstance(value, list):
        raise ScenarioError(f"{key}: expected a list of numbers, got {type(value).__name__} {value!r}")
    if length is not None and len(value) != length:
        raise ScenarioError(f"{key}: expected {length} numbers, got {len(value)}: {value!r}")
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, Real) or not math.isfinite(item):
            raise ScenarioError(f"{key}[{i}]: expected a finite number, got {item!r}")
    return [float(item) for item in value]


def _triangular(key, table):
    return FuzzyNumber.triangular(*_numbers(f"{key}.triangular", table["triangular"], 3))


def _trapezoidal(key, table):
    return FuzzyNumber.trapezoidal(*_numbers(f"{key}.trapezoidal", table["trapezoidal"], 4))


def _points(key, table):
    if "memberships" not in table:
        raise ScenarioError(f"{key}: points need memberships (one per point)")
    points = _numbers(f"{key}.points", table["points"])
    memberships = _numbers(f"{key}.memberships", table["memberships"], len(points))
    return FuzzyNumber.piecewise_linear(points, memberships)


#: Shape -> (the keys of its inline table, its parser).
SHAPES = {
    "triangular": (("triangular",), _triangular),
    "trapezoidal": (("trapezoidal",), _trapezoidal),
    "points": (("points", "memberships"), _points),
}


def parse_fuzzy_number(key, table):
    """One entry of ``[fuzzy.parameters]`` as a ``FuzzyNumber``.

    Parameters
    ----------
    key : str
        The entry's dotted key (``fuzzy.parameters.<name>``), for messages.
    table : dict
        The inline table: one shape (``SHAPES``).

    Returns
    -------
    uncertainty.model.fuzzy.FuzzyNumber

    Raises
    ------
    uncertainty.model.scenario.ScenarioError
        For another type, no or several shapes, an unknown key, bad numbers, or a
        number that is not ordered, convex or normal (peak 1).
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"{key}: expected a table such as {{ triangular = [a, b, c] }}, "
                            f"got {type(table).__name__} {table!r}")
    shapes = [shape for shape, (keys, _) in SHAPES.items() if keys[0] in table]
    allowed = sorted({k for keys, _ in SHAPES.values() for k in keys})
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ScenarioError(f"{key}.{unknown[0]}: unknown key; allowed: {', '.join(allowed)}")
    if len(shapes) != 1:
        raise ScenarioError(f"{key}: give exactly one shape (triangular, trapezoidal or points + memberships), "
                            f"got {', '.join(sorted(table)) or 'none'}")
    keys, parser = SHAPES[shapes[0]]
    extra = sorted(set(table) - set(keys))
    if extra:
        raise ScenarioError(f"{key}.{extra[0]}: not a key of the {shapes[0]} shape")
    try:
        return parser(key, table)
    except ScenarioError:
        raise
    except (TypeError, ValueError) as error:
        raise ScenarioError(f"{key}: {error}") from None


def parse_fuzzy_parameters(table, parameters):
    """The ``[fuzzy.parameters]`` table: {name: FuzzyNumber} in the order given.

    Parameters
    ----------
    table : dict
        Parameter name -> inline shape table.
    parameters : sequence of str
        The valid names (``PARAMETERS``).

    Returns
    -------
    dict
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"fuzzy.parameters: expected a table, got {type(table).__name__} {table!r}")
    numbers = {}
    for name, entry in table.items():
        if name not in parameters:
            raise ScenarioError(f"fuzzy.parameters.{name}: unknown key; allowed: {', '.join(sorted(parameters))}")
        numbers[name] = parse_fuzzy_number(f"fuzzy.parameters.{name}", entry)
    return numbers
