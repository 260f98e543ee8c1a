"""Fuzzy dynamic analysis of the five-bar robot (numeric side: CasADi and numpy).

The usual entry points::

    import uncertainty
    scenario = uncertainty.model.scenario.preset("paper")
    result = uncertainty.analyze(scenario)
    dataset = uncertainty.study("study.toml", directory="results/study")   # many analyses: xarray
"""

from uncertainty.model import scenario
from uncertainty.report.result import FuzzyResult
from uncertainty.search.analysis import analyze
from uncertainty.studies.run import study

__all__ = ["analyze", "scenario", "study", "FuzzyResult"]
