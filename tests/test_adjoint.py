"""The adjoint sweep: gradients at one instant per run, against forward sensitivities and finite differences."""

import numpy as np
import pytest

from generated import fivebar
from uncertainty.model.parameters import INDEX, PARAMETERS
from uncertainty.model.scenario_file import from_dict
from uncertainty.model.validity import NonFiniteError
from uncertainty.search import certify
from uncertainty.search.envelope import Envelope, output_gradients
from uncertainty.search.state import AnalysisState
from uncertainty.simulation import adjoint, lanes
from uncertainty.simulation.sensitivity import output_sensitivities
from uncertainty.simulation.simulate import Simulator

NAMES = ["v1", "d2", "m1_1", "m2_2", "r1_2", "l2_1", "I1_1", "xa_2", "m_payload", "g_y"]


@pytest.fixture(scope="module")
def scenario():
    return from_dict({"preset": "paper", "trajectory": {"duration": 0.3}, "robot": {"m_payload": 0.3, "g_y": -9.81}})


@pytest.fixture(scope="module")
def simulator(scenario):
    return Simulator.from_scenario(scenario)


def random_plants(scenario, n, rng):
    indices = [INDEX[name] for name in NAMES]
    plants = np.tile(scenario.robot, (n, 1))
    plants[:, indices] *= 1.0 + 0.03 * (2.0 * rng.random((n, len(indices))) - 1.0)
    return plants


def test_adjoint_gradients_equal_forward_sensitivities(scenario, simulator):
    """Every parameter at once, random instants (the first and last among them) and random output weights."""
    rng = np.random.default_rng(21)
    n, n_instants = 19, simulator.settings.n_steps + 1  # not a whole number of blocks
    plants = random_plants(scenario, n, rng)
    instants = rng.integers(0, n_instants, n)
    instants[:2] = [0, n_instants - 1]
    seeds = rng.normal(size=(n, adjoint.N_SEEDS, 6))
    raw, y_at, gradients = adjoint.instant_gradients(simulator, plants, instants, seeds)
    _, outputs = simulator.outputs(plants)
    # The roll-out the sweep linearises about: a whole run's, bit for bit, as far as its block ran.
    ran = np.isfinite(raw).all(axis=2)
    assert all(ran[i, :instants[i] + 1].all() for i in range(n)) and ran[1].all()
    assert np.all(ran[:, :-1] >= ran[:, 1:])  # NaN only after the last instant run
    np.testing.assert_array_equal(raw[ran], outputs[ran])
    np.testing.assert_array_equal(y_at, outputs[np.arange(n), instants])
    everything = list(range(fivebar.N_PARAMETERS))
    _, dy = output_sensitivities(simulator, plants, everything)
    forward = np.einsum("nsj,njv->nsv", seeds, dy[np.arange(n), instants])
    scale = np.abs(forward).max(axis=2, keepdims=True)
    assert np.all(scale[2:] > 0)
    np.testing.assert_allclose(gradients / np.where(scale > 0, scale, 1.0), forward / np.where(scale > 0, scale, 1.0),
                               rtol=0, atol=1e-11)


def test_adjoint_gradients_agree_with_finite_differences(scenario, simulator):
    rng = np.random.default_rng(22)
    plants = random_plants(scenario, 4, rng)
    instants = np.array([37, 150, 299, 211])
    for rows in ([0, 1], [2, 3]):  # (e1, e2), then (x_P, y_P)
        seeds = np.zeros((4, adjoint.N_SEEDS, 6))
        seeds[:, 0, rows[0]] = seeds[:, 1, rows[1]] = 1.0
        _, y_at, gradients = adjoint.instant_gradients(simulator, plants, instants, seeds)
        for name in ("m2_2", "l2_1", "m_payload", "d2"):
            j = INDEX[name]
            step = 1e-6 * abs(plants[0, j])
            shifted = plants.copy()
            shifted[:, j] += step
            difference = (simulator.outputs(shifted)[1][np.arange(4), instants] - y_at) / step
            expected = np.einsum("nsj,nj->ns", seeds, difference)
            np.testing.assert_allclose(gradients[:, :, j], expected, rtol=1e-3,
                                       atol=1e-3 * np.abs(gradients).max(), err_msg=f"{name}, rows {rows}")


def test_one_seed_sweeps_equal_the_two_seed_ones(scenario, simulator):
    """The one-seed kernel (bounds of one output) against a seed of the two-seed kernel, for every raw output."""
    rng = np.random.default_rng(27)
    plants = random_plants(scenario, 10, rng)
    instants = rng.integers(1, simulator.settings.n_steps + 1, 10)
    weights = rng.normal(size=(10, 6))
    pair = np.zeros((10, 2, 6))
    pair[:, 0], pair[:, 1, 0] = weights, 1.0
    _, y_pair, from_pair = adjoint.instant_gradients(simulator, plants, instants, pair)
    _, y_single, from_single = adjoint.instant_gradients(simulator, plants, instants, weights[:, None, :])
    assert from_single.shape == (10, 1, fivebar.N_PARAMETERS)
    np.testing.assert_array_equal(y_single, y_pair)
    scale = np.abs(from_pair[:, 0]).max(axis=1, keepdims=True)
    np.testing.assert_allclose(from_single[:, 0] / scale, from_pair[:, 0] / scale, rtol=0, atol=1e-13)


def test_payload_variant_gradients_equal_the_general_ones(scenario, simulator):
    """Plants off the model in friction and payload only: the payload step's sweep against the general one's."""
    rng = np.random.default_rng(26)
    names = ["v1", "v2", "d1", "d2", "m_payload"]
    indices = [INDEX[name] for name in names]
    plants = np.tile(scenario.robot, (11, 1))
    plants[:, indices] *= 1.0 + 0.2 * (2.0 * rng.random((11, len(indices))) - 1.0)
    assert np.all(simulator.variant_rows(plants, indices) == "payload")
    assert np.all(simulator.variant_rows(plants, range(fivebar.N_PARAMETERS)) == "general")
    instants = rng.integers(1, simulator.settings.n_steps + 1, 11)
    seeds = rng.normal(size=(11, adjoint.N_SEEDS, 6))
    _, y_payload, payload = adjoint.instant_gradients(simulator, plants, instants, seeds, indices)
    _, y_general, general = adjoint.instant_gradients(simulator, plants, instants, seeds)
    assert payload.shape == (11, adjoint.N_SEEDS, len(indices))
    scale = np.abs(general[:, :, indices]).max(axis=2, keepdims=True)
    # Rounding apart (two routes to the same dynamics): measured 1.3e-13 of each gradient's largest entry.
    np.testing.assert_allclose(payload / scale, general[:, :, indices] / scale, rtol=0, atol=1e-11)
    # The outputs relative to each one's largest magnitude (at least 1, so angles and P stay at 1e-13
    # absolute): the closed loop carries a rounding difference into the torques (up to 130 N m here) as it
    # carries one ulp of a friction coefficient, which moves tau2 by 2.1e-12 N m (2.4e-14 of its largest),
    # measured.  The two routes' torques differed by 2.8e-14 N m on the machine this test was written on
    # and by 2.1e-12 N m on an AVX-512 one (both kernels built with -march=native); angles and P by 2e-16.
    y_scale = np.maximum(np.abs(y_general).max(axis=0), 1.0)
    np.testing.assert_allclose(y_payload / y_scale, y_general / y_scale, rtol=0, atol=1e-13)


def test_study_gradients_by_adjoint_equal_forward_runs(scenario, monkeypatch):
    """``AnalysisState.error_sensitivities`` and the certifier's sensitivities, adjoint against forward runs."""
    names = NAMES[:6]
    indices = [INDEX[name] for name in names]
    assert adjoint.preferred(indices)
    simulator = Simulator.from_scenario(scenario)
    box = np.column_stack([scenario.robot[indices] * 0.97, scenario.robot[indices] * 1.03])
    n_instants = simulator.settings.n_steps + 1
    outputs = ("e1", "e2", "e_sum", "xp", "yp")

    def study():
        s = AnalysisState(scenario, simulator, Envelope(box[None], len(outputs), n_instants), indices)
        s.outputs = outputs
        return s

    rng = np.random.default_rng(23)
    points = box[:, 0] + rng.random((13, len(indices))) * (box[:, 1] - box[:, 0])
    instants = rng.integers(1, n_instants, 13)
    by_adjoint, by_forward = study(), study()
    by_forward.adjoint = False
    e_a, j_a = by_adjoint.error_sensitivities(points, instants)
    e_f, j_f = by_forward.error_sensitivities(points, instants)
    np.testing.assert_array_equal(e_a, e_f)
    np.testing.assert_allclose(j_a, j_f, rtol=0, atol=1e-11 * np.abs(j_f).max())
    assert by_adjoint.n_sensitivity_runs == by_forward.n_sensitivity_runs == 13
    # Bounds of every output at incumbents holding one, two or many instants.
    for s in (by_adjoint, by_forward):
        s.simulate(points)
    o = np.repeat(np.arange(len(outputs)), 8)
    k = rng.integers(1, n_instants, len(o))
    side = rng.integers(0, 2, len(o))
    a = np.zeros(len(o), dtype=np.int64)
    # Point 0 holds ten bounds (a forward run), the others a few each (adjoint sweeps).
    holder = np.where(np.arange(len(o)) < 10, 0, np.arange(len(o)) % 13)
    for s in (by_adjoint, by_forward):  # the same incumbents in both
        s.envelope.arguments[o, a, k, side] = points[holder]
    forward_runs = []
    original = certify._forward_sensitivities

    def recording(study, o, a, side, k, chunk):
        forward_runs.append((study is by_adjoint, len(np.unique(study.envelope.arguments[o, a, k, side], axis=0))))
        yield from original(study, o, a, side, k, chunk)

    monkeypatch.setattr(certify, "_forward_sensitivities", recording)
    results = []
    for s in (by_adjoint, by_forward):
        e, de, g = np.empty((len(o), 2)), np.empty((len(o), 2, len(indices))), np.empty((len(o), len(indices)))
        for served, e_part, de_part, g_part in certify.incumbent_sensitivities(s, o, a, side, k):
            e[served], de[served], g[served] = e_part, de_part, g_part
        results.append((e, de, g))
    assert forward_runs == [(True, 1), (False, 13)]
    (e_a, de_a, g_a), (e_f, de_f, g_f) = results
    np.testing.assert_array_equal(e_a, e_f)
    # The Jacobian of (e1, e2): from the forward run (point 0's bounds) and the two-seed sweeps of e_sum's;
    # the one-seed sweeps of the other outputs' bounds do not give it.
    has_jacobian = (holder == 0) | (np.asarray(outputs)[o] == "e_sum")
    assert np.all(np.isfinite(de_a[has_jacobian])) and np.all(np.isnan(de_a[~has_jacobian]))
    np.testing.assert_allclose(de_a[has_jacobian], de_f[has_jacobian], rtol=0, atol=1e-11 * np.abs(de_f).max())
    np.testing.assert_allclose(g_a, g_f, rtol=0, atol=1e-11 * np.abs(g_f).max())


def test_sweeps_from_kept_runs_equal_those_that_run_again(scenario):
    """``gradients_from_runs`` and a study's kept runs: the numbers of sweeps that roll out again, bit for bit."""
    names = ["v1", "v2", "d1", "d2", "m_payload"]
    indices = [INDEX[name] for name in names]
    simulator = Simulator.from_scenario(scenario)
    rng = np.random.default_rng(28)
    plants = np.tile(scenario.robot, (13, 1))
    plants[:, indices] *= 1.0 + 0.05 * (2.0 * rng.random((13, len(indices))) - 1.0)
    instants = rng.integers(0, simulator.settings.n_steps + 1, 13)
    seeds = rng.normal(size=(13, adjoint.N_SEEDS, 6))
    states, outputs = simulator.outputs(plants)
    y_kept, kept = adjoint.gradients_from_runs(simulator, plants, states, outputs, instants, seeds, indices)
    _, y_again, again = adjoint.instant_gradients(simulator, plants, instants, seeds, indices)
    np.testing.assert_array_equal(kept, again)
    np.testing.assert_array_equal(y_kept, y_again)
    # A run of another variant than the sweep's (a plant off the model in friction alone) is refused.
    friction_only = np.tile(scenario.robot, (1, 1))
    friction_only[0, INDEX["v1"]] *= 1.01
    states, outputs = simulator.outputs(friction_only)
    with pytest.raises(ValueError, match="plant 0: its roll-out ran the friction variant"):
        adjoint.gradients_from_runs(simulator, friction_only, states, outputs, instants[:1], seeds[:1], indices)
    # The study sweeps the points whose runs it keeps from their states: the same gradients, no new simulation.
    box = np.column_stack([scenario.robot[indices] * 0.95, scenario.robot[indices] * 1.05])
    n_instants = simulator.settings.n_steps + 1
    results = []
    for keep in (False, True):
        study = AnalysisState(scenario, simulator, Envelope(box[None], 5, n_instants), indices)
        points = plants[:, indices]
        [(_, _, raw, states)] = study.simulate_batches_with_states([points])
        if keep:
            study.hold_runs(points[:7], points, states, raw)
        before = study.n_simulations
        results.append(study.instant_sensitivities(points, instants, rows=np.arange(13) % 4) +
                       (study.n_simulations - before, study.n_sensitivity_runs))
        study.forget_runs()
        assert not study._kept
    (y_a, g_a, runs_a, sens_a), (y_b, g_b, runs_b, sens_b) = results
    np.testing.assert_array_equal(g_a, g_b)
    np.testing.assert_array_equal(y_a, y_b)
    assert (runs_a, runs_b) == (13, 6) and sens_a == sens_b == 13


def test_swept_points_are_those_needing_few_sweeps(scenario):
    indices = [INDEX[name] for name in NAMES[:6]]  # two passes: points of up to 4 sweeps swept
    simulator = Simulator.from_scenario(scenario)
    box = np.column_stack([scenario.robot[indices] * 0.97, scenario.robot[indices] * 1.03])
    study = AnalysisState(scenario, simulator, Envelope(box[None], 5, simulator.settings.n_steps + 1), indices)
    points = np.array([box[:, 0], box[:, 1], np.mean(box, axis=1)])
    ids = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 2, 2])
    k = np.array([10, 20, 30, 40, 50, 10, 10, 20, 20, 20, 30, 30, 40])
    names = np.array(["e1", "xp", "e2", "e1", "yp", "e1", "e2", "e_sum", "xp", "e2", "e1", "e2", "yp"])
    swept, e, de, gradient = certify.swept_sensitivities(study, ids, points, k, names)
    # Point 0: 5 sweeps, run forward.  Point 1: e1 and e2 at 10 (one seed each), (e1, e2) at 20 for e_sum
    # (the e2 entry there takes it too), x_P at 20.  Point 2: e1, e2 at 30 and y_P at 40, one seed each.
    np.testing.assert_array_equal(swept, ids > 0)
    assert study.n_sensitivity_runs == 4 + 3
    assert e.shape == (8, 2) and de.shape == (8, 2, 6) and gradient.shape == (8, 6)
    # The reference: every entry from a forward-sensitivity run of its point.
    y, dy = output_sensitivities(simulator, study.plants(points[1:]), indices)
    i, kk = ids[swept] - 1, k[swept]
    np.testing.assert_array_equal(e, y[i, kk, 0:2])
    expected = output_gradients(names[swept], y[i, kk, 0:2], dy[i, kk])
    scale = np.abs(expected).max(axis=1, keepdims=True)
    np.testing.assert_allclose(gradient / scale, expected / scale, rtol=0, atol=1e-11)
    # The Jacobian of (e1, e2) where a two-seed sweep gave it (e_sum's at 20, and the e2 entry beside it), else NaN.
    two_seeded = (names[swept] == "e_sum") | ((ids[swept] == 1) & (k[swept] == 20) & (names[swept] == "e2"))
    assert two_seeded.sum() == 2 and np.all(np.isnan(de[~two_seeded]))
    forward_jacobian = dy[i, kk, 0:2][two_seeded]
    largest = np.abs(forward_jacobian).max()
    np.testing.assert_allclose(de[two_seeded] / largest, forward_jacobian / largest, rtol=0, atol=1e-11)


def test_the_adjoint_is_preferred_where_forward_runs_cost_more():
    friction = [INDEX[name] for name in ("v1", "v2", "d1", "d2")]
    assert not adjoint.preferred(friction)
    assert not adjoint.preferred(friction[:2])
    assert not adjoint.preferred([INDEX["m_payload"], INDEX["v1"]])  # one pass of the payload kernel
    assert adjoint.preferred(friction + [INDEX["m_payload"]])  # two passes
    assert adjoint.preferred([INDEX["m1_1"]])  # the general kernel
    assert adjoint.preferred(range(len(PARAMETERS)))


def test_the_kernel_refuses_bad_arguments(simulator):
    kernel = adjoint.adjoint_kernel()
    n, n_instants = 3, simulator.settings.n_steps + 1
    _, r, p_model, s, dt = simulator._shared
    plants = np.tile(simulator.model_parameters, (n, 1))
    states = np.zeros((n, 6, n_instants))
    seeds, grad = np.zeros((n, adjoint.N_SEEDS, 6)), np.zeros((n, adjoint.N_SEEDS, fivebar.N_PARAMETERS))
    targets = np.array([0, 5, n_instants - 1], dtype=np.int64)
    with pytest.raises(ValueError, match="targets must lie in"):
        kernel.blocks(np.array([0, 5, n_instants], dtype=np.int64), states, r, plants, p_model, s, dt, seeds, grad)
    with pytest.raises(ValueError, match="seeds must be"):
        kernel.blocks(targets, states, r, plants, p_model, s, dt, seeds[:, :1], grad)
    with pytest.raises(ValueError, match="targets must be"):
        kernel.blocks(targets.astype(float), states, r, plants, p_model, s, dt, seeds, grad)
    with pytest.raises(ValueError, match="states must be"):
        kernel.blocks(targets, states.transpose(0, 2, 1), r, plants, p_model, s, dt, seeds, grad)


def test_a_non_finite_gradient_is_refused(scenario, simulator):
    plants = random_plants(scenario, 2, np.random.default_rng(24))
    seeds = np.zeros((2, adjoint.N_SEEDS, 6))
    seeds[1, 0, 0] = np.inf
    with pytest.raises(NonFiniteError, match="plant 1 of 2: the adjoint sweep from t = 0.1 s"):
        adjoint.instant_gradients(simulator, plants, np.array([50, 100]), seeds)


def test_a_non_finite_roll_out_names_its_row_in_the_whole_batch(scenario, simulator, monkeypatch):
    """Blocks run in the order of the instants; the error names the row of the plant in the caller's batch."""
    plants = random_plants(scenario, 12, np.random.default_rng(25))
    instants = np.arange(12)[::-1] * 20 + 5  # the last rows run first
    marked = plants[5, INDEX["v1"]]
    original = adjoint._in_order

    def injecting(calls):
        original(calls)
        _, rows, arrays = calls[0].args  # the block's roll-out: (n_steps, rows, arrays of LaneKernel.blocks)
        hit = np.flatnonzero(arrays[2][:, INDEX["v1"]] == marked)
        if hit.size:
            arrays[8][hit[0], 2, 40] = np.nan  # x_P at t = 0.04 s

    monkeypatch.setattr(adjoint, "_in_order", injecting)
    seeds = np.zeros((12, 2, 6))
    with pytest.raises(NonFiniteError, match=r"^plant 5 of 12 \(.*\): the roll-out produced xp = nan at t = 0\.04 s"
                       ) as caught:
        adjoint.instant_gradients(simulator, plants, instants, seeds)
    assert caught.value.index == 5


def test_the_sweep_computes_the_bits_of_an_O3_build(scenario, simulator, tmp_path, monkeypatch):
    """The kernels at -O1 (``lanes.VECTOR_FLAGS``) and the driver at -O3 (its ``#pragma GCC optimize``): the
    gradients of a build at -O3 throughout, bit for bit."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    builds = [adjoint.AdjointKernel(1, "payload")]
    monkeypatch.setattr(lanes, "VECTOR_FLAGS", ("-O3",) + lanes.VECTOR_FLAGS[1:])
    builds.append(adjoint.AdjointKernel(1, "payload"))
    assert builds[0].library != builds[1].library and all(build.vectorised for build in builds)
    rng = np.random.default_rng(23)
    plants = np.tile(scenario.robot, (11, 1))
    plants[:, list(fivebar.PAYLOAD_INDICES)] *= 1.0 + 0.03 * (2.0 * rng.random((11, 5)) - 1.0)
    states, _ = simulator.outputs(plants)
    states = np.ascontiguousarray(states.transpose(0, 2, 1))
    targets = rng.integers(0, states.shape[2], 11)
    seeds = np.ascontiguousarray(rng.normal(size=(11, 1, 6)))
    _, r, p_model, s, dt = simulator._shared
    gradients = []
    for kernel in builds:
        out = np.empty((11, 1, fivebar.N_PARAMETERS))
        lanes.run_blocks(kernel.blocks(targets, states, r, plants, p_model, s, dt, seeds, out), 1)
        gradients.append(out)
    assert np.isfinite(gradients[1]).all() and np.abs(gradients[1]).max() > 0
    np.testing.assert_array_equal(gradients[0].view(np.uint64), gradients[1].view(np.uint64))
