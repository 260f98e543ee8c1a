"""The DE's stall rule (``uncertainty.search.analysis._global_search``): a level's DE stops after ``stall_generations``
generations in a row that move no bound by more than ``STALL_TOLERANCE`` of its output's peak width, and runs all
its generations while they keep moving one, however few."""

import types

import numpy as np
import pytest

from uncertainty.search import analysis, de
from uncertainty.search.envelope import Envelope

N_T = 400


class _GenerationStudy:
    """Each generation (a call of ``simulate`` after the first, the DE's initial population) raises the upper
    bounds of ``moved`` new instants by ``by`` (the envelope's width is 1 everywhere), whatever the points."""

    outputs = ("xp",)

    def __init__(self, moved, by):
        self.envelope = Envelope(np.array([[[0.0, 1.0], [0.0, 1.0]]]), 1, N_T)
        self.envelope.update(np.array([[0.5, 0.5]]), np.zeros((1, 1, N_T)))
        self.envelope.update(np.array([[0.5, 0.5]]), np.ones((1, 1, N_T)))
        self.moved, self.by, self.calls = moved, by, 0

    def simulate(self, points):
        values = np.zeros((len(points), 1, N_T))
        if self.calls:
            instants = (np.arange(self.moved) + self.calls * self.moved) % N_T
            values[0, 0, instants] = self.envelope.bounds[0, 0, instants, 1] + self.by
        self.calls += 1
        self.envelope.update(points, values)
        return values, None


def _generations(moved, by=1.0, stall_generations=10):
    study = _GenerationStudy(moved, by)
    settings = types.SimpleNamespace(generations=50, stall_generations=stall_generations, population_per_variable=2,
                                     crossover=0.8, mutation=0.8)
    runs, generations = analysis._global_search(study, study.envelope.boxes, np.array([0.0]), settings,
                                                de.make_rng(1), lambda *args: None)
    assert runs == 1
    return generations


@pytest.mark.parametrize("stall_generations", [3, 10])
def test_generations_that_move_no_bound_beyond_the_tolerance_stop_the_de(stall_generations):
    assert _generations(0, stall_generations=stall_generations) == stall_generations
    # Moves within the tolerance (of the peak width, about 1) are quiet too, however many.
    assert _generations(50, by=0.5 * analysis.STALL_TOLERANCE, stall_generations=stall_generations) == \
        stall_generations


def test_a_generation_that_moves_one_bound_beyond_the_tolerance_keeps_the_de_going():
    assert _generations(1, by=2 * analysis.STALL_TOLERANCE) == 50
    assert _generations(0, stall_generations=0) == 50
