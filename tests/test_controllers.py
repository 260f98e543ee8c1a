"""The control laws past computed torque against their independent implementation, and their scenario keys.

``tests/continuous_reference.py`` writes every law from its equations
(`law_torque`: feed-forward computed torque, joint PID, Slotine-Li passivity
with the Christoffel matrix of M^(theta_a) by complex-step derivatives, sliding
mode, and the friction and gravity compensation switches) on its own
Lagrange-multiplier dynamics.  Here, at random states, models (payload and
gravity) and plants: the generated torques and closed loops equal it; the
generated Christoffel matrix makes dM^/dt - 2 C^ skew; each law's cheaper RK4
variants equal its general step; on the paper circle the laws that cancel the
model exactly track it to rounding when the plant is the model, and the
others' error is the independent reference's; bad ``[controller]`` values are
refused naming the key.

Relative differences are ``max_i |a_i - b_i| / max_i |b_i|`` (the infinity
norm of the difference over the generated vector's) per state, the torque
(2,) and the accelerations ddqa (2,) of dx apart; dx's other entries (dqa and
e = qd - qa) are copies and compared exactly.
"""

import dataclasses

import numpy as np
import pytest

import uncertainty
from generated import fivebar
from tests.conftest import random_configurations
from tests.continuous_reference import (
    christoffel_matrix,
    closed_chain_state,
    closed_loop_derivative,
    controller_settings,
    law_torque,
    mass_rate,
    reduced_mass,
    reduced_terms,
    reference_run,
)
from tests.test_continuous_reference import random_model_and_plant
from uncertainty.model.inputs import ScenarioError
from uncertainty.model.parameters import INDEX
from uncertainty.model.settings import KIND_KEYS, ControllerSettings

#: The laws compared with the independent implementation: every kind, and each compensation switch.
LAWS = ("computed_torque", "feedforward", "pid", "pid-nogravity", "passivity", "sliding_mode",
        "computed_torque-nofriction", "feedforward-nofriction", "passivity-nofriction", "pid-nofriction-nogravity")
N_STATES = 1000
N_STEP_STATES = 200
FRICTION = ("v1", "v2", "d1", "d2")
#: The nominal run: the paper circle shortened to this (s).
SHORT = 0.3


def settings_array(settings):
    """The settings vector s of the generated functions (order of ``fivebar.SETTINGS``) from the named values."""
    return np.array([settings[name] for name in fivebar.SETTINGS])


def random_settings(rng):
    """Random positive settings by name; phi is set by `random_cases` from the sliding variable."""
    return {"k_p": rng.uniform(1e3, 3e4), "k_d": rng.uniform(30, 300), "k_i": rng.uniform(1e4, 1e6),
            "feedforward": float(rng.integers(2)), "coulomb_smoothing": 10 ** rng.uniform(-3, 0),
            "lambda": rng.uniform(20, 120), "k_damping": rng.uniform(10, 300), "k_s1": rng.uniform(1, 30),
            "k_s2": rng.uniform(1, 30), "phi": 1.0, "D1": rng.uniform(0.005, 0.5), "D2": rng.uniform(0.005, 0.5)}


def random_cases(paper, n, rng):
    """n random (x, r, model, plant, settings) where both chains close.

    x = (qa, dqa, ie) at a configuration near the preset circle, r with qd
    within 0.05 rad of qa; phi is |s_j| of a random joint j times a factor in
    [0.1, 10], so that the sliding variables fall inside and outside the
    boundary layer.

    Returns
    -------
    dict of numpy.ndarray
        x (n, 6), r (n, 6), model and plant (n, n_parameters), s (n, n_settings), and the
        settings by name as a list (``named``).
    """
    cases = {"x": [], "r": [], "model": [], "plant": [], "named": []}
    while len(cases["x"]) < n:
        model, plant = random_model_and_plant(paper, rng)
        qa, _, _ = random_configurations(model, 1, rng)[0]
        x = np.concatenate([qa, rng.uniform(-3, 3, 2), rng.uniform(-1e-3, 1e-3, 2)])
        r = np.concatenate([qa + rng.uniform(-0.05, 0.05, 2), rng.uniform(-3, 3, 2), rng.uniform(-50, 50, 2)])
        with np.errstate(invalid="ignore"):  # NaN where a loop does not close
            closes = (np.all(np.isfinite(closed_chain_state(x[0:2], x[2:4], plant)[0]))
                      and np.all(np.isfinite(closed_chain_state(r[0:2], r[2:4], model)[0])))
        if not closes:
            continue  # the plant's loop does not close at qa, or the model's at qd
        settings = random_settings(rng)
        sliding = (r[2:4] - x[2:4]) + settings["lambda"] * (r[0:2] - x[0:2])
        settings["phi"] = abs(sliding[rng.integers(2)]) * 10 ** rng.uniform(-1, 1)
        for key, value in (("x", x), ("r", r), ("model", model), ("plant", plant), ("named", settings)):
            cases[key].append(value)
    out = {key: np.array(values) for key, values in cases.items() if key != "named"}
    out["named"] = cases["named"]
    out["s"] = np.array([settings_array(settings) for settings in cases["named"]])
    return out


def mapped(function, *arrays):
    """``function.map(n)`` on rows of ``arrays`` (one case per row); the result has one case per row."""
    n = len(arrays[0])
    return np.asarray(function.map(n)(*(np.asarray(a, dtype=float).T for a in arrays))).T


def relative(a, b):
    """max |a - b| / max |b| over the last axis."""
    return np.abs(a - b).max(axis=-1) / np.abs(b).max(axis=-1)


@pytest.fixture(scope="module")
def cases(paper):
    return random_cases(paper, N_STATES, np.random.default_rng(20261222))


def test_the_random_cases_are_inside_and_outside_the_boundary_layer(cases):
    named = cases["named"]
    sliding = np.array([(r[2:4] - x[2:4]) + s["lambda"] * (r[0:2] - x[0:2])
                        for x, r, s in zip(cases["x"], cases["r"], named)])
    inside = np.abs(sliding) < np.array([s["phi"] for s in named])[:, None]
    # Each joint's sat(s / phi) is linear at some states and saturated at others.
    assert np.all(inside.sum(axis=0) > N_STATES // 5) and np.all((~inside).sum(axis=0) > N_STATES // 5)
    assert 0 < cases["s"][:, fivebar.SETTINGS.index("feedforward")].sum() < N_STATES


@pytest.mark.parametrize("law", LAWS)
def test_the_generated_law_is_the_independent_one(cases, law):
    # Measured (max over the states): torque 3.6e-13 (computed torque) down to 0 (pid-nofriction-nogravity),
    # ddqa 9.1e-13 (feedforward) down to 6e-15; the medians are a few 1e-15.
    x, r, plant, model, s = cases["x"], cases["r"], cases["plant"], cases["model"], cases["s"]
    y = mapped(fivebar.LAW_OUTPUTS[law], x, r, plant, model, s)
    dx = mapped(fivebar.LAW_CLOSED_LOOPS[law], x, r, plant, model, s)
    tau = np.array([law_torque(law, *case) for case in zip(x, r, model, cases["named"])])
    independent = np.array([closed_loop_derivative(law, xi, ri, pi, mi, si, torque=ti)
                            for xi, ri, pi, mi, si, ti in zip(x, r, plant, model, cases["named"], tau)])
    np.testing.assert_array_equal(y[:, 0:2], r[:, 0:2] - x[:, 0:2])
    np.testing.assert_array_equal(dx[:, 0:2], independent[:, 0:2])
    np.testing.assert_array_equal(dx[:, 4:6], independent[:, 4:6])
    worst = {"tau": relative(tau, y[:, 4:6]).max(), "ddqa": relative(independent[:, 2:4], dx[:, 2:4]).max()}
    assert max(worst.values()) < 1e-10, (law, worst)


def test_the_christoffel_matrix_makes_the_mass_rate_minus_twice_it_skew(cases):
    """The generated passivity law's C^(theta, theta') theta_r' and the skew property, at random states.

    With k_damping = 0, the friction compensation off and theta_d'' = -lambda e'
    (so theta_r'' = 0), the law's torque is C^ theta_r' + G^: C^ y for any y by
    theta_d' = y - lambda e.  dM^/dt is the independent complex step along theta'.
    """
    rng = np.random.default_rng(20261223)
    x, r, model = cases["x"], cases["r"].copy(), cases["model"]
    s = cases["s"].copy()
    s[:, fivebar.SETTINGS.index("k_damping")] = 0.0
    lam = s[:, fivebar.SETTINGS.index("lambda")][:, None]
    e = r[:, 0:2] - x[:, 0:2]
    y = rng.normal(size=(len(x), 2)) * rng.uniform(0.1, 5, (len(x), 1))
    r[:, 2:4] = y - lam * e
    de = r[:, 2:4] - x[:, 2:4]
    r[:, 4:6] = -lam * de
    tau = mapped(fivebar.LAW_OUTPUTS["passivity-nofriction"], x, r, cases["plant"], model, s)[:, 4:6]
    gravity = mapped(fivebar.reduced_gravity, x[:, 0:2], model)
    coriolis_y = tau - gravity
    worst = {"C y": 0.0, "skew": 0.0}
    for xi, yi, pi, cy in zip(x, y, model, coriolis_y):
        rate = mass_rate(xi[0:2], xi[2:4], pi)
        worst["C y"] = max(worst["C y"], relative(cy, christoffel_matrix(xi[0:2], xi[2:4], pi) @ yi))
        # y^T (dM/dt - 2 C) y, over |y|^2 times dM/dt's Frobenius norm.
        worst["skew"] = max(worst["skew"], abs(yi @ rate @ yi - 2 * yi @ cy) / (yi @ yi * np.linalg.norm(rate)))
    # Measured: C y 8.7e-14 (C y is taken from tau - G^, where G^ may be 2000 times |C y|), skew 3.5e-14.
    assert max(worst.values()) < 1e-10, worst


def test_the_complex_step_mass_rate_is_the_derivative_along_the_chain(cases):
    """The independent dM^/dt against central differences of M^ along the closed chain (h = 1e-6 s).

    And `reduced_mass` (the M_t the complex step differentiates) is `reduced_terms`' M_t, which is formed as a
    difference of torques with h_t, up to 90 times M_t here (in N m against kg m^2): agreement to 1e-12 is
    that cancellation's rounding.
    """
    h = 1e-6
    worst = {"M": 0.0, "dM": 0.0}
    for x, model in zip(cases["x"][:50], cases["model"][:50]):
        qa, dqa = x[0:2], x[2:4]
        q, dq, _ = closed_chain_state(qa, dqa, model)
        mass = reduced_terms(q, dq, model)[0]
        worst["M"] = max(worst["M"], np.abs(reduced_mass(q, model) - mass).max() / np.abs(mass).max())
        ahead, behind = (reduced_mass(closed_chain_state(qa + sign * h * dqa, dqa, model)[0], model)
                         for sign in (1, -1))
        central = (ahead - behind) / (2 * h)
        rate = mass_rate(qa, dqa, model)
        worst["dM"] = max(worst["dM"], np.abs(rate - central).max() / np.abs(rate).max())
    # Measured: M 2.8e-14; dM 2.4e-9 (the central difference's h^2 and rounding / h).
    assert worst["M"] < 1e-12, worst
    assert worst["dM"] < 1e-7, worst


@pytest.fixture(scope="module")
def step_cases(paper):
    """200 random states, models, three-stage references and settings for the RK4 steps."""
    rng = np.random.default_rng(20261224)
    base = random_cases(paper, N_STEP_STATES, rng)
    stages = [base["r"] + rng.uniform(-1, 1, base["r"].shape) * np.array([1e-3, 1e-3, 0.05, 0.05, 1, 1]) * k
              for k in (0, 0.5, 1)]
    return {**base, "r3": np.hstack(stages)}


def variant_plants(model, base, rng):
    """Plants equal to the models but for friction (and, for "payload", the payload's mass)."""
    plants = model.copy()
    for name in FRICTION:
        plants[:, INDEX[name]] *= rng.uniform(0.9, 1.1, len(plants))
    if base == "payload":
        plants[:, INDEX["m_payload"]] = rng.uniform(0, 2, len(plants))
    return plants


@pytest.mark.parametrize("base", ["friction", "payload"])
@pytest.mark.parametrize("law", LAWS)
def test_the_cheaper_variants_equal_the_general_step(step_cases, law, base):
    # Compared on the increments x_next - x, per block (qa, dqa, ie) against the block's largest.  Measured: at
    # most 1.5e-13 (feedforward, payload); the friction variants of the laws but computed torque are bit-identical.
    rng = np.random.default_rng([20261225, LAWS.index(law), base == "payload"])
    x, r3, model, s = step_cases["x"], step_cases["r3"], step_cases["model"], step_cases["s"]
    plants = variant_plants(model, base, rng)
    dt = np.full((len(x), 1), 1e-3)
    cheap = mapped(fivebar.LAW_STEPS[fivebar.variant_name(law, base)], x, r3, plants, model, s, dt) - x
    general = mapped(fivebar.LAW_STEPS[fivebar.variant_name(law, "general")], x, r3, plants, model, s, dt) - x
    worst = max(relative(cheap[:, k:k + 2], general[:, k:k + 2]).max() for k in (0, 2, 4))
    assert worst < 1e-12, (law, base, worst)


def nominal_scenario(**controller):
    """The paper circle over ``SHORT`` s (``[integration] substeps = "auto"``) under the given controller."""
    scenario = uncertainty.preset("paper")
    return dataclasses.replace(scenario, controller=ControllerSettings(**controller),
                               simulation=dataclasses.replace(scenario.simulation, duration=SHORT))


@pytest.mark.parametrize("controller", [{"kind": "feedforward"}, {"kind": "passivity"}, {"kind": "sliding_mode"},
                                        {"kind": "computed_torque", "acceleration_feedforward": True}],
                         ids=["feedforward", "passivity", "sliding_mode", "computed_torque-feedforward"])
def test_the_laws_that_cancel_the_model_track_the_circle_to_rounding(controller):
    # Measured max |e| (rad): feedforward 1.3e-13, passivity 6.9e-15, sliding_mode 4.0e-15, computed torque with
    # feed-forward 9.5e-15.
    scenario = nominal_scenario(**controller)
    simulator = uncertainty.Simulator.from_scenario(scenario)
    assert simulator.law == controller["kind"]
    assert scenario.simulation.substeps == "auto"
    run = simulator.run(scenario.robot)
    assert np.abs(run.e).max() < 1e-9
    assert np.abs(run.tau).max() > 1.0  # it did drive the robot round


@pytest.mark.parametrize("kind", ["computed_torque", "pid"])
def test_the_other_laws_track_the_circle_as_the_independent_reference(kind):
    # Measured: the peak |e| is 1.503e-4 rad (computed torque) and 1.293e-4 rad (pid), the project's within 3.9e-6
    # and 4.6e-6 of the reference's, every instant within 4.9e-6 and 5.9e-6 of the peak.
    scenario = nominal_scenario(kind=kind)
    run = uncertainty.Simulator.from_scenario(scenario).run(scenario.robot)
    reference = reference_run(scenario, scenario.robot, method="BDF")
    peak = np.abs(reference.e).max()
    assert peak > 1e-5  # the law does not cancel the model: a real error to compare
    assert abs(np.abs(run.e).max() - peak) < 1e-3 * peak
    assert np.abs(run.e - reference.e).max() < 1e-3 * peak


@pytest.mark.parametrize("kind", KIND_KEYS)
def test_the_settings_vector_is_the_independent_one(kind):
    """Gains, lambda, K, k_s, phi and D = diag M^(theta_d(0)) (the independent M^) of ``Simulator``."""
    extra = {"switching_gain": (4.0, 7.0), "boundary_layer": 0.3} if kind == "sliding_mode" else {}
    scenario = nominal_scenario(kind=kind, omega_r=55.0, xi=0.8, **extra)
    simulator = uncertainty.Simulator.from_scenario(scenario)
    expected = settings_array(controller_settings(scenario.controller, scenario.simulation.coulomb_smoothing,
                                                  simulator.reference[0:2, 0], scenario.robot))
    np.testing.assert_allclose(simulator.control_vector, expected, rtol=1e-14, atol=0)


#: A value of each kind's own key that differs from its default.
KEY_VALUES = {"acceleration_feedforward": True, "gravity_compensation": False, "switching_gain": 5.0,
              "boundary_layer": 0.2}


@pytest.mark.parametrize(("kind", "key"), [(kind, key) for kind in KIND_KEYS for key in KEY_VALUES
                                           if key not in KIND_KEYS[kind]])
def test_a_key_of_another_kind_is_refused(kind, key):
    with pytest.raises(ScenarioError, match=rf"controller\.{key}\b"):
        uncertainty.from_dict({"controller": {"kind": kind, key: KEY_VALUES[key]}})


@pytest.mark.parametrize(("table", "key"), [
    ({"kind": "lqr"}, "kind"),
    ({"omega_r": 0}, "omega_r"),
    ({"xi": -1}, "xi"),
    ({"kind": "sliding_mode", "switching_gain": 0}, "switching_gain"),
    ({"kind": "sliding_mode", "switching_gain": [1.0, 2.0, 3.0]}, "switching_gain"),
    ({"kind": "sliding_mode", "boundary_layer": 0}, "boundary_layer"),
    ({"friction_compensation": "yes"}, "friction_compensation"),
    ({"boundary_layer": 0.2}, "boundary_layer"),  # the preset's kind, computed torque
])
def test_a_bad_controller_value_is_refused_naming_its_key(table, key):
    with pytest.raises(ScenarioError, match=rf"controller\.{key}\b"):
        uncertainty.from_dict({"controller": table})


def test_the_kinds_own_keys_are_read():
    scenario = uncertainty.from_dict({"controller": {"kind": "sliding_mode", "switching_gain": [3.0, 4.0],
                                                     "boundary_layer": 0.2, "friction_compensation": False}})
    assert scenario.controller.switching_gain == (3.0, 4.0) and scenario.controller.boundary_layer == 0.2
    assert scenario.controller.law == "sliding_mode-nofriction"
    pid = uncertainty.from_dict({"controller": {"kind": "pid", "gravity_compensation": False, "xi": 0.7}})
    assert pid.controller.law == "pid-nogravity" and pid.controller.xi == 0.7


def test_computed_torque_is_the_unchanged_closed_loop():
    assert fivebar.LAW_CLOSED_LOOPS["computed_torque"] is fivebar.closed_loop
    assert fivebar.LAW_OUTPUTS["computed_torque"] is fivebar.closed_loop_outputs
    for base in fivebar.VARIANTS:
        assert fivebar.variant_name("computed_torque", base) == base
        assert fivebar.LAW_STEPS[fivebar.variant_name("computed_torque", base)] is fivebar.RK4_STEPS[base]
    assert ControllerSettings().law == "computed_torque"
    assert uncertainty.Simulator.from_scenario(nominal_scenario()).law == "computed_torque"


@pytest.mark.parametrize("controller, compensated", [
    (ControllerSettings(), True),
    (ControllerSettings(kind="passivity"), True),
    (ControllerSettings(kind="pid", gravity_compensation=False), True),
    (ControllerSettings(kind="feedforward"), False),
    (ControllerSettings(kind="computed_torque", friction_compensation=False), False),
    (ControllerSettings(kind="sliding_mode", friction_compensation=False), False),
])
def test_the_stiffness_rule_sees_the_coulomb_friction_the_law_leaves(controller, compensated):
    """Where the law cancels the model's friction at the measured velocity, only the plant's difference
    from it is stiff near v = 0; otherwise (feed-forward, no friction compensation) the plant's whole d."""
    scenario = dataclasses.replace(uncertainty.preset("paper"), controller=controller)
    simulator = uncertainty.Simulator.from_scenario(scenario)
    plants = np.array([uncertainty.with_values(scenario.robot, {"d1": d1, "d2": d2})
                       for d1, d2 in ((52.5, 47.5), (50.0, 50.0))])
    expected = np.abs(plants[:, [INDEX["d1"], INDEX["d2"]]] - (50.0 if compensated else 0.0))
    np.testing.assert_array_equal(simulator.uncompensated_coulomb(plants), expected)
