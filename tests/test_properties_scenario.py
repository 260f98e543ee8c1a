"""Properties of scenario dictionaries: a valid one builds, a mutated one is refused naming its key.

The strategies draw every table of the TOML contract with values inside the preset's
well-conditioned region (so that "valid" really is valid), then mutate one entry into an
unknown key, a wrong type or an impossible value.
"""

import copy

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import uncertainty
from tests.properties import costly, count_example
from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import ScenarioError
from uncertainty.model.scenario_file import from_dict

FRICTION_SETS = (("v1", "d2"), ("v1", "v2", "d1", "d2"), ("v2", "m2_1"), ("v1", "d1", "m2_1"))


def floats(low, high):
    return st.floats(min_value=low, max_value=high, allow_nan=False, allow_infinity=False)


@st.composite
def valid_scenarios(draw):
    """Scenario dictionaries that must build and run (short trajectories, small analyses)."""
    dt = draw(st.sampled_from([1e-3, 2e-3]))
    steps = draw(st.integers(20, 60))
    settings = {
        "preset": "paper",
        "trajectory": {"centre": [draw(floats(-0.03, 0.03)), draw(floats(0.07, 0.13))],
                       "radius": draw(floats(0.005, 0.06)), "period": draw(floats(1.0, 4.0)),
                       "duration": round(steps * dt, 12), "dt": dt,
                       "direction": draw(st.sampled_from(["counter-clockwise", "clockwise"])),
                       "start_angle": draw(floats(-3.0, 3.0))},
        "controller": {"omega_r": draw(floats(40.0, 100.0)), "xi": draw(floats(0.7, 1.5)),
                       "acceleration_feedforward": draw(st.booleans())},
        "friction": {"v": [draw(floats(80.0, 120.0)), draw(floats(80.0, 120.0))],
                     "d": [draw(floats(0.0, 60.0)), draw(floats(0.0, 60.0))],
                     "coulomb_smoothing": draw(floats(0.005, 0.05))},
    }
    names = draw(st.sampled_from(FRICTION_SETS))
    if "d1" in names:  # a dispersion of a zero Coulomb coefficient would make nothing fuzzy
        settings["friction"]["d"][0] = max(settings["friction"]["d"][0], 10.0)
    if "d2" in names:
        settings["friction"]["d"][1] = max(settings["friction"]["d"][1], 10.0)
    levels = sorted(set(draw(st.lists(st.sampled_from([0.0, 0.25, 0.5, 0.75, 1.0]), min_size=1, max_size=4))))
    if levels == [1.0]:
        levels = [0.0, 1.0]
    settings["fuzzy"] = {"alpha_levels": levels,
                         "dispersion": {name: draw(floats(0.5, 8.0)) for name in names}}
    outputs = draw(st.lists(st.sampled_from(["e1", "e2", "e_sum", "xp", "yp"]), min_size=1, max_size=5,
                            unique=True))
    settings["analysis"] = {"outputs": outputs, "seed": draw(st.integers(0, 2**31)),
                            "population_per_variable": draw(st.integers(2, 4)), "generations": 1,
                            "polish": draw(st.booleans()),
                            "polish_every_bound": draw(st.sampled_from([True, False, "auto"]))}
    return settings


#: Mutations: (table, key) -> impossible values with the words their error must contain.
IMPOSSIBLE = {
    ("trajectory", "radius"): [(-0.01, "positive"), (0.0, "positive")],
    ("trajectory", "period"): [(-1.0, "positive")],
    ("trajectory", "dt"): [(-1e-3, "positive"), (0.0007, "multiple")],
    ("trajectory", "duration"): [(0.0, "positive"), (float("inf"), "finite")],
    ("trajectory", "direction"): [("sideways", "clockwise")],
    ("controller", "omega_r"): [(-5.0, "positive")],
    ("controller", "xi"): [(0.0, "positive")],
    ("friction", "coulomb_smoothing"): [(-0.01, "negative")],
    ("fuzzy", "alpha_levels"): [([0.0, 1.5], "[0, 1]"), ([0.5, 0.2], "increasing"), ([], "non-empty")],
    ("analysis", "outputs"): [(["e3"], "unknown output"), ([], "non-empty")],
    ("analysis", "seed"): [(-1, "at least 0"), (1.5, "integer")],
    ("analysis", "generations"): [(0, "at least 1")],
    ("analysis", "crossover"): [(1.5, "[0, 1]")],
}


@st.composite
def mutated_scenarios(draw):
    """(settings, key, words): a valid dictionary with one entry made invalid."""
    settings = copy.deepcopy(draw(valid_scenarios()))
    kind = draw(st.sampled_from(["unknown key", "wrong type", "impossible value", "dispersion"]))
    if kind == "unknown key":
        table = draw(st.sampled_from(["trajectory", "controller", "friction", "fuzzy", "analysis", "robot"]))
        name = draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=3, max_size=10))
        if name in {"centre", "radius", "period", "duration", "dt", "direction", "start_angle", "omega_r", "xi",
                    "acceleration_feedforward", "v", "d", "coulomb_smoothing", "alpha_levels", "dispersion",
                    "outputs", "seed", "population_per_variable", "generations", "stall_generations", "crossover",
                    "mutation", "polish", "singularity_margin", "kind", "parameters"} or "_" in name[:1]:
            name = "colour_" + name
        settings.setdefault(table, {})[name] = 1.0
        return settings, f"{table}.{name}", "unknown key"
    if kind == "wrong type":
        table, key = draw(st.sampled_from([("trajectory", "radius"), ("controller", "omega_r"),
                                           ("friction", "coulomb_smoothing"), ("analysis", "generations"),
                                           ("controller", "acceleration_feedforward")]))
        settings[table][key] = draw(st.sampled_from(["large", None, [1, 2]]))
        return settings, f"{table}.{key}", "expected"
    if kind == "dispersion":
        name = draw(st.sampled_from(sorted(settings["fuzzy"]["dispersion"])))
        value, words = draw(st.sampled_from([(-1.0, "negative"), (100.0, "below 100"), ("5", "number")]))
        settings["fuzzy"]["dispersion"][name] = value
        return settings, f"fuzzy.dispersion.{name}", words
    (table, key), choices = draw(st.sampled_from(sorted(IMPOSSIBLE.items())))
    value, words = draw(st.sampled_from(choices))
    settings[table][key] = value
    if words == "multiple":  # a grid that does not fit: either key of the pair may be named
        return settings, ("trajectory.duration", "trajectory.dt"), words
    return settings, f"{table}.{key}", words


@given(valid_scenarios())
def test_a_valid_scenario_dictionary_builds(settings):
    count_example("valid scenario dictionaries build")
    scenario = from_dict(settings)
    assert scenario.analysis.outputs == tuple(settings["analysis"]["outputs"])
    assert scenario.uncertain == tuple(sorted(settings["fuzzy"]["dispersion"], key=scenario_order))


def scenario_order(name):
    return INDEX[name]


@given(mutated_scenarios())
def test_a_mutated_scenario_is_refused_naming_its_key(case):
    count_example("mutated scenario dictionaries refused, naming the key")
    settings, key, words = case
    with pytest.raises(ScenarioError) as error:
        from_dict(settings)
    message = str(error.value)
    # The message starts with the key (or an element of it: `fuzzy.alpha_levels[1]: ...`).
    assert message.startswith(key if isinstance(key, tuple) else (key,)), (key, message)
    assert words in message, (words, message)


@costly(quick_examples=6)
@given(valid_scenarios())
def test_a_valid_scenario_runs_to_finite_nested_bounds(settings):
    count_example("valid scenarios analysed: finite, nested bounds")
    result = uncertainty.analyze(from_dict(settings), progress=False, polish_budget=2)
    lower, upper = result.bounds[..., 0], result.bounds[..., 1]
    assert np.all(np.isfinite(result.bounds))
    assert np.all(lower <= upper)
    # Nested: a higher alpha-level's interval lies inside a lower one's, bit for bit.
    assert np.all(lower[:, 1:] >= lower[:, :-1]) and np.all(upper[:, 1:] <= upper[:, :-1])
    nominal = result.nominal
    assert np.all(lower[:, -1] <= nominal) and np.all(nominal <= upper[:, -1])
