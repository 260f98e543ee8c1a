"""Robust design: every refusal names its key, the criteria are what they say, the front is non-dominated,
best.toml reproduces its objectives bit for bit, and a design run resumes and parallelises without changing
a number.

The designs are short (0.1 s of the circle, one DE generation, alpha = 0, two fuzzy friction parameters),
so that the numbers, not the time, are the point.
"""

import itertools
import json
import multiprocessing
import pathlib
import textwrap
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
import tomllib
import xarray as xr
from hypothesis import given
from hypothesis import strategies as st
from test_study import SHORT_BASE_TOML as SHORT_BASE

import uncertainty
from uncertainty.cli import parser as cli
from uncertainty.designs import criteria as criteria_module
from uncertainty.designs import description as descriptions
from uncertainty.designs import evaluations as evaluation_module
from uncertainty.designs import run as design_run
from uncertainty.model import scenario_file, toml_text
from uncertainty.model.scenario import ScenarioError
from uncertainty.report import xarray_io

ONE_VARIABLE = """\
[variables]
"controller.omega_r" = [30, 150]
[objectives]
worst = { output = "e_sum", alpha = 0.0, statistic = "max_upper" }
[optimiser]
evaluations = 6
"""
TWO_OBJECTIVES = """\
[variables]
"controller.omega_r" = [30, 150]
"controller.kind" = ["computed_torque", "passivity"]
[objectives]
worst = { output = "e_sum", alpha = 0.0, statistic = "max_upper" }
effort = { output = ["tau1", "tau2"], alpha = 0.0, statistic = "max_abs" }
[constraints]
tau_peak = { output = "tau2", alpha = 0.0, statistic = "max_abs", at_most = 1000.0 }
[optimiser]
population = 4
evaluations = 8
seed = 3
"""


def write_design(folder, body, base=SHORT_BASE, name="design.toml"):
    path = pathlib.Path(folder) / name
    path.write_text(base + textwrap.dedent(body))
    return path


def comparable(dataset):
    """design.nc without what differs between runs that compute the same numbers (times, provenance)."""
    return dataset.drop_vars("wall_s").assign_attrs({})


# -- refusals ---------------------------------------------------------------------------------------------

REFUSALS = [
    ("not a scenario key", ONE_VARIABLE.replace("controller.omega_r", "controller.omega_rr"),
     'variables."controller.omega_rr": 30.0 on the base: controller.omega_rr: unknown key'),
    ("not a table of the scenario", ONE_VARIABLE.replace("controller.omega_r", "robots.l1_1"),
     'variables."robots.l1_1"'),
    ("bounds reversed", ONE_VARIABLE.replace("[30, 150]", "[150, 30]"),
     'variables."controller.omega_r": bounds reversed or empty: lower 150 >= upper 30'),
    ("a bound the key cannot take", ONE_VARIABLE.replace("[30, 150]", "[-10, 150]"),
     'variables."controller.omega_r": -10.0 on the base: controller.omega_r: must be positive'),
    ("an unknown choice", ONE_VARIABLE.replace('"controller.omega_r" = [30, 150]',
                                               '"controller.kind" = ["computed_torque", "pdi"]'),
     'variables."controller.kind": "pdi" on the base: controller.kind: unknown kind'),
    ("an unknown statistic", ONE_VARIABLE.replace("max_upper", "max_uper"),
     "objectives.worst.statistic: unknown statistic 'max_uper'; known: max_upper"),
    ("an unknown output", ONE_VARIABLE.replace('output = "e_sum"', 'output = "e3"'),
     "objectives.worst.output: unknown output 'e3'"),
    ("outputs of two units", ONE_VARIABLE.replace('output = "e_sum"', 'output = ["e_sum", "tau1"]'),
     "objectives.worst.output: the outputs of one criterion share a unit"),
    ("an alpha-level out of [0, 1]", ONE_VARIABLE.replace("alpha = 0.0", "alpha = 1.5"),
     "objectives.worst.alpha: an alpha-level lies in [0, 1], got 1.5"),
    ("a constraint without a limit", ONE_VARIABLE + '[constraints]\npeak = { output = "tau1", alpha = 0.0, '
                                                    'statistic = "max_abs" }\n',
     "constraints.peak: a constraint needs a limit"),
    ("an objective with a limit", ONE_VARIABLE.replace('statistic = "max_upper"', 'statistic = "max_upper", '
                                                                                  'at_most = 1.0'),
     "objectives.worst.at_most: an objective is minimised and has no limit"),
    ("an unknown key of a criterion", ONE_VARIABLE.replace('statistic = "max_upper"', 'statistic = "max_upper", '
                                                                                      'weight = 2'),
     "objectives.worst.weight: unknown key"),
    ("an unknown optimiser key", ONE_VARIABLE + "budget = 3\n", "optimiser.budget: unknown key"),
    ("an unknown algorithm", ONE_VARIABLE + 'algorithm = "cmaes"\n', "optimiser.algorithm: unknown algorithm"),
    ("pattern search over a choice", TWO_OBJECTIVES.replace("seed = 3", 'seed = 3\nalgorithm = "pattern_search"'),
     "optimiser.algorithm: pattern_search searches intervals for one objective"),
    ("a ga for two objectives", TWO_OBJECTIVES.replace("seed = 3", 'seed = 3\nalgorithm = "ga"'),
     "optimiser.algorithm: ga minimises one objective"),
    ("choose an unknown objective", ONE_VARIABLE + 'choose = "effort"\n',
     'optimiser.choose: expected "compromise" or the name of an objective (worst)'),
    ("zero evaluations", ONE_VARIABLE.replace("evaluations = 6", "evaluations = 0"),
     "optimiser.evaluations: expected a whole number >= 1"),
    ("a linked key to no variable", ONE_VARIABLE + '[linked]\n"controller.xi" = "controller.omega"\n',
     'linked."controller.xi": "controller.omega" is not a variable'),
    ("an unknown table", ONE_VARIABLE + "[sweep]\n", "sweep: unknown key of a design"),
    ("no objectives", ONE_VARIABLE.replace("[objectives]\nworst = ", "[constraints]\nworst = "),
     "objectives: missing"),
    ("a variable the criteria set", ONE_VARIABLE.replace('"controller.omega_r" = [30, 150]',
                                                         '"fuzzy.alpha_levels" = [[0.0], [0.0, 1.0]]'),
     'variables."fuzzy.alpha_levels": set by the criteria'),
    ("a choice given twice", ONE_VARIABLE.replace("[30, 150]", "[30, 40, 30]"),
     'variables."controller.omega_r": the choice 30 is given twice'),
    ("a base with nothing fuzzy", ONE_VARIABLE, "base: "),
]


@pytest.mark.parametrize(("what", "body", "message"), REFUSALS, ids=[case[0] for case in REFUSALS])
def test_bad_design_is_refused_naming_the_key_and_nothing_is_written(tmp_path, capsys, what, body, message):
    base = SHORT_BASE
    if what == "a base with nothing fuzzy":
        base = '[base.fuzzy]\ndispersion = { v1 = 0, v2 = 0, d1 = 0, d2 = 0 }\n'
    path = write_design(tmp_path, body, base=base)
    with pytest.raises(ScenarioError) as refused:
        descriptions.load(path)
    assert message in str(refused.value)
    out = tmp_path / "out"
    assert cli.main(["design", str(path), "--out", str(out), "--workers", "1"]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_design_out_of_reach_is_infeasible_not_an_error(tmp_path):
    path = write_design(tmp_path, """\
        [variables]
        "robot.l1_1" = [0.05, 0.3]
        [objectives]
        worst = { output = "e_sum", alpha = 0.0, statistic = "max_upper" }
        [optimiser]
        evaluations = 2
        """)
    design = descriptions.load(path)  # 0.05 m puts the circle out of reach: not refused
    refused = evaluation_module.prepare(design, {"robot.l1_1": 0.05}, 20)
    assert refused.scenario is None and "out of reach" in refused.reason
    evaluation = evaluation_module.refused(refused, design.criteria)
    objectives, constraints = evaluation_module.objectives_and_constraints([evaluation], design)
    assert np.isinf(objectives).all() and constraints[0, -1] == 1.0


def test_an_out_of_reach_choice_is_recorded_as_infeasible_and_the_run_goes_on(tmp_path):
    from generated.fivebar import PAPER

    path = write_design(tmp_path, f"""\
        [variables]
        "robot.l1_1" = {{ choices = [0.05, {PAPER["l1_1"]!r}] }}
        [objectives]
        worst = {{ output = "e_sum", alpha = 0.0, statistic = "max_upper" }}
        [optimiser]
        algorithm = "ga"
        population = 2
        evaluations = 2
        """)
    outcome = uncertainty.design(path, directory=tmp_path / "out", progress=False, full_analyses=False)
    dataset = xarray_io.read_netcdf(tmp_path / "out" / "design.nc")
    short = dataset["robot.l1_1"].values == "0.05"
    assert short.any() and (~short).any()
    assert np.all(dataset["valid"].values[short] == 0) and np.all(dataset["feasible"].values[short] == 0)
    assert all("out of reach" in reason for reason in dataset["reason"].values[short])
    assert np.all(np.isnan(dataset["objectives"].values[short]))
    assert np.all(dataset["pareto_rank"].values[short] == -1)
    assert outcome.counts["refused"] == int(short[1:].sum())
    best = int(dataset["best_design"])
    assert dataset["robot.l1_1"].values[best] == repr(PAPER["l1_1"])


# -- criteria, ranks, choice, TOML ------------------------------------------------------------------------

def test_each_statistic_is_what_it_says_on_hand_made_bounds():
    t = np.linspace(0.0, 1.0, 5)
    lower = np.array([-1.0, -3.0, 0.5, -0.2, -0.1])
    upper = np.array([2.0, 1.0, 4.0, 0.3, 0.6])
    bounds = xr.DataArray(np.stack([lower, upper], axis=-1)[None, None], dims=("output", "alpha", "t", "bound"),
                          coords={"output": ["tau1"], "alpha": [0.0], "t": t, "bound": ["lower", "upper"]})
    expected = {"max_upper": 4.0, "min_lower": -3.0, "max_abs": 4.0, "max_width": 4.0,
                "mean_width": float(np.mean([3.0, 4.0, 3.5, 0.5, 0.7])), "final_abs": 0.6}
    assert set(expected) == set(criteria_module.STATISTICS)
    for statistic, value in expected.items():
        criterion = criteria_module.Criterion("c", ("tau1",), 0.0, statistic)
        assert criterion.value(bounds) == pytest.approx(value, rel=0, abs=1e-15)
    limited = criteria_module.Criterion("c", ("tau1",), 0.0, "max_abs", at_most=3.0, at_least=1.0)
    assert (limited.violation(4.0), limited.violation(2.0), limited.violation(0.25)) == (1.0, 0.0, 0.75)


@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 5)), min_size=1, max_size=12),
       st.lists(st.booleans(), min_size=12, max_size=12))
def test_pareto_ranks_against_their_definition(points, feasible):
    objectives = np.array(points, dtype=float)
    feasible = np.array(feasible[:len(points)])
    ranks = design_run.pareto_ranks(objectives, feasible)
    assert np.all(ranks[~feasible] == -1)

    def dominates(a, b):
        return np.all(objectives[a] <= objectives[b]) and np.any(objectives[a] < objectives[b])

    for i in np.flatnonzero(feasible):
        # rank r: dominated by a design of rank r - 1 (for r > 0), by none of rank >= r
        assert not any(dominates(j, i) for j in np.flatnonzero(feasible) if ranks[j] >= ranks[i])
        if ranks[i] > 0:
            assert any(dominates(j, i) for j in np.flatnonzero(ranks == ranks[i] - 1))


def test_the_compromise_is_the_front_design_nearest_the_ideal_point():
    objectives = np.array([[0.0, 10.0], [4.0, 4.0], [10.0, 0.0], [5.0, 6.0]])
    ranks = design_run.pareto_ranks(objectives, np.ones(4, dtype=bool))
    assert ranks.tolist() == [0, 0, 0, 1]
    # without a reference, each objective scaled by its range over the front
    best, chosen = design_run.choose(objectives, ranks)
    assert best == 1 and chosen == (1, 0, 2)
    # relative to the base design: an objective that barely varies (160 +- 2) weighs what it changes
    relative = np.array([[1.8, 159.6], [20.0, 158.9], [31.0, 158.7], [6.5, 159.7]])
    ranks = design_run.pareto_ranks(relative, np.ones(4, dtype=bool))
    assert ranks.tolist() == [0, 0, 0, 1]
    assert design_run.choose(relative, ranks)[0] == 1  # by the range: 0.9 N m weighs as much as 29 mrad
    assert design_run.choose(relative, ranks, reference=relative[3])[0] == 0
    assert design_run.choose(relative, ranks, rule=1) == (2, (2, 0))
    assert design_run.choose(objectives[:, :1], design_run.pareto_ranks(objectives[:, :1], np.ones(4, bool))) == (
        0, (0,))
    assert design_run.choose(objectives, np.full(4, -1)) == (None, ())


@given(st.recursive(st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.text(max_size=8),
                              st.floats(allow_nan=False, allow_infinity=False)),
                    lambda leaves: st.lists(leaves, max_size=3), max_leaves=6))
def test_toml_text_reads_back_exactly(value):
    settings = {"robot": {"l1_1": value}, "fuzzy": {"parameters": {"m_payload": {"triangular": [0.4, 0.5, 0.7]}}},
                "a key": {"b.c": value}}
    assert tomllib.loads(toml_text.dumps(settings)) == settings


# -- runs -------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def one_variable_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("design")
    path = write_design(folder, ONE_VARIABLE)
    out = folder / "out"
    outcome = uncertainty.design(path, directory=out, progress=False)
    return path, out, outcome


def test_one_variable_design_writes_its_files_and_improves_on_the_base(one_variable_run):
    path, out, outcome = one_variable_run
    assert sorted(entry.name for entry in out.iterdir()) == ["best", "best.toml", "convergence.png", "design.nc",
                                                            "evaluations"]
    dataset = xarray_io.read_netcdf(out / "design.nc")
    assert dataset.sizes["design"] == 1 + 6
    assert dataset["origin"].values[0] == "base" and dataset["controller.omega_r"].values[0] == 70.0
    worst = dataset["objectives"].sel(objective="worst").values
    best = int(dataset["best_design"])
    assert worst[best] == worst.min() and worst[best] < worst[0]
    assert dataset["chosen"].values.sum() == 1 and dataset["chosen"].values[best] == 1
    # every design lies within the variable's bounds, and the analyses ran at the criteria's level only
    assert np.all((30 <= dataset["controller.omega_r"].values) & (dataset["controller.omega_r"].values <= 150))
    envelope = xarray_io.read_netcdf(out / "evaluations" / str(dataset["case_id"].values[best]) / "envelope.nc")
    assert envelope["alpha"].values.tolist() == [0.0] and envelope["output"].values.tolist() == ["e_sum"]
    # best/ is a study of the chosen design at the base's levels
    study = xarray_io.read_netcdf(out / "best" / "study.nc")
    assert study["alpha"].values.tolist() == [0.0, 1.0]
    assert study["controller.omega_r"].values.tolist() == [dataset["controller.omega_r"].values[best]]


def test_best_toml_reproduces_the_objectives_bit_for_bit(one_variable_run, tmp_path):
    _, out, outcome = one_variable_run
    dataset = xarray_io.read_netcdf(out / "design.nc")
    best = int(dataset["best_design"])
    assert cli.main(["analyze", str(out / "best.toml"), "--out", str(tmp_path / "direct")]) == 0
    direct = xarray_io.read_netcdf(tmp_path / "direct" / "envelope.nc")
    (criterion,) = outcome.design.objectives
    assert criterion.value(direct["bounds"]) == dataset["objectives"].sel(objective="worst").values[best]


def test_a_rerun_with_more_evaluations_reuses_every_analysis(one_variable_run, tmp_path):
    path, out, first = one_variable_run
    import shutil

    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    longer = write_design(tmp_path, ONE_VARIABLE.replace("evaluations = 6", "evaluations = 9"))
    second = uncertainty.design(longer, directory=copy, progress=False, full_analyses=False)
    assert [row.values for row in second.rows[:7]] == [row.values for row in first.rows]
    assert second.counts["computed"] == len({row.case_id for row in second.rows}) - len(
        {row.case_id for row in first.rows})
    again = uncertainty.design(longer, directory=copy, progress=False, full_analyses=False)
    assert again.counts["computed"] == 0


def test_a_killed_design_run_resumes_to_the_same_design_nc(tmp_path):
    path = write_design(tmp_path, TWO_OBJECTIVES)
    whole = uncertainty.design(path, directory=tmp_path / "whole", progress=False, full_analyses=False)

    class Killed(Exception):
        pass

    def kill_after_first_batch(done, budget, best):
        raise Killed

    with pytest.raises(Killed):
        uncertainty.design(path, directory=tmp_path / "resumed", progress=kill_after_first_batch,
                           full_analyses=False)
    kept = list((tmp_path / "resumed" / "evaluations").iterdir())
    assert 0 < len(kept) < len({row.case_id for row in whole.rows})
    resumed = uncertainty.design(path, directory=tmp_path / "resumed", progress=False, full_analyses=False)
    assert resumed.counts["computed"] == len({row.case_id for row in whole.rows}) - len(kept)
    first = xarray_io.read_netcdf(tmp_path / "whole" / "design.nc")
    second = xarray_io.read_netcdf(tmp_path / "resumed" / "design.nc")
    xr.testing.assert_identical(comparable(first), comparable(second))


def test_two_objectives_front_is_non_dominated_and_parallel_equals_serial(tmp_path):
    path = write_design(tmp_path, TWO_OBJECTIVES)
    serial = uncertainty.design(path, directory=tmp_path / "serial", progress=False)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        parallel = uncertainty.design(path, pool, directory=tmp_path / "parallel", progress=False,
                                      full_analyses=False)
    first = xarray_io.read_netcdf(tmp_path / "serial" / "design.nc")
    second = xarray_io.read_netcdf(tmp_path / "parallel" / "design.nc")
    xr.testing.assert_identical(comparable(first), comparable(second))
    assert [row.values for row in serial.rows] == [row.values for row in parallel.rows]

    objectives = first["objectives"].values
    feasible = first["feasible"].values.astype(bool)
    front = first["pareto_rank"].values == 0
    assert front.any() and np.all(feasible[front])
    for i, j in itertools.product(np.flatnonzero(front), np.flatnonzero(feasible)):
        assert not (np.all(objectives[j] <= objectives[i]) and np.any(objectives[j] < objectives[i]))
    kinds = set(first["controller.kind"].values.tolist())
    assert kinds <= {"computed_torque", "passivity"}
    assert (tmp_path / "serial" / "pareto.png").is_file()
    # best/ holds the chosen designs (the compromise and each objective's best) at the base's levels
    chosen = np.flatnonzero(first["chosen"].values)
    study = xarray_io.read_netcdf(tmp_path / "serial" / "best" / "study.nc")
    assert study.sizes["case"] == len({str(first["case_id"].values[i]) for i in chosen})
    # each front design's objectives are those of a direct analysis of its scenario, bit for bit
    for row in np.flatnonzero(front)[:2]:
        settings = serial.design.scenario_settings(serial.values(int(row)))
        result = uncertainty.analyze(scenario_file.from_dict(settings), progress=False)
        bounds = result.to_xarray()["bounds"]
        for criterion in serial.design.objectives:
            assert criterion.value(bounds) == objectives[row, list(first["objective"].values).index(criterion.name)]


def test_the_cli_prints_the_front_and_the_improvement(one_variable_run, capsys):
    path, out, _ = one_variable_run
    assert cli.main(["design", str(path), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "6 evaluations (pattern_search, seed 1): 0 analysed" in printed
    assert "best design (* the chosen design; the base last):" in printed
    assert "worst: " in printed and "against the base's" in printed and " %)" in printed
    dataset = xarray_io.read_netcdf(out / "design.nc")
    assert json.loads(dataset.attrs["optimiser"])["algorithm"] == "pattern_search"


def test_the_docs_name_every_key_statistic_and_algorithm_of_a_design_file():
    # The parsers below the top level are not reached by tests/test_docs.py's probe (a design needs its
    # variables and objectives before its optimiser is read): named here from the code.
    from uncertainty.designs import optimiser

    text = (pathlib.Path(__file__).resolve().parent.parent / "docs" / "scenarios.md").read_text()
    section = text[text.index("## Design files"):]
    for name in (*optimiser.OPTIMISER_KEYS, *optimiser.ALGORITHMS, *criteria_module.CRITERION_KEYS,
                 *criteria_module.STATISTICS):
        assert f"`{name}`" in section or f'`"{name}"`' in section, name


def _searched(search, objective):
    asked = []
    while search.has_next():
        numbers = search.ask()
        asked.append(numbers)
        search.tell(objective(numbers), np.zeros((len(numbers), 1)))
    return np.vstack(asked)


def test_pattern_search_beats_a_25_point_grid_on_an_interior_minimum_within_25_evaluations():
    from uncertainty.designs.optimiser import OptimiserSettings, Search
    from uncertainty.designs.variables import Interval

    def objective(numbers):
        return (numbers - 137.3) ** 2

    search = Search((Interval("controller.omega_r", 30.0, 150.0),), 1, 1, OptimiserSettings("pattern_search", 25),
                    [70.0])
    asked = _searched(search, objective)
    assert len(asked) <= 25
    grid = np.linspace(30.0, 150.0, 25)[:, None]
    best = asked[np.argmin(objective(asked)[:, 0])]
    assert objective(best[None])[0, 0] <= objective(grid).min()
    assert abs(best[0] - 137.3) <= grid[1, 0] - grid[0, 0]


def test_the_same_seed_asks_for_the_same_designs_in_two_variables():
    # pymoo 0.6.2's pattern search draws its exploration order from an unseeded generator; ours is seeded
    from uncertainty.designs.optimiser import OptimiserSettings, Search
    from uncertainty.designs.variables import Interval

    def objective(numbers):
        return ((numbers - [137.3, 0.8]) ** 2).sum(axis=1, keepdims=True)

    variables = (Interval("controller.omega_r", 30.0, 150.0), Interval("controller.xi", 0.5, 1.5))
    runs = [_searched(Search(variables, 1, 1, OptimiserSettings(algorithm, 24, 6, seed=5), [70.0, 1.0]), objective)
            for algorithm in ("pattern_search", "pattern_search", "ga", "ga")]
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[2], runs[3])
