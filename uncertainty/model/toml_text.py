"""Scenario settings as TOML text, read back exactly (``tomllib.loads(dumps(settings)) == settings``).

Written for the tables a scenario file has: tables of tables, and leaves that are
strings, booleans, integers, floats (by their shortest exact ``repr``) or lists
of those.  A table nested in a table is written under its own ``[a.b]`` header;
keys that are not bare TOML keys are quoted.
"""

import json
import math
import re
from collections.abc import Mapping

import tomllib

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(key):
    if not isinstance(key, str):
        raise TypeError(f"a TOML key must be a string, got {key!r}")
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _value(value, where):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(mark in text for mark in ".en") else f"{text}.0"
    if isinstance(value, str):
        # A TOML basic string: JSON's escapes are TOML's, and TOML also wants DEL escaped.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(item, where) for item in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v, where)}" for k, v in value.items()) + " }"
    raise TypeError(f"{where}: cannot be written as TOML: {type(value).__name__} {value!r}")


def _table(lines, table, path):
    leaves = [(key, value) for key, value in table.items() if not isinstance(value, Mapping)]
    tables = [(key, value) for key, value in table.items() if isinstance(value, Mapping)]
    if path and (leaves or not tables):
        lines.append("")
        lines.append("[" + ".".join(_key(part) for part in path) + "]")
    for key, value in leaves:
        lines.append(f"{_key(key)} = {_value(value, '.'.join((*path, key)))}")
    for key, value in tables:
        _table(lines, value, (*path, key))


def dumps(settings, header=""):
    """The settings as TOML text, checked to read back equal.

    Parameters
    ----------
    settings : dict
        Tables and leaves as a scenario file holds them.
    header : str, optional
        Comment lines put first (each prefixed with ``# ``).

    Returns
    -------
    str

    Raises
    ------
    TypeError
        A value that TOML cannot hold, named by its dotted key.
    ValueError
        If the text would not read back equal to ``settings`` (a bug, never silent).
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    _table(lines, settings, ())
    text = "\n".join(lines).lstrip("\n") + "\n"
    if tomllib.loads(text) != _plain(settings):
        raise ValueError("the TOML text does not read back as the settings it was written from")
    return text


def _plain(value):
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, tuple):
        return [_plain(item) for item in value]
    if isinstance(value, list):
        return [_plain(item) for item in value]
    return value
