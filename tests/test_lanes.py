"""The lane-vectorised roll-outs: agreement with the scalar ones, lane independence, sensitivities."""

import pathlib
import platform
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from generated import fivebar
from uncertainty.model.parameters import INDEX
from uncertainty.model.trajectory import Circle
from uncertainty.simulation import lane_source, lanes
from uncertainty.simulation.sensitivity import output_sensitivities, sensitivity_function
from uncertainty.simulation.simulate import SimulationSettings, Simulator, _native_rollout

#: One RK4 step per output interval, the scheme CasADi's roll-outs here take (and a run independent of its batch).
ONE_STEP = SimulationSettings(substeps=1)

FRICTION = [INDEX[name] for name in ("v1", "v2", "d1", "d2")]
OTHERS = [INDEX[name] for name in ("m2_1", "m1_2", "l2_1", "r2_2", "I1_1", "xa_2")]


@pytest.fixture(scope="module")
def simulator(paper):
    return Simulator(Circle(), paper, settings=ONE_STEP)


def friction_plants(paper, n, rng):
    """n plants with friction within +-5 %, the first two at the -5 % and +5 % corners."""
    plants = np.tile(paper, (n, 1))
    factors = rng.uniform(0.95, 1.05, (n, len(FRICTION)))
    corners = min(n, 2)
    factors[:corners] = np.array([[0.95] * 4, [1.05] * 4])[:corners]
    plants[:, FRICTION] *= factors
    return plants


def payload_plants(paper, n, rng):
    """Friction plants carrying a payload of up to 0.5 kg (the model carries none)."""
    plants = friction_plants(paper, n, rng)
    plants[:, INDEX["m_payload"]] = rng.uniform(0.05, 0.5, n)
    return plants


def general_plants(paper, n, rng):
    """Friction plants with one to three other parameters (masses, lengths, inertia, base) off by up to 2 %."""
    plants = friction_plants(paper, n, rng)
    for plant in plants:
        changed = rng.choice(OTHERS, rng.integers(1, 4), replace=False)
        plant[changed] *= rng.uniform(0.98, 1.02, len(changed))
    return plants


#: Plants of each roll-out variant (``generated.fivebar.VARIANTS``).
PLANTS = {"friction": friction_plants, "payload": payload_plants, "general": general_plants}


def lane_run(simulator, plants, variant, rows=None):
    """States and outputs of ``plants[rows]`` (default all) by the lane kernel, on one thread."""
    plants = np.ascontiguousarray(plants)
    rows = np.arange(len(plants)) if rows is None else rows
    n_instants = simulator.settings.n_steps + 1
    states, outputs = np.zeros((len(plants), 6, n_instants)), np.zeros((len(plants), 6, n_instants))
    x0, r, p_model, s, dt = simulator._shared
    kernel = lanes.rollout_kernel(variant)
    lanes.run_blocks(kernel.blocks(rows, x0, r, plants, p_model, s, dt, None, states, outputs), 1)
    return states.transpose(0, 2, 1), outputs.transpose(0, 2, 1)


def native_run(simulator, plants, variant):
    """The same runs by the scalar compiled ``generated.fivebar.rk4_rollout``."""
    rollout = _native_rollout(simulator.settings.n_steps, variant)
    runs = [rollout(*simulator._shared[:2], plant, *simulator._shared[2:]) for plant in plants]
    return np.stack([x.T for x, _ in runs]), np.stack([y.T for _, y in runs])


def scaled_difference(a, b):
    """max |a - b| per last-axis component, over that component's peak |b|."""
    return np.abs(a - b).max(axis=(0, 1)) / np.abs(b).max(axis=(0, 1))


@pytest.mark.parametrize("variant", list(fivebar.VARIANTS))
def test_lane_kernel_agrees_with_the_scalar_rollout(simulator, paper, variant):
    rng = np.random.default_rng({"friction": 11, "payload": 10, "general": 12}[variant])
    plants = PLANTS[variant](paper, 20, rng)
    assert np.all(simulator.variant_rows(plants) == variant)
    states, outputs = lane_run(simulator, plants, variant)
    native_states, native_outputs = native_run(simulator, plants, variant)
    # The vectorised sin, cos and tanh of libmvec differ from libm's in the last bits; the closed
    # loop amplifies that over the 2000 steps.  Measured worst (both step variants), relative to each
    # component's peak: states 8.2e-13 (dqa1), e 5.3e-13, P 6.3e-15.  tau reaches 8.0e-12: it takes the
    # state's difference through d tanh(dqa / eps) / dqa = d / eps = 5000 N m s/rad.  The portable
    # build, with libm's functions, is bit-identical to the scalar roll-out
    # (test_portable_build_is_bit_identical_to_the_scalar_rollout).
    assert np.all(scaled_difference(states, native_states) < 2e-12)
    assert np.all(scaled_difference(outputs[:, :, 0:4], native_outputs[:, :, 0:4]) < 2e-12)
    assert np.all(scaled_difference(outputs[:, :, 4:6], native_outputs[:, :, 4:6]) < 3e-11)


@pytest.mark.parametrize("variant", list(fivebar.VARIANTS))
def test_exact_coulomb_sign_agrees_with_the_scalar_rollout(paper, variant):
    """eps = 0: the if_else of the smoothed sign takes its sign(v) branch (a select in the lanes)."""
    simulator = Simulator(Circle(), paper, settings=SimulationSettings(coulomb_smoothing=0.0, substeps=1))
    plants = PLANTS[variant](paper, 8, np.random.default_rng(19))
    states, outputs = lane_run(simulator, plants, variant)
    native_states, native_outputs = native_run(simulator, plants, variant)
    # Without the steep tanh the differences stay smaller: measured worst 1.8e-13 of the peak (e1).
    assert np.all(scaled_difference(states, native_states) < 1e-12)
    assert np.all(scaled_difference(outputs, native_outputs) < 1e-12)


@pytest.mark.parametrize("variant", list(fivebar.VARIANTS))
def test_every_step_and_output_agrees_with_casadi(simulator, paper, variant):
    """Each step from the lane kernel's own states, and the outputs at them, by CasADi's virtual machine."""
    rng = np.random.default_rng(13)
    plants = PLANTS[variant](paper, 3, rng)
    states, outputs = lane_run(simulator, plants, variant)
    n = simulator.settings.n_steps
    x0, r, p_model, s, dt = simulator._shared
    stages = np.vstack([r[:, 0:2 * n:2], r[:, 1:2 * n:2], r[:, 2:2 * n + 1:2]])
    step = fivebar.RK4_STEPS[variant].map(n)
    output = fivebar.closed_loop_outputs.map(n + 1)
    for plant, x, y in zip(plants, states, outputs):
        x_next = np.asarray(step(x[:-1].T, stages, plant, p_model, s, dt)).T
        y_casadi = np.asarray(output(x.T, r[:, 0:2 * n + 1:2], plant, p_model, s)).T
        # One step or one output evaluation: a few ulps of sin, cos and tanh (worst measured: states
        # 2.8e-16, outputs 2.2e-15 of the peak).
        assert np.all(scaled_difference(x[1:][None], x_next[None]) < 1e-14)
        assert np.all(scaled_difference(y[None], y_casadi[None]) < 1e-14)


@pytest.mark.parametrize("variant", list(fivebar.VARIANTS))
def test_a_run_is_bit_identical_in_every_lane(simulator, paper, variant):
    rng = np.random.default_rng(14)
    make = PLANTS[variant]
    plant = make(paper, 3, rng)[2]
    expected = None
    for lane in range(lanes.WIDTH):
        block = make(paper, lanes.WIDTH, rng)  # new random neighbours each time
        block[lane] = plant
        states, outputs = lane_run(simulator, block, variant)
        if expected is None:
            expected = states[lane], outputs[lane]
        np.testing.assert_array_equal(states[lane], expected[0])
        np.testing.assert_array_equal(outputs[lane], expected[1])
    # and alone in its block (the other lanes repeat it), through the rows of a bigger array
    states, outputs = lane_run(simulator, np.vstack([make(paper, 4, rng), plant]), variant, rows=[4])
    np.testing.assert_array_equal(states[4], expected[0])
    np.testing.assert_array_equal(outputs[4], expected[1])
    assert not np.any(states[:4])  # rows not asked for are not written


def test_batches_threads_and_single_runs_give_the_same_bits(simulator, paper):
    rng = np.random.default_rng(15)
    plants = np.vstack([friction_plants(paper, 14, rng), payload_plants(paper, 9, rng),
                        general_plants(paper, 14, rng)])[rng.permutation(37)]
    assert set(simulator.variant_rows(plants)) == set(fivebar.VARIANTS)
    states, outputs = simulator.outputs(plants)
    two = Simulator(Circle(), paper, settings=ONE_STEP, n_threads=2).outputs(plants)
    one = Simulator(Circle(), paper, settings=ONE_STEP, n_threads=1).outputs(plants[::-1])
    np.testing.assert_array_equal(two[0], states)
    np.testing.assert_array_equal(two[1], outputs)
    np.testing.assert_array_equal(one[0][::-1], states)
    np.testing.assert_array_equal(one[1][::-1], outputs)
    for i in (0, 5, 36):
        alone_states, alone_outputs = simulator.outputs(plants[i])
        np.testing.assert_array_equal(alone_states[0], states[i])
        np.testing.assert_array_equal(alone_outputs[0], outputs[i])
        single = simulator.run(plants[i])
        np.testing.assert_array_equal(single.e, outputs[i, :, 0:2])
        np.testing.assert_array_equal(single.qa, states[i, :, 0:2])


def test_runs_stopped_at_their_horizons_are_the_whole_runs_as_far_as_they_go(simulator, paper):
    """``Simulator.outputs(horizons=...)``: blocks of similar horizons, each run to its latest, NaN after."""
    rng = np.random.default_rng(20)
    plants = np.vstack([friction_plants(paper, 11, rng), payload_plants(paper, 4, rng), general_plants(paper, 6, rng)])
    n = simulator.settings.n_steps
    horizons = rng.integers(0, n + 1, len(plants))
    horizons[:2] = [0, n]
    states, outputs = simulator.outputs(plants, horizons=horizons)
    whole_states, whole_outputs = simulator.outputs(plants)
    ran = np.isfinite(outputs).all(axis=2)
    for i in range(len(plants)):
        last = np.flatnonzero(ran[i]).max()
        assert last >= horizons[i] and ran[i, :last + 1].all()
        np.testing.assert_array_equal(outputs[i, :last + 1], whole_outputs[i, :last + 1])
        np.testing.assert_array_equal(states[i, :last + 1], whole_states[i, :last + 1])
        assert np.isnan(states[i, last + 1:]).all()
    # A block of lanes runs to its latest horizon: fewer steps than whole runs in all.
    assert ran.sum() < ran.size
    with pytest.raises(ValueError, match="horizons must be 21 non-negative instants"):
        simulator.outputs(plants, horizons=horizons[:-1])


def _has_avx2():
    """Whether this is an x86-64 Linux machine with AVX2, where GCC and glibc's libmvec give vector code."""
    try:
        flags = pathlib.Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return platform.machine() == "x86_64" and re.search(r"^flags\s*:.*\bavx2\b", flags, re.M) is not None


def test_the_vector_build_is_vector_code():
    for variant in fivebar.VARIANTS:
        kernel = lanes.rollout_kernel(variant)
        if not kernel.vectorised:
            # An AVX2 machine without vector code is a regression (3x slower analyses), not a skip.
            assert not (_has_avx2() and lanes.compiler() is not None), "no vectorised build on an AVX2 machine"
            pytest.skip("no vectorised build on this machine (see the warning)")
        variants, scalar = lanes.math_imports(kernel.library)
        assert len(variants) == 1 and not scalar
        if shutil.which("objdump") is None:
            continue
        listing = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(kernel.library)],
                                 capture_output=True, text=True, check=True).stdout
        step = re.search(r"<lanes_step[^>]*>:\n(.*?)\n\n", listing, re.S).group(1)
        packed = re.findall(r"\bv(?:mul|add|sub|div|sqrt)pd\b.*%([xyz])mm", step)
        calls = re.findall(r"call\s+\S+ <(\w+)@plt>", step)
        # All the lane arithmetic in 256- or 512-bit registers; the few scalar operations left are on
        # the shared inputs (the model's parameters, dt), the same for every lane.
        assert len(packed) > 500 and set(packed) <= {"y", "z"}
        assert calls and all(name.startswith("_ZGV") for name in calls)


def test_portable_build_is_bit_identical_to_the_scalar_rollout(simulator, paper, tmp_path, monkeypatch):
    """Without the vector build (forced to fail here) the portable one runs, with a warning, exactly."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(lanes, "VECTOR_FLAGS", lanes.VECTOR_FLAGS + ("-fno-such-option",))
    step, output = lane_source.rollout_functions("friction")
    with pytest.warns(UserWarning, match="vectorised build unavailable"):
        kernel = lanes.LaneKernel.from_functions("lanes_test", step, output, 6)
    assert not kernel.vectorised and list(tmp_path.glob("*.failed"))
    plants = friction_plants(paper, 10, np.random.default_rng(16))
    n_instants = simulator.settings.n_steps + 1
    states, outputs = np.empty((10, 6, n_instants)), np.empty((10, 6, n_instants))
    x0, r, p_model, s, dt = simulator._shared
    lanes.run_blocks(kernel.blocks(range(10), x0, r, plants, p_model, s, dt, None, states, outputs), 2)
    native_states, native_outputs = native_run(simulator, plants, "friction")
    np.testing.assert_array_equal(states.transpose(0, 2, 1), native_states)
    np.testing.assert_array_equal(outputs.transpose(0, 2, 1), native_outputs)


@pytest.mark.parametrize("kind", ["rollout", "sensitivity"])
def test_the_vector_build_computes_the_bits_of_an_O3_build(simulator, paper, tmp_path, monkeypatch, kind):
    """-O1 (``lanes.VECTOR_FLAGS``, chosen because it compiles in about half the time) changes the machine
    code of the kernels, not their results: the same operations in the same order, vectorised alike."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    assert lanes.VECTOR_FLAGS[0] == "-O1"
    name, source = lane_source.rollout_source("friction") if kind == "rollout" else \
        lane_source.sensitivity_source(1, "friction")
    n_outputs, n_directions = ((6, 0), 0) if kind == "rollout" else ((6, 6), 1)
    builds = [lanes.LaneKernel(name, source, n_outputs, n_directions)]
    monkeypatch.setattr(lanes, "VECTOR_FLAGS", ("-O3",) + lanes.VECTOR_FLAGS[1:])
    builds.append(lanes.LaneKernel(name, source, n_outputs, n_directions))
    assert builds[0].library != builds[1].library and all(build.vectorised for build in builds)
    plants = friction_plants(paper, 10, np.random.default_rng(22))
    n_instants = simulator.settings.n_steps + 1
    x0, r, p_model, s, dt = simulator._shared
    directions = np.zeros((fivebar.N_PARAMETERS, n_directions), order="F")
    directions[FRICTION[:n_directions], range(n_directions)] = 1.0
    results = []
    for kernel in builds:
        first, second = np.empty((10, 6, n_instants)), np.empty((10, n_outputs[1] or 6, n_instants))
        arrays = (first, second, None) if kind == "rollout" else (None, first, second)
        lanes.run_blocks(kernel.blocks(range(10), x0, r, plants, p_model, s, dt, directions if n_directions else None,
                                       *arrays), 1)
        results.append((first, second))
    for got, expected in zip(results[0], results[1]):
        assert np.isfinite(expected).all()
        np.testing.assert_array_equal(got.view(np.uint64), expected.view(np.uint64))


def test_arrays_the_driver_cannot_read_are_refused(simulator, paper):
    x0, r, p_model, s, dt = simulator._shared
    kernel = lanes.rollout_kernel("friction")
    n_instants = simulator.settings.n_steps + 1
    plants = np.tile(paper, (3, 1))
    out = np.empty((3, 6, n_instants))
    with pytest.raises(ValueError, match="plants must be a C-ordered"):
        kernel.blocks([0], x0, r, np.asfortranarray(plants), p_model, s, dt, None, out, out)
    with pytest.raises(ValueError, match="out_y1 must be"):
        kernel.blocks([0], x0, r, plants, p_model, s, dt, None, out, out[:, :-1])
    with pytest.raises(ValueError, match="r must be"):
        kernel.blocks([0], x0, np.ascontiguousarray(r), plants, p_model, s, dt, None, out, out)
    with pytest.raises(ValueError, match="rows out of range"):
        kernel.blocks([3], x0, r, plants, p_model, s, dt, None, out, out)


def test_a_function_that_cannot_run_in_lanes_is_refused():
    inputs = fivebar.rk4_step.mx_in()
    function = ca.Function("mx_step", inputs, [fivebar.rk4_step(*inputs)])
    with pytest.raises(TypeError, match="not an SX function"):
        lane_source.lane_kernel(function, "f", [True] * 6)


@pytest.mark.parametrize("variant, names", [("friction", ("v1", "d2")), ("payload", ("m_payload", "d1")),
                                            ("general", ("m2_1", "l1_1", "v2"))])
def test_lane_sensitivities_agree_with_the_scalar_ones(simulator, paper, variant, names):
    rng = np.random.default_rng(17)
    plants = PLANTS[variant](paper, 9, rng)
    indices = [INDEX[name] for name in names]
    y, dy = output_sensitivities(simulator, plants, indices)
    n, m = simulator.settings.n_steps, len(indices)
    assert y.shape == (9, n + 1, 6) and dy.shape == (9, n + 1, 6, m)
    directions = np.zeros((fivebar.N_PARAMETERS, m), order="F")
    directions[indices, range(m)] = 1.0
    assert np.all(simulator.variant_rows(plants, indices) == variant)
    function = sensitivity_function(n, m, variant)
    x0, r, p_model, s, dt = simulator._shared
    for i, plant in enumerate(plants):
        y_old, dy_old = function(x0, r, plant, p_model, s, dt, directions)
        dy_old = dy_old.reshape(m, 6, n + 1).transpose(2, 1, 0)
        # As for the roll-outs (libmvec's last bits, amplified); worst measured, relative to each
        # entry's peak: y 2.9e-12 (tau), dy 6.1e-12 (dtau2 / dd2 and dtau2 / dl1_1).
        assert np.all(scaled_difference(y[i][None], y_old.T[None]) < 3e-11)
        assert np.all(np.abs(dy[i] - dy_old).max(axis=0) <= 2e-11 * np.abs(dy_old).max(axis=0))
    # y is the plain roll-out's, bit for bit
    np.testing.assert_array_equal(y, simulator.outputs(plants)[1])


def test_a_pass_in_kernels_of_fewer_directions_is_bit_identical(simulator, paper):
    """A pass through kernels of 2 + 2 or 3 + 1 directions (``DirectionParts``, as the general variant's passes
    run) gives the very numbers of one kernel of 4: each direction's derivative is the same arithmetic."""
    plants = friction_plants(paper, 11, np.random.default_rng(21))  # a full block and a part
    n_instants = simulator.settings.n_steps + 1
    x0, r, p_model, s, dt = simulator._shared
    directions = np.zeros((fivebar.N_PARAMETERS, 4), order="F")
    directions[FRICTION, range(4)] = 1.0

    def run(kernel):
        y, dy = np.full((11, 6, n_instants), np.nan), np.full((11, 24, n_instants), np.nan)
        lanes.run_blocks(kernel.blocks(range(11), x0, r, plants, p_model, s, dt, directions, None, y, dy), 2)
        return y, dy

    y, dy = run(lanes.sensitivity_kernel(4, "friction"))
    assert np.isfinite(dy).all()
    for widths in ((2, 2), (3, 1)):
        parts = lanes.DirectionParts([lanes.sensitivity_kernel(width, "friction") for width in widths])
        y_parts, dy_parts = run(parts)
        np.testing.assert_array_equal(y_parts.view(np.uint64), y.view(np.uint64))
        np.testing.assert_array_equal(dy_parts.view(np.uint64), dy.view(np.uint64))
    assert lane_source.kernel_widths(4, "general") == [2, 2] and lane_source.kernel_widths(5, "payload") == [4, 1]


def test_a_sensitivity_matches_central_differences(simulator, paper):
    plant = general_plants(paper, 3, np.random.default_rng(18))[2]
    index = INDEX["d1"]
    _, dy = output_sensitivities(simulator, plant, [INDEX["m2_1"], index])
    h = 1e-5 * plant[index]
    up, down = plant.copy(), plant.copy()
    up[index] += h
    down[index] -= h
    _, y = simulator.outputs(np.array([up, down]))
    central = (y[0] - y[1]) / (2 * h)
    # Relative to the peak: truncation O(h^2), largest for tau near the velocity reversals where
    # tanh(dqa / eps) bends sharply (measured 1.8e-6), and rounding, which the loop amplifies to
    # about 1e-13 |y| / h (1e-8); a wrong derivative would be off by orders of magnitude.
    assert np.all(np.abs(dy[0, :, :, 1] - central).max(axis=0) <= 1e-5 * np.abs(central).max(axis=0))
    assert np.abs(central).max() > 0


def test_kernel_sources_are_kept_and_generated_again_when_their_inputs_change(tmp_path, monkeypatch):
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    model = tmp_path / "model.py"
    model.write_text("one")
    monkeypatch.setattr(lane_source, "_SOURCE_INPUTS", (model,))
    lane_source._source_inputs_digest.cache_clear()
    calls = []

    def generate(text):
        calls.append(text)
        return text

    assert lane_source.stored_source("lanes_test", lambda: generate("first")) == "first"
    assert lane_source.stored_source("lanes_test", lambda: generate("second")) == "first"  # kept
    assert calls == ["first"] and len(list((tmp_path / "cache").glob("lanes_test_*.c"))) == 1
    model.write_text("two")
    lane_source._source_inputs_digest.cache_clear()
    assert lane_source.stored_source("lanes_test", lambda: generate("third")) == "third"  # its inputs changed
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(model))  # a file, not a directory: nothing can be kept
    assert lane_source.stored_source("lanes_test", lambda: generate("fourth")) == "fourth"
    lane_source._source_inputs_digest.cache_clear()


def test_every_kernel_source_input_exists():
    for path in lane_source._SOURCE_INPUTS:
        assert path.is_file(), path
