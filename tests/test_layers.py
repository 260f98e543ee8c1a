"""The layers of the code are a checked contract, there is no import circle, and ``import uncertainty`` is cheap."""

import json
import pathlib
import subprocess
import sys

import grimp
import pytest
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("derive", "generated", "uncertainty")
#: What ``import uncertainty`` must not load (each costs from a tenth of a second to a second).
HEAVY = ("matplotlib", "scipy", "casadi", "xarray", "dask", "distributed", "netCDF4")


def test_the_layers_contract_names_every_subpackage_in_the_order_of_the_flow():
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    inner = [c for c in contracts if c.get("containers") == ["uncertainty"]]
    assert len(inner) == 1 and inner[0]["type"] == "layers"
    assert inner[0]["layers"] == ["cli", "designs", "studies", "search", "report", "simulation", "model",
                                 "progress", "interrupts"]
    subpackages = {path.parent.name for path in (ROOT / "uncertainty").glob("*/__init__.py")}
    modules = {path.stem for path in (ROOT / "uncertainty").glob("*.py")} - {"__init__"}
    assert subpackages | modules == set(inner[0]["layers"]), "a subpackage or module outside the layers"


def test_lint_imports_keeps_every_contract():
    lint = pathlib.Path(sys.executable).with_name("lint-imports")
    done = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 broken" in done.stdout


def _cycle(graph):
    """One import circle among the modules of ``graph`` (a list of modules), or None."""
    state = {}

    def visit(module, path):
        state[module] = "open"
        for imported in sorted(graph.find_modules_directly_imported_by(module)):
            if state.get(imported) == "open":
                return path[path.index(imported):] + [imported] if imported in path else [module, imported]
            if imported not in state:
                found = visit(imported, path + [imported])
                if found:
                    return found
        state[module] = "done"
        return None

    for module in sorted(graph.modules):
        if module not in state:
            found = visit(module, [module])
            if found:
                return found
    return None


def test_no_import_circle_anywhere():
    graph = grimp.build_graph(*PACKAGES)
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_finder_finds_a_circle():
    graph = grimp.ImportGraph()
    for module in ("a", "a.x", "a.y", "a.z"):
        graph.add_module(module)
    graph.add_import(importer="a.x", imported="a.y")
    graph.add_import(importer="a.y", imported="a.z")
    assert _cycle(graph) is None
    graph.add_import(importer="a.z", imported="a.x")
    assert _cycle(graph) == ["a.x", "a.y", "a.z", "a.x"]


@pytest.mark.parametrize("statement", ["import uncertainty", "import uncertainty.model.scenario_file",
                                       "import uncertainty.cli.parser"])
def test_importing_the_front_door_loads_no_heavy_package(statement):
    code = f"import sys, json; {statement}; print(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                          check=True)
    loaded = {name.partition(".")[0] for name in json.loads(done.stdout)}
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_the_public_names_load_on_first_use():
    import uncertainty

    assert set(uncertainty.__all__) == {"analyze", "study", "design", "load_scenario", "from_dict", "preset",
                                        "FuzzyResult", "FuzzyNumber", "Simulator", "with_values"}
    for name in uncertainty.__all__:
        assert getattr(uncertainty, name) is not None
    assert uncertainty.from_dict({}).robot.tolist() == uncertainty.preset("paper").robot.tolist()
    with pytest.raises(AttributeError, match="no attribute 'scenario'"):
        uncertainty.scenario  # noqa: B018 (the old module attribute is not public)
