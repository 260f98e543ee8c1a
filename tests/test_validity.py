"""Physical validity of plants and boxes, and no non-finite number out of a roll-out.

The geometric verdicts are compared with the generated kinematics
(``generated.fivebar.forward_kinematics`` is NaN where the loop cannot close,
``singularity_measures`` gives the measures), evaluated independently of the
numpy formulas and the interval arithmetic of ``uncertainty.model.validity``.
"""

import itertools

import numpy as np
import pytest

import uncertainty
from generated import fivebar
from uncertainty.cli import parser as cli
from uncertainty.model import loop_geometry, validity
from uncertainty.model.parameters import INDEX, PARAMETERS, paper_vector, with_values
from uncertainty.model.scenario import ScenarioError
from uncertainty.model.scenario_file import from_dict
from uncertainty.model.trajectory import Circle
from uncertainty.simulation import lanes
from uncertainty.simulation.sensitivity import output_sensitivities
from uncertainty.simulation.simulate import Simulator

MARGIN = 0.1
GEOMETRY = list(validity.GEOMETRY_INDICES)


@pytest.fixture(scope="module")
def simulator():
    return Simulator(Circle(), paper_vector())


@pytest.fixture(scope="module")
def coarse(simulator):
    """Every 20th stage time (201 instants): the grids below stay cheap at this resolution."""
    return simulator.reference[0:2, ::20], simulator.stage_times[::20]


def generated_failures(plant, qa, margin=MARGIN):
    """Per instant, whether the plant fails (no closure, a measure <= 0 or < margin), by the generated code."""
    n = qa.shape[1]
    qp, xy = (np.asarray(a) for a in fivebar.forward_kinematics.map(n)(qa, plant))
    measures = np.asarray(fivebar.singularity_measures.map(n)(qa, plant))
    closes = np.all(np.isfinite(qp), axis=0) & np.all(np.isfinite(xy), axis=0)
    least = np.where(closes, measures.min(axis=0), -np.inf)
    return ~closes | (least <= 0) | (least < margin)


def plant_with_geometry(geometry):
    plant = paper_vector()
    plant[GEOMETRY] = geometry
    return plant


def generated_failures_at(geometries, qa):
    """Whether configuration i (geometry ``geometries[i]`` at angles ``qa[:, i]``) fails, by the generated code."""
    plants = np.tile(paper_vector(), (len(geometries), 1))
    plants[:, GEOMETRY] = geometries
    n = len(geometries)
    qp, _ = (np.asarray(a) for a in fivebar.forward_kinematics.map(n)(qa, plants.T))
    measures = np.asarray(fivebar.singularity_measures.map(n)(qa, plants.T))
    closes = np.all(np.isfinite(qp), axis=0)
    least = np.where(closes, measures.min(axis=0), -np.inf)
    return ~closes | (least <= 0) | (least < MARGIN)


# --- the point test -------------------------------------------------------------------------------------------------

def test_configuration_measures_equal_the_generated_kinematics():
    rng = np.random.default_rng(1)
    qa = np.vstack([rng.uniform(0.3, 2.2, 500), rng.uniform(0.9, 2.8, 500)])
    for _ in range(20):
        plant = paper_vector()
        plant[GEOMETRY] *= rng.uniform(0.7, 1.3, 6)
        closes, measures, _ = loop_geometry.configuration_measures(plant[GEOMETRY], *loop_geometry.trig(qa))
        qp, _ = (np.asarray(a) for a in fivebar.forward_kinematics.map(500)(qa, plant))
        np.testing.assert_array_equal(closes, np.all(np.isfinite(qp), axis=0))
        reference = np.asarray(fivebar.singularity_measures.map(500)(qa, plant))
        np.testing.assert_allclose(measures[:, closes], reference[:, closes], rtol=0, atol=1e-9)
    assert 0 < closes.sum() < 500  # both kinds were drawn


def test_sign_table_uses_only_names_of_parameters():
    assert set(validity.SIGN_CONDITIONS) <= set(PARAMETERS)
    expected = {"l1_1", "l1_2", "l2_1", "l2_2", "m1_1", "m1_2", "m2_1", "m2_2", "r1_1", "r1_2", "r2_1", "r2_2",
                "I1_1", "I1_2", "I2_1", "I2_2", "v1", "v2", "d1", "d2"}
    assert expected <= set(validity.SIGN_CONDITIONS)
    assert "xa_1" not in validity.SIGN_CONDITIONS and "xa_2" not in validity.SIGN_CONDITIONS


@pytest.mark.parametrize("name", sorted(validity.SIGN_CONDITIONS))
def test_a_wrong_sign_is_refused_naming_plant_and_parameter(simulator, name):
    positive, _ = validity.SIGN_CONDITIONS[name]
    plants = np.tile(paper_vector(), (5, 1))
    plants[3, INDEX[name]] = 0.0 if positive else -1e-3
    with pytest.raises(validity.PlantError, match=rf"^plant 3 of 5: {name} = ") as caught:
        simulator.check_plants(plants)
    assert caught.value.index == 3 and set(caught.value.parameters) == {name}
    if not positive:  # zero is admissible
        plants[3, INDEX[name]] = 0.0
        simulator.check_plants(plants)


def test_non_finite_parameter_is_named(simulator):
    plants = np.tile(paper_vector(), (3, 1))
    plants[2, INDEX["d2"]] = np.inf
    with pytest.raises(validity.PlantError, match=r"^plant 2 of 3: d2 = inf, but every parameter must be finite"):
        simulator.outputs(plants)


def test_plants_with_the_model_geometry_skip_the_geometric_test(simulator, monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("geometry evaluated")

    monkeypatch.setattr(validity, "configuration_measures", fail)
    monkeypatch.setattr(loop_geometry, "configuration_measures", fail)
    monkeypatch.setattr(loop_geometry, "_enclosures_prove", fail)
    plants = np.tile(paper_vector(), (300, 1))
    plants[:, INDEX["v1"]] *= np.linspace(0.5, 2, 300)
    plants[:, INDEX["m2_1"]] *= np.linspace(0.5, 2, 300)
    simulator.check_plants(plants)


def test_the_one_bad_plant_of_a_batch_is_named_with_its_instant(simulator):
    rng = np.random.default_rng(2)
    plants = np.tile(paper_vector(), (40, 1))
    plants[:, GEOMETRY] *= rng.uniform(0.995, 1.005, (40, 6))
    simulator.check_plants(plants)  # all admissible (the bounding box is proven, or each plant)
    plants[17, INDEX["l2_1"]] = 0.2
    plants[29, INDEX["l2_1"]] = 0.15
    with pytest.raises(validity.PlantError, match=r"^plant 17 of 40: with l2_1 = 0\.2 m, the configuration at "
                                                  r"t = [0-9.]+ s comes within the singularity margin") as caught:
        simulator.check_plants(plants)
    error = caught.value
    assert error.index == 17 and set(error.parameters) == {"l2_1"}
    failing = generated_failures(plant_with_geometry(plants[17, GEOMETRY]), simulator.reference[0:2])
    # The named instant is the first at which the plant fails (l2_1 alone, others as in the batch, makes it fail).
    assert simulator.stage_times[np.argmax(failing)] == error.time


def test_single_plant_messages_name_the_parameter(simulator):
    with pytest.raises(validity.PlantError, match=r"^the plant: with l2_1 = 0\.05 m, the loop cannot close at "
                                                  r"t = 0 s"):
        simulator.run(with_values(paper_vector(), {"l2_1": 0.05}))
    with pytest.raises(validity.PlantError, match=r"^the plant: m2_1 = -1 kg, but a mass must be positive"):
        simulator.run(with_values(paper_vector(), {"m2_1": -1.0}))


# --- the interval enclosures ------------------------------------------------------------------------------------

def test_least_sine_is_a_lower_bound_and_tight():
    rng = np.random.default_rng(3)
    lo = rng.uniform(-10, 10, 2000)
    hi = lo + rng.exponential(1.0, 2000)
    bound = loop_geometry._least_sine(lo, hi)
    dense = np.min(np.sin(lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, 2001)), axis=1)
    assert np.all(bound <= dense)
    assert np.all(dense - bound < 1e-5)  # the grid's resolution


def test_enclosures_prove_only_what_holds_at_every_point(simulator):
    rng = np.random.default_rng(4)
    qa, times = simulator.reference[0:2], simulator.stage_times
    n = 3000
    k = rng.integers(0, len(times), n)
    centre = paper_vector()[GEOMETRY] * rng.uniform(0.85, 1.15, (n, 6))
    half = np.abs(paper_vector()[GEOMETRY]) * rng.uniform(0, 0.02, (n, 6))
    proven = loop_geometry._enclosures_prove(centre - half, centre + half, tuple(c[k] for c in loop_geometry.trig(qa)),
                                        qa[:, k], MARGIN)
    assert 0.2 < proven.mean() < 0.95  # both verdicts occur
    rows = np.flatnonzero(proven)[:300]
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=6)))
    offsets = np.vstack([signs[None].repeat(len(rows), 0).reshape(-1, 6),
                         rng.uniform(-1, 1, (20 * len(rows), 6))])
    owner = np.concatenate([np.repeat(rows, len(signs)), np.repeat(rows, 20)])
    points = centre[owner] + half[owner] * offsets
    assert not generated_failures_at(points, qa[:, k[owner]]).any()
    # Tight: a tiny box around an admissible point is proven.
    admissible = ~generated_failures_at(centre, qa[:, k])
    tiny = loop_geometry._enclosures_prove(centre - 1e-9, centre + 1e-9, tuple(c[k] for c in loop_geometry.trig(qa)),
                                      qa[:, k], MARGIN)
    assert admissible.sum() > 1000
    np.testing.assert_array_equal(tiny[admissible], True)


# --- boxes -------------------------------------------------------------------------------------------------------

def box_verdict(names, lower, upper, coarse):
    qa, times = coarse
    try:
        return validity.check_box(names, lower, upper, paper_vector(), qa, times, MARGIN), None
    except validity.BoxError as error:
        return None, error


def grid_fails(names, lower, upper, coarse, points_per_side):
    """Whether any point of a regular grid of the box fails at any instant (the generated code, in chunks)."""
    qa = coarse[0]
    n_t = qa.shape[1]
    grid = np.array(list(itertools.product(*(np.linspace(a, b, points_per_side) for a, b in zip(lower, upper)))))
    plants = np.tile(paper_vector(), (len(grid), 1))
    plants[:, [INDEX[name] for name in names]] = grid
    for start in range(0, len(plants), 200):
        chunk = plants[start:start + 200]
        p = np.repeat(chunk, n_t, axis=0).T
        angles = np.tile(qa, (1, len(chunk)))
        qp, _ = (np.asarray(a) for a in fivebar.forward_kinematics.map(p.shape[1])(angles, p))
        measures = np.asarray(fivebar.singularity_measures.map(p.shape[1])(angles, p))
        closes = np.all(np.isfinite(qp), axis=0)
        least = np.where(closes, measures.min(axis=0), -np.inf)
        if np.any(~closes | (least <= 0) | (least < MARGIN)):
            return True
    return False


BOXES = [  # near the limit of l2_1 (about 0.2078 m at the margin 0.1) and with other lengths
    (("l2_1",), [0.2070], [0.25]), (("l2_1",), [0.2077], [0.25]), (("l2_1",), [0.2079], [0.25]),
    (("l2_1",), [0.2085], [0.30]), (("l2_1",), [0.2100], [0.40]), (("l2_1",), [0.15], [0.30]),
    (("l1_1", "l2_1"), [0.236, 0.2090], [0.252, 0.22]), (("l1_1", "l2_1"), [0.236, 0.2080], [0.252, 0.22]),
    (("l2_1", "xa_1"), [0.2090, -0.26], [0.22, -0.24]), (("l2_1", "xa_1"), [0.2082, -0.2505], [0.22, -0.2495]),
    (("l1_2", "l2_2"), [0.24, 0.2095], [0.26, 0.23]), (("l2_1", "l2_2"), [0.212, 0.212], [0.26, 0.26]),
    (("l2_1", "l2_2"), [0.209, 0.209], [0.26, 0.26]),
    # Wide in several lengths at once: proven only after bisection.
    (("l1_1", "l1_2", "l2_1", "l2_2", "xa_2"), [0.2065, 0.2280, 0.2415, 0.2404, 0.2486],
     [0.2107, 0.2826, 0.2797, 0.2670, 0.2693]),
    (("l1_1", "l1_2", "l2_1", "xa_1"), [0.2300, 0.2162, 0.2365, -0.2700], [0.2831, 0.2697, 0.2497, -0.1879]),
]
POINTS_PER_SIDE = {1: 41, 2: 15, 4: 5, 5: 4}


@pytest.mark.parametrize("names, lower, upper", BOXES)
def test_box_verdict_agrees_with_a_dense_grid(names, lower, upper, coarse):
    proof, error = box_verdict(names, lower, upper, coarse)
    fails = grid_fails(names, lower, upper, coarse, POINTS_PER_SIDE[len(names)])
    if fails:
        assert error is not None, "a grid point fails, yet the box was proven"
    if error is not None:  # the witness is a plant of the box that fails, at the instant named
        assert error.parameters, f"not provable: {error}"
        assert str(error).startswith(f"fuzzy.dispersion.{error.name}: ")
        values = dict(zip(names, lower))
        for name, value in error.parameters.items():
            i = names.index(name)
            assert lower[i] <= value <= upper[i]
            values[name] = value
        plant = with_values(paper_vector(), {name: error.parameters.get(name, paper_vector()[INDEX[name]])
                                             for name in names})
        k = int(np.argmin(np.abs(coarse[1] - error.time)))
        assert generated_failures(plant, coarse[0][:, k:k + 1])[0]
    else:
        assert proof.geometric == tuple(n for n in validity.GEOMETRY if n in names)


def test_both_verdicts_and_a_bisected_proof_occur_among_the_boxes(coarse):
    verdicts = [box_verdict(names, lower, upper, coarse) for names, lower, upper in BOXES]
    assert any(error is None for _, error in verdicts) and any(error is not None for _, error in verdicts)
    n_instants = len(coarse[1])
    assert any(proof is not None and proof.sub_boxes > n_instants for proof, _ in verdicts)


def test_six_lengths_box_near_the_limit_agrees_with_its_corners_and_samples(coarse):
    names = validity.GEOMETRY
    nominal = paper_vector()[GEOMETRY]
    rng = np.random.default_rng(5)
    for l21_low in (0.2084, 0.2092, 0.2100):
        lower, upper = nominal * (1 - np.sign(nominal) * 0.002), nominal * (1 + np.sign(nominal) * 0.002)
        lower[2], upper[2] = l21_low, l21_low + 0.001
        proof, error = box_verdict(names, lower, upper, coarse)
        points = np.vstack([list(itertools.product(*zip(lower, upper))), rng.uniform(lower, upper, (200, 6))])
        fails = any(generated_failures(plant_with_geometry(p), coarse[0]).any() for p in points)
        assert not (fails and error is None)
        if error is not None:
            assert error.parameters


def test_paper_box_and_one_percent_lengths_pass_in_one_pass(simulator):
    qa, times = simulator.reference[0:2], simulator.stage_times
    paper = uncertainty.model.scenario.preset("paper")
    names = paper.uncertain
    nominal = paper.robot[[INDEX[n] for n in names]]
    proof = validity.check_box(names, nominal * 0.95, nominal * 1.05, paper.robot, qa, times, MARGIN)
    assert proof.geometric == () and proof.evaluations == 0
    names = validity.GEOMETRY
    nominal = paper.robot[GEOMETRY]
    lower, upper = np.minimum(nominal * 0.99, nominal * 1.01), np.maximum(nominal * 0.99, nominal * 1.01)
    proof = validity.check_box(names, lower, upper, paper.robot, qa, times, MARGIN)
    assert proof.geometric == names and proof.evaluations == len(times)


def test_a_sign_at_the_end_of_an_interval_is_refused(simulator):
    qa, times = simulator.reference[0:2], simulator.stage_times
    with pytest.raises(validity.BoxError, match=r"^fuzzy\.dispersion\.v1: at the lower end of its interval, "
                                                r"v1 = -1 N m s/rad, but a viscous friction"):
        validity.check_box(("v1",), [-1.0], [1.0], paper_vector(), qa, times, MARGIN)
    robot = with_values(paper_vector(), {"r2_2": -0.01})
    with pytest.raises(validity.BoxError, match=r"^robot\.r2_2: r2_2 = -0\.01 m"):
        validity.check_box(("v1",), [90.0], [110.0], robot, qa, times, MARGIN)


def test_the_parameters_that_make_a_witness_fail_are_named(simulator):
    names = validity.GEOMETRY
    nominal = paper_vector()[GEOMETRY]
    lower, upper = np.minimum(nominal * 0.9, nominal * 1.1), np.maximum(nominal * 0.9, nominal * 1.1)
    qa, times = simulator.reference[0:2], simulator.stage_times
    with pytest.raises(validity.BoxError) as caught:
        validity.check_box(names, lower, upper, paper_vector(), qa, times, MARGIN)
    error = caught.value
    assert str(error).startswith(f"fuzzy.dispersion.{error.name}: with ")
    for name, value in error.parameters.items():
        assert f"{name} = {value:.6g} m (at the" in str(error)
    culprits = dict(error.parameters)
    k = int(np.argmax(times == error.time))
    plant = with_values(paper_vector(), culprits)
    assert generated_failures(plant, qa)[k] and not generated_failures(plant, qa)[:k].any()
    for name in culprits:  # each one is needed: with it reset to nominal, the plant is admissible
        reduced = with_values(paper_vector(), {n: v for n, v in culprits.items() if n != name})
        assert not generated_failures(reduced, qa).any()


def test_forty_percent_on_l2_1_is_refused_before_any_simulation(monkeypatch):
    runs = []
    monkeypatch.setattr(lanes, "run_blocks", lambda calls, n_threads: runs.append(len(calls)))
    scenario = from_dict({"fuzzy": {"dispersion": {"l2_1": 40}}})
    with pytest.raises(ScenarioError, match=r"^fuzzy\.dispersion\.l2_1: at the lower end of its interval, "
                                            r"l2_1 = 0\.1464 m, the loop cannot close at t = 0 s \("):
        uncertainty.analyze(scenario, progress=False)
    assert runs == []


# --- the command line -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("assignment, name", [("m2_1=-1", "m2_1"), ("v1=-5", "v1"), ("l2_1=0.05", "l2_1")])
def test_simulate_refuses_an_impossible_plant_and_writes_nothing(tmp_path, capsys, assignment, name):
    out = tmp_path / "out"
    assert cli.main(["simulate", "--preset", "paper", "--out", str(out), "--plant", assignment]) == 2
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and message.startswith("fivebar simulate: error: ")
    assert f"{name} = " in message
    assert not out.exists()


def test_analyze_refuses_a_box_outside_the_closable_region_and_writes_nothing(tmp_path, capsys, monkeypatch):
    runs = []
    monkeypatch.setattr(lanes, "run_blocks", lambda calls, n_threads: runs.append(len(calls)))
    scenario = tmp_path / "wide.toml"
    scenario.write_text("[fuzzy.dispersion]\nl2_1 = 40\n")
    out = tmp_path / "out"
    assert cli.main(["analyze", str(scenario), "--out", str(out), "--no-progress"]) == 2
    message = capsys.readouterr().err
    assert message.count("\n") == 1
    assert message.startswith("fivebar analyze: error: fuzzy.dispersion.l2_1: at the lower end of its interval, "
                              "l2_1 = 0.1464 m, the loop cannot close at t = 0 s")
    assert runs == [] and sorted(p.name for p in tmp_path.iterdir()) == ["wide.toml"]


# --- non-finite numbers -----------------------------------------------------------------------------------------

def inject_nan(monkeypatch, row, instant, quantity=0, output="y1", on_call=1):
    """Make ``lanes.run_blocks`` write NaN into one row of its outputs, on its ``on_call``-th call."""
    original = lanes.run_blocks
    slot = {"y1": 8, "y2": 9, "states": 7}[output]  # in the arrays of LaneKernel.blocks' calls
    calls_seen = []

    def run_blocks(calls, n_threads):
        original(calls, n_threads)
        calls_seen.append(1)
        if len(calls_seen) != on_call:
            return
        for call in calls:
            rows, arrays = call.args[1], call.args[2]
            if row in rows:
                arrays[slot][row, quantity, instant] = np.nan

    monkeypatch.setattr(lanes, "run_blocks", run_blocks)


def test_an_injected_nan_names_the_plant_and_the_instant(simulator, monkeypatch):
    plants = np.tile(paper_vector(), (20, 1))
    plants[:, INDEX["v1"]] *= np.linspace(0.95, 1.05, 20)
    inject_nan(monkeypatch, row=13, instant=500, quantity=2)
    with pytest.raises(validity.NonFiniteError, match=r"^plant 13 of 20 \(v1 = [0-9.]+ N m s/rad\): the roll-out "
                                                      r"produced xp = nan at t = 0\.5 s") as caught:
        simulator.outputs(plants)
    assert caught.value.index == 13 and caught.value.time == 0.5
    assert set(caught.value.parameters) == {"v1"}


def test_an_injected_nan_in_a_state_or_a_sensitivity_is_found(simulator, monkeypatch):
    plants = np.tile(paper_vector(), (9, 1))
    plants[:, INDEX["d2"]] *= np.linspace(0.95, 1.05, 9)
    inject_nan(monkeypatch, row=8, instant=1999, quantity=5, output="states")
    with pytest.raises(validity.NonFiniteError, match=r"^plant 8 of 9 .*ie2 = nan at t = 1\.999 s"):
        simulator.run_batch(plants)
    monkeypatch.undo()
    inject_nan(monkeypatch, row=4, instant=7, quantity=3, output="y2")  # row 3 of dy: de1/dd2 of 4 directions
    indices = [INDEX[n] for n in ("v1", "v2", "d1", "d2")]
    with pytest.raises(validity.NonFiniteError, match=r"^plant 4 of 9 .*de1/dd2 = nan at t = 0\.007 s"):
        output_sensitivities(simulator, plants, indices)


def quick_scenario_settings():
    """A short analysis at one RK4 step (the injected NaNs count the search's roll-outs from its first)."""
    return {"trajectory": {"duration": 0.05}, "analysis": {"generations": 2, "polish": False},
            "integration": {"substeps": 1}}


def test_an_analysis_with_an_injected_nan_stops_naming_the_plant(monkeypatch):
    inject_nan(monkeypatch, row=3, instant=20, on_call=2)  # the first batch of the edge lattice
    with pytest.raises(validity.NonFiniteError, match=r"^plant 3 of \d+ \(.*\): the roll-out produced e1 = nan "
                                                      r"at t = 0\.02 s"):
        uncertainty.analyze(from_dict(quick_scenario_settings()), progress=False)


def test_analyze_cli_with_an_injected_nan_writes_nothing(tmp_path, monkeypatch, capsys):
    scenario = tmp_path / "quick.toml"
    scenario.write_text('[trajectory]\nduration = 0.05\n[analysis]\ngenerations = 2\npolish = false\n'
                        '[integration]\nsubsteps = 1\n')
    inject_nan(monkeypatch, row=0, instant=10, on_call=1)
    out = tmp_path / "out"
    assert cli.main(["analyze", str(scenario), "--out", str(out), "--no-progress"]) == 2
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "the plant (the model's parameters): the roll-out produced e1 = nan" in message
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["quick.toml"]


def test_a_roll_out_that_leaves_the_loop_closure_says_so(simulator):
    # Admissible, but the model's viscous friction compensation (100 N m s/rad) drives a frictionless
    # plant away within milliseconds, out of the region where its loop closes.
    plant = with_values(paper_vector(), {"v1": 0.0, "v2": 0.0})
    with pytest.raises(validity.NonFiniteError, match=r"^the loop closure of the plant \(v1 = 0 N m s/rad, "
                                                      r"v2 = 0 N m s/rad\) fails at t = ") as caught:
        simulator.run(plant)
    k = int(round(caught.value.time / simulator.settings.dt))
    # Independently, the generated CasADi roll-out (not the lane kernels) leaves closure there too: finite up
    # to k - 1 (one step of tolerance: the two differ in the last bits of sin and cos while diverging), and
    # the joint angles extrapolated from the last two finite instants give a loop the generated forward
    # kinematics cannot close.
    n = k + 2
    x, y = (np.asarray(a) for a in fivebar.rk4_rollout(n)(simulator.initial_state, simulator.reference[:, :2 * n + 1],
                                                           plant, simulator.model_parameters,
                                                           simulator.control_vector, simulator.settings.dt))
    finite = np.all(np.isfinite(np.vstack([x, y])), axis=0)
    first_bad = int(np.argmin(finite))
    assert not finite.all() and abs(first_bad - k) <= 1
    heading = 2 * x[0:2, first_bad - 1] - x[0:2, first_bad - 2]
    qp, _ = fivebar.forward_kinematics(heading, plant)
    assert not np.all(np.isfinite(np.asarray(qp)))


def test_check_finite_passes_finite_arrays_and_huge_sums():
    plants = np.tile(paper_vector(), (2, 1))
    huge = np.full((2, 1, 4), 1e308)  # sums overflow, no entry is infinite
    validity.check_finite(plants, np.arange(4.0), paper_vector(), [(("a",), huge)])
    huge[1, 0, 2] = -np.inf
    with pytest.raises(validity.NonFiniteError, match=r"^plant 1 of 2 \(the model's parameters\): the roll-out "
                                                      r"produced a = -inf at t = 2 s"):
        validity.check_finite(plants, np.arange(4.0), paper_vector(), [(("a",), huge)])
