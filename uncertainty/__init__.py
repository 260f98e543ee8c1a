"""Fuzzy dynamic analysis of the five-bar robot (numeric side: CasADi and numpy).

The usual entry points::

    import uncertainty
    scenario = uncertainty.scenario.preset("paper")
    result = uncertainty.analyze(scenario)
    dataset = uncertainty.study("study.toml", directory="results/study")   # many analyses: xarray
"""

from uncertainty import scenario
from uncertainty.analysis import analyze
from uncertainty.result import FuzzyResult
from uncertainty.study_run import study

__all__ = ["analyze", "scenario", "study", "FuzzyResult"]
