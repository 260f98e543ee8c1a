"""The documentation against the code: every key the parsers accept is documented, and nothing else.

The keys are gathered from the parsers as a user meets them: a table given the
unknown key ``no_such_key`` is refused with the list of the keys it allows, and a
setting given the value ``"no_such_value"`` with the list of the values it knows.
Probing table by table (and kind by kind) finds every table the parser reads,
however its code is arranged.
"""

import os
import pathlib
import re

import pytest
import tomllib

import uncertainty
from uncertainty.designs import description as design_description
from uncertainty.studies import description

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
SCENARIOS = DOCS / "scenarios.md"

PROBE_KEY = "no_such_key"
PROBE_VALUE = "no_such_value"
UNKNOWN_KEY = re.compile(r"(?:^|[\w.]\.)" + PROBE_KEY + r": unknown key[^;]*; allowed: (?P<allowed>[^;]+)$")
UNKNOWN_VALUE = re.compile(r"'" + PROBE_VALUE + r"'; known: (?P<known>[^;]+)$")

#: The heading of the section of the top level of each kind of file, in docs/scenarios.md.
TOP_LEVEL_HEADING = {"scenario": "Top level of a scenario file", "study": "Study files", "design": "Design files"}


def parse_scenario(settings):
    return uncertainty.from_dict(settings, base_dir=ROOT)


def parse_study(settings):
    return description.from_dict(settings, base_dir=ROOT)


def parse_design(settings):
    return design_description.from_dict(settings, base_dir=ROOT / "examples")


PARSERS = {"scenario": parse_scenario, "study": parse_study, "design": parse_design}


def refusal(parse, settings):
    """The message with which ``parse`` refuses ``settings`` (None when it accepts them)."""
    try:
        parse(settings)
    except ValueError as error:  # ScenarioError is a ValueError
        return str(error)
    return None


def nested(path, leaf):
    """Settings that hold ``leaf`` at the table ``path`` (a tuple of keys)."""
    for key in reversed(path):
        leaf = {key: leaf}
    return leaf


def allowed_keys(parse, path, extra=None):
    """The keys the table at ``path`` allows (with ``extra`` settings in it), or None if it is not a table."""
    message = refusal(parse, nested(path, {**(extra or {}), PROBE_KEY: 1}))
    match = UNKNOWN_KEY.search(message or "")
    if match is None:
        return None
    prefix = ".".join(path)
    if path and not message.startswith(f"{prefix}.{PROBE_KEY}:"):
        return None  # another table refused the probe
    return tuple(key.strip() for key in match["allowed"].split(","))


def known_values(parse, path, key):
    """The values a setting knows, from the message that refuses ``"no_such_value"`` (or a list of it)."""
    for probe in (PROBE_VALUE, [PROBE_VALUE]):
        match = UNKNOWN_VALUE.search(refusal(parse, nested(path, {key: probe})) or "")
        if match is not None:
            return tuple(value.strip() for value in match["known"].split(","))
    return ()


def parser_tables(parse, path=()):
    """{path: allowed keys} of the table at ``path`` and of every table below it."""
    keys = allowed_keys(parse, path)
    if keys is None:
        return {}
    tables = {path: keys}
    for key in keys:
        tables.update(parser_tables(parse, path + (key,)))
    return tables


def parser_variants(parse, tables):
    """{(path, key, value): allowed keys} of the tables whose keys depend on a setting's value (kinds).

    A setting has variants when its known values give its table different keys;
    then every known value is one.
    """
    variants = {}
    for path, keys in tables.items():
        for key in keys:
            by_value = {value: allowed_keys(parse, path, {key: value}) for value in known_values(parse, path, key)}
            if len({allowed for allowed in by_value.values() if allowed is not None}) > 1:
                variants.update({(path, key, value): allowed for value, allowed in by_value.items()})
    return variants


@pytest.fixture(scope="module")
def parsers():
    """Per file kind: its tables, its variants and the known values of its settings, found by probing."""
    found = {}
    for kind, parse in PARSERS.items():
        tables = parser_tables(parse)
        assert tables, f"the {kind} parser refused no unknown key; has its message changed?"
        known = {(path, key): values for path, keys in tables.items() for key in keys
                 if (values := known_values(parse, path, key))}
        found[kind] = {"tables": tables, "variants": parser_variants(parse, tables), "known": known}
    return found


def headings(text):
    """[(line index, level, title)] of the Markdown headings of ``text``, outside fenced code."""
    found, fenced = [], False
    for index, line in enumerate(text.splitlines()):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (match := re.match(r"(#+) (.*)", line)):
            found.append((index, len(match[1]), match[2].strip()))
    return found


def section(text, marker, own=False):
    """The text of the one section whose heading contains ``marker``: up to the next heading of the same or a
    higher level (``own``: up to the next heading of any level)."""
    lines, found = text.splitlines(), headings(text)
    matches = [i for i, (_, _, title) in enumerate(found) if marker in title]
    assert len(matches) == 1, f"docs/scenarios.md needs exactly one heading with {marker!r}, found {len(matches)}"
    start, level, _ = found[matches[0]]
    end = len(lines)
    for index, other_level, _ in found[matches[0] + 1:]:
        if own or other_level <= level:
            end = index
            break
    return "\n".join(lines[start:end])


def table_marker(kind, path):
    return TOP_LEVEL_HEADING[kind] if not path else f"`[{'.'.join(path)}]`"


def documented_path(kind, path, text):
    """The table path whose section documents ``path``: itself, or its nearest ancestor with a heading."""
    titles = [title for _, _, title in headings(text)]
    while path and not any(table_marker(kind, path) in title for title in titles):
        path = path[:-1]
    return path


def named(text):
    """Everything written in backticks in ``text``."""
    return set(re.findall(r"`([^`\n]+)`", text))


def first_cells(text):
    """The names in backticks in the first cell of every body row of the Markdown tables of ``text``."""
    names, rows = set(), []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            rows.append(line)
            continue
        for row in rows[2:]:  # after the header and its rule
            names |= named(row.strip("|").split("|")[0])
        rows = []
    return names


def test_probing_finds_the_tables_and_kinds_of_a_scenario(parsers):
    # A check of the probe itself: the tables and kinds the contract names are among those it finds.
    tables = parsers["scenario"]["tables"]
    for path in [(), ("robot",), ("trajectory",), ("controller",), ("friction",), ("fuzzy",),
                 ("fuzzy", "dispersion"), ("fuzzy", "parameters"), ("analysis",)]:
        assert path in tables
    assert {"centre", "radius", "period", "duration", "dt"} <= set(tables[("trajectory",)])
    kinds = {value for path, key, value in parsers["scenario"]["variants"] if path == ("trajectory",)}
    assert {"circle", "line", "via_points", "samples"} <= kinds
    assert {"base", "sweep", "cases", "linked"} <= set(parsers["study"]["tables"][()])


@pytest.mark.parametrize("kind", sorted(PARSERS))
def test_every_key_the_parser_accepts_is_documented_in_its_section(parsers, kind):
    text = SCENARIOS.read_text()
    missing = []
    for path, keys in parsers[kind]["tables"].items():
        where = documented_path(kind, path, text)
        body = named(section(text, table_marker(kind, where)))
        missing += [f"{table_marker(kind, where)}: {key}" for key in keys if key not in body]
    variants = parsers[kind]["variants"]
    for (path, key, value), keys in variants.items():
        shared = set.intersection(*(set(k) for (p, s, _), k in variants.items() if (p, s) == (path, key)))
        body = named(section(text, f'`{key} = "{value}"`'))
        missing += [f'{key} = "{value}": {name}' for name in keys if name not in shared and name not in body]
    for (path, key), values in parsers[kind]["known"].items():
        body = named(section(text, table_marker(kind, documented_path(kind, path, text))))
        missing += [f"{'.'.join(path + (key,))} = {value}" for value in values
                    if value not in body and f'"{value}"' not in body]
    assert not missing, f"docs/scenarios.md does not name: {', '.join(missing)}"


@pytest.mark.parametrize("kind", sorted(PARSERS))
def test_the_tables_of_the_docs_name_no_key_the_parser_refuses(parsers, kind):
    text = SCENARIOS.read_text()
    allowed = {}
    for path, keys in parsers[kind]["tables"].items():
        allowed.setdefault(table_marker(kind, documented_path(kind, path, text)), set()).update(keys)
    for (_, key, value), keys in parsers[kind]["variants"].items():
        allowed[f'`{key} = "{value}"`'] = set(keys)
    refused = []
    for marker, keys in allowed.items():
        refused += [f"{marker}: {name}" for name in sorted(first_cells(section(text, marker, own=True)) - keys)]
    assert not refused, f"docs/scenarios.md documents keys the parser refuses: {', '.join(refused)}"


def toml_blocks(path):
    return [tomllib.loads(block) for block in re.findall(r"```toml\n(.*?)```", path.read_text(), flags=re.S)]


def test_the_toml_examples_of_the_scenario_docs_are_valid_files():
    blocks = toml_blocks(SCENARIOS)
    assert len(blocks) >= 2
    study_keys = {"sweep", "cases"}
    for settings in blocks:
        parse = (parse_study if study_keys & set(settings) else parse_design if "variables" in settings
                 else parse_scenario)
        parse(settings)  # raises ScenarioError naming the key of a stale example


def test_the_readme_is_a_front_page():
    lines = README.read_text().splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines"
    head = "\n".join(lines[:30])
    assert "make paper" in head and "make test" in head


#: What the repository must not point at: the paper's notes outside it (docs/model.md holds their readings).
FORBIDDEN = ("../" + "shared", "shared" + "/paper", "PRESET" + ".md")
CHECKED = ("README.md", "docs", "examples", "uncertainty", "tests", "bench", "derive", "generated", "Makefile",
           "pyproject.toml")


def repository_files():
    for name in CHECKED:
        place = ROOT / name
        if place.is_file():
            yield place
            continue
        for folder, subfolders, files in os.walk(place):
            subfolders[:] = [sub for sub in subfolders if sub != "__pycache__"]
            yield from (pathlib.Path(folder) / file for file in files)


def test_no_file_points_outside_the_repository():
    assert (ROOT / "docs").is_dir() and (ROOT / "examples").is_dir()
    offending = [f"{path.relative_to(ROOT)}: {word}" for path in repository_files()
                 for word in FORBIDDEN if word.encode() in path.read_bytes()]
    assert not offending, offending


def slug(title):
    """The anchor of a Markdown heading, as GitHub writes it (from the heading's text, links reduced to theirs)."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", title)
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def links(text):
    """The targets of the Markdown links and images of ``text``, outside fenced code."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.findall(r"!?\[[^\]\n]*\]\(([^)\s]+)\)", text)


@pytest.mark.parametrize("page", [README, *sorted(DOCS.glob("*.md"))], ids=lambda page: page.name)
def test_every_relative_link_points_at_a_file_that_exists(page):
    targets = links(page.read_text())
    assert targets, f"{page.name} links to nothing"
    broken = []
    for target in targets:
        if re.match(r"[a-z]+:", target):
            continue  # an address on the web
        name, _, anchor = target.partition("#")
        path = (page.parent / name).resolve() if name else page
        if not path.exists():
            broken.append(target)
        elif anchor and path.suffix == ".md" and anchor not in {slug(title) for _, _, title in
                                                                 headings(path.read_text())}:
            broken.append(target)
    assert not broken, f"{page.name}: broken links {broken}"


@pytest.mark.parametrize("page", [README, *sorted(DOCS.glob("*.md"))], ids=lambda page: page.name)
def test_every_source_file_the_docs_name_exists(page):
    # Files of the repository named in backticks (`uncertainty/search/lines.py`), from its root.
    paths = [name for name in named(page.read_text())
             if re.fullmatch(r"(derive|generated|uncertainty|tests|bench|examples|docs)/[\w/.-]+\.\w+", name)]
    missing = [name for name in paths if not (ROOT / name).exists()]
    assert not missing, f"{page.name} names files that do not exist: {missing}"
