"""The bookkeeping of the benchmarks' reference envelope (``bench.reference``): fast checks."""

import dataclasses

import numpy as np
import pytest

import uncertainty
from bench import reference
from uncertainty.model.scenario import preset
from uncertainty.model.scenario_file import from_dict


@pytest.fixture(scope="module")
def search():
    return reference.Search(preset("paper"))


def test_union_keeps_the_extremes_and_their_points():
    rng = np.random.default_rng(3)
    boxes = np.array([[[0.0, 1.0], [0.0, 1.0]], [[0.25, 0.75], [0.25, 0.75]]])
    union = reference.Union(boxes, 7)
    points = rng.random((40, 2))
    values = rng.normal(size=(40, len(reference.OUTPUTS), 7))
    for part in np.array_split(np.arange(40), 3):
        union.update(points[part], values[part])
    for a, box in enumerate(boxes):
        inside = np.all((points >= box[:, 0]) & (points <= box[:, 1]), axis=1)
        np.testing.assert_array_equal(union.bounds[:, a, :, 0], values[inside].min(axis=0))
        np.testing.assert_array_equal(union.bounds[:, a, :, 1], values[inside].max(axis=0))
        chosen = np.flatnonzero(inside)[values[inside].argmax(axis=0)]
        np.testing.assert_array_equal(union.arguments[:, a, :, 1], points[chosen])


def test_batched_searches_get_the_values_of_a_direct_simulation(search):
    box = search.boxes[0]
    rng = np.random.default_rng(5)
    points = box[:, 0] + rng.random((24, 3, len(box))) * (box[:, 1] - box[:, 0])  # 24 searches, 3 steps each
    batcher = reference.Batcher(search)
    before = search.n_simulations

    def steps(i):
        return np.stack([batcher.values(points[i, j][None])[0] for j in range(points.shape[1])])

    batched = np.stack(batcher.map(steps, range(len(points))))
    direct = search.simulate(points.reshape(-1, len(box))).reshape(batched.shape)
    np.testing.assert_array_equal(batched, direct)
    assert search.n_simulations - before == 2 * points.shape[0] * points.shape[1]
    assert batcher.n_batches < points.shape[0] * points.shape[1]  # searches did share batches


def test_a_stored_reference_is_stale_exactly_when_its_problem_or_numbers_change():
    scenario = preset("paper")
    data = {"settings": {"scenario": scenario.to_dict()}, "fingerprint": reference.fingerprint(scenario)}
    assert reference.stale_reasons(data, scenario) == []
    other_seed = from_dict({"preset": "paper", "analysis": {"seed": 7, "generations": 3}})
    assert reference.stale_reasons(data, other_seed) == []  # the analysis' own settings do not matter
    wider = dataclasses.replace(scenario, dispersion={**scenario.dispersion, "v1": 6.0})
    assert any("scenario" in reason for reason in reference.stale_reasons(data, wider))
    moved = dict(data, fingerprint=data["fingerprint"] * (1 + 1e-8))
    assert any("moved by" in reason for reason in reference.stale_reasons(moved, scenario))
    rounded = dict(data, fingerprint=data["fingerprint"] * (1 + 1e-12))
    assert reference.stale_reasons(rounded, scenario) == []


def test_analyze_refuses_an_unknown_stage():
    with pytest.raises(ValueError, match="stages: unknown 'polishing'"):
        uncertainty.analyze(preset("paper"), progress=False, stages=("segments", "polishing"))


def test_the_problem_key_reads_settings_written_before_payload_and_fuzzy_shapes():
    from bench.reference import problem_key
    from uncertainty.model.parameters import PARAMETERS
    from uncertainty.model.scenario import preset

    now = preset("paper").to_dict()
    before = {**now, "robot": {name: now["robot"][name] for name in PARAMETERS[:22]},
              "fuzzy": {"alpha_levels": now["fuzzy"]["alpha_levels"], "dispersion": now["fuzzy"]["dispersion"]}}
    assert problem_key(before) == problem_key(now)
    with_payload = {**before, "robot": {**before["robot"], "m_payload": 0.5}}
    assert problem_key(with_payload) != problem_key(now)
    other_dispersion = {**before, "fuzzy": {**before["fuzzy"], "dispersion": {**now["fuzzy"]["dispersion"], "v1": 6}}}
    assert problem_key(other_dispersion) != problem_key(now)
