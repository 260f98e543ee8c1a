"""Fuzzy dynamic analysis of the five-bar robot (numeric side: CasADi and numpy).

The usual entry points::

    import uncertainty
    scenario = uncertainty.scenario.preset("paper")
    result = uncertainty.analyze(scenario)
"""

from uncertainty import scenario
from uncertainty.analysis import analyze
from uncertainty.result import FuzzyResult

__all__ = ["analyze", "scenario", "FuzzyResult"]
