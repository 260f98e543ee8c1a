"""Fuzzy dynamic analysis of the five-bar robot (numeric side: CasADi and numpy).

The public surface, loaded on first use so that ``import uncertainty`` is cheap::

    import uncertainty
    scenario = uncertainty.preset("paper")              # or load_scenario("file.toml"), from_dict({...})
    result = uncertainty.analyze(scenario)              # a FuzzyResult: bounds per output, level, instant
    run = uncertainty.Simulator.from_scenario(scenario).run(uncertainty.with_values(scenario.robot, {"v1": 105}))
    dataset = uncertainty.study("study.toml", directory="results/study")   # many analyses: xarray
    outcome = uncertainty.design("design.toml", directory="results/design") # the design whose worst case is best

The subpackages follow the flow, each importing only those below it:
``model`` (parameters, fuzzy numbers, trajectories, scenarios), ``simulation``
(the closed loop, its sensitivities and adjoints), ``report`` (the result, its
files and figures), ``search`` (the alpha-level optimisation), ``studies``
(many analyses), ``designs`` (robust design over them) and ``cli`` (the ``fivebar`` command).
"""

import importlib

#: Public name -> (module, attribute) it is read from on first use.
_PUBLIC = {
    "analyze": ("uncertainty.search.analysis", "analyze"),
    "study": ("uncertainty.studies.run", "study"),
    "design": ("uncertainty.designs.run", "design"),
    "load_scenario": ("uncertainty.model.scenario_file", "load"),
    "from_dict": ("uncertainty.model.scenario_file", "from_dict"),
    "preset": ("uncertainty.model.scenario", "preset"),
    "FuzzyResult": ("uncertainty.report.result", "FuzzyResult"),
    "FuzzyNumber": ("uncertainty.model.fuzzy", "FuzzyNumber"),
    "Simulator": ("uncertainty.simulation.simulate", "Simulator"),
    "with_values": ("uncertainty.model.parameters", "with_values"),
}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    try:
        module, attribute = _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 'uncertainty' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
