"""The DE's stall rule (``uncertainty.analysis._global_search``): a level's DE stops after ``stall_generations``
generations in a row that each move at most ``STALL_YIELD`` of its bounds by more than ``STALL_TOLERANCE``, and
runs on while its generations move more."""

import types

import numpy as np
import pytest

from uncertainty import analysis, de
from uncertainty.envelope import Envelope

N_T = 400


class _GenerationStudy:
    """Each generation (a call of ``simulate`` after the first, the DE's initial population) raises the upper
    bounds of ``moved`` new instants by 1 (the envelope's width is 1 everywhere), whatever the points."""

    outputs = ("xp",)

    def __init__(self, moved):
        self.envelope = Envelope(np.array([[[0.0, 1.0], [0.0, 1.0]]]), 1, N_T)
        self.envelope.update(np.array([[0.5, 0.5]]), np.zeros((1, 1, N_T)))
        self.envelope.update(np.array([[0.5, 0.5]]), np.ones((1, 1, N_T)))
        self.moved, self.calls = moved, 0

    def simulate(self, points):
        values = np.zeros((len(points), 1, N_T))
        if self.calls:
            instants = (np.arange(self.moved) + self.calls * self.moved) % N_T
            values[0, 0, instants] = self.envelope.bounds[0, 0, instants, 1] + 1.0
        self.calls += 1
        self.envelope.update(points, values)
        return values, None


def _settings(stall_generations):
    return types.SimpleNamespace(generations=50, stall_generations=stall_generations, population_per_variable=2,
                                 crossover=0.8, mutation=0.8)


def _generations(moved, stall_generations=10):
    study = _GenerationStudy(moved)
    boxes = study.envelope.boxes
    runs, generations = analysis._global_search(study, boxes, np.array([0.0]), _settings(stall_generations),
                                                de.make_rng(1), lambda *args: None)
    assert runs == 1
    return generations


@pytest.mark.parametrize("stall_generations", [3, 10])
def test_generations_that_move_hardly_any_bound_stop_the_de(stall_generations):
    # 800 bounds at the level (1 output x 400 instants x 2 sides): a generation moving 8 of them (1 %) is quiet.
    assert 2 * N_T * analysis.STALL_YIELD == 8
    assert _generations(8, stall_generations) == stall_generations
    assert _generations(0, stall_generations) == stall_generations


def test_generations_that_move_more_than_the_yield_keep_the_de_going():
    assert _generations(9) == 50
    assert _generations(9, stall_generations=0) == 50
    assert _generations(8, stall_generations=0) == 50
