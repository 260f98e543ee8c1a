"""The files of ``examples/``: each loads, says what the README says, and one holds gravity exactly.

The study files (those with a ``[sweep]`` or ``[[cases]]``) are for ``fivebar
study``, not scenarios: here they are loaded and their README lines checked
(tests/test_study.py runs shorter studies of the same kinds), and
``controllers.toml`` is run whole by a slow test that checks the numbers of the docs.  The design
files (those with ``[variables]``) are for ``fivebar design``, checked the same way
(``design_pick_and_place.toml`` is run whole by a slow test).
"""

import dataclasses
import pathlib

import matplotlib
import tomllib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.path import Path  # noqa: E402
from matplotlib.text import Annotation  # noqa: E402

from generated.table import KINDS  # noqa: E402
from tests.fixed_step import one_substep  # noqa: E402
from tests.test_lanes import lane_run  # noqa: E402
from uncertainty.model.parameters import INDEX, with_values  # noqa: E402
from uncertainty.model.scenario import preset  # noqa: E402
from uncertainty.model.scenario_file import from_dict, load
from uncertainty.model.settings import ControllerSettings
from uncertainty.report import plots  # noqa: E402
from uncertainty.simulation.simulate import Simulator
from uncertainty.studies import description as descriptions

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def is_study(path):
    """Whether a TOML file of examples/ is a study (a [sweep] or [[cases]]) rather than a scenario."""
    return bool({"sweep", "cases"} & set(tomllib.loads(path.read_text())))


def is_design(path):
    """Whether a TOML file of examples/ is a design (``[variables]``) rather than a scenario."""
    return "variables" in tomllib.loads(path.read_text())


SCENARIO_FILES = sorted(path for path in EXAMPLES.glob("*.toml") if not is_study(path) and not is_design(path))
STUDY_FILES = sorted(path for path in EXAMPLES.glob("*.toml") if is_study(path))
DESIGN_FILES = sorted(path for path in EXAMPLES.glob("*.toml") if is_design(path))
MASSES = ("m1_1", "m1_2", "m2_1", "m2_2")


def test_the_examples_are_there():
    assert {path.name for path in SCENARIO_FILES} >= {"pick_and_place.toml", "vertical_via_points.toml",
                                                      "paper.toml"}
    assert {path.name for path in STUDY_FILES} >= {"study_omega_friction.toml", "controllers.toml"}
    assert {path.name for path in DESIGN_FILES} >= {"design_pick_and_place.toml"}


@pytest.mark.parametrize("path", DESIGN_FILES, ids=lambda path: path.name)
def test_every_example_design_loads_and_the_readme_shows_how_to_run_it(path):
    from uncertainty.designs import description as design_descriptions

    design = design_descriptions.load(path)
    assert design.start() is not None, f"{path.name}: the base design lies within the variables"
    assert path.read_text().startswith("#"), f"{path.name}: starts with a comment header saying what it is"
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Examples", 1)[1].split("\n## ", 1)[0]
    assert f"fivebar design examples/{path.name} --out results/" in section


def test_the_design_example_chooses_gains_and_kind_for_the_pick_and_place_move():
    from uncertainty.designs import description as design_descriptions

    design = design_descriptions.load(EXAMPLES / "design_pick_and_place.toml")
    assert design.keys == ("controller.omega_r", "controller.xi", "controller.kind")
    assert design.base_file == str(EXAMPLES / "pick_and_place.toml")
    assert [(c.outputs, c.alpha, c.statistic) for c in design.objectives] == [
        (("e_sum",), 0.0, "max_upper"), (("tau1", "tau2"), 0.0, "max_abs")]
    assert design.optimiser.algorithm == "nsga2"


@pytest.mark.parametrize("path", STUDY_FILES, ids=lambda path: path.name)
def test_every_example_study_loads_and_the_readme_shows_how_to_run_it(path):
    study = descriptions.load(path)
    assert len(study) >= 2
    assert path.read_text().startswith("#"), f"{path.name}: starts with a comment header saying what it is"
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Examples", 1)[1].split("\n## ", 1)[0]
    assert f"fivebar study examples/{path.name} --out results/" in section


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda path: path.name)
def test_every_example_loads_and_has_something_fuzzy(path):
    scenario = load(path)
    assert scenario.require_uncertain()
    Simulator.from_scenario(scenario)  # the path is checked point by point against the workspace here
    assert path.read_text().startswith("#"), f"{path.name}: starts with a comment header saying what it is"


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda path: path.name)
def test_the_readme_shows_how_to_run_every_example(path):
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Examples", 1)[1].split("\n## ", 1)[0]
    assert f"fivebar analyze examples/{path.name}" in section


def test_the_paper_example_is_the_preset():
    settings = tomllib.loads((EXAMPLES / "paper.toml").read_text())
    scenario, paper = from_dict(settings), preset("paper")
    assert scenario.to_dict() == paper.to_dict()
    np.testing.assert_array_equal(scenario.robot, paper.robot)
    assert scenario.trajectory == paper.trajectory
    # Written out: every table and every parameter is in the file, not taken from the preset.
    assert set(settings) == {"preset", "robot", "trajectory", "controller", "friction", "fuzzy", "analysis"}
    assert set(settings["robot"]) | {"v1", "v2", "d1", "d2"} == set(INDEX)


def test_the_pick_and_place_example_is_the_issue_s_question():
    scenario = load(EXAMPLES / "pick_and_place.toml")
    numbers = scenario.fuzzy_numbers()
    assert tuple(numbers) == ("v1", "v2", "d1", "d2", "m_payload")
    assert numbers["m_payload"].points == (0.4, 0.5, 0.7)  # 0.5 kg, -20 % / +40 %
    assert scenario.robot[INDEX["m_payload"]] == 0.5  # the controller's model carries the nominal payload
    path = scenario.trajectory.describe()
    assert path["kind"] == "line" and path["profile"] == "quintic"
    assert path["motion_time"] < scenario.simulation.duration  # a rest phase after the move
    assert scenario.alpha_levels == (0.0, 0.5, 1.0) and len(scenario.analysis.outputs) == 5


#: The controllers study's cases, (kind, acceleration feed-forward), with their peak widths at alpha = 0 as
#: README.md and docs/examples.md give them: e_sum (mrad), tau1 and tau2 (N m).
CONTROLLER_CASES = ((("computed_torque", False), (6.49, 134, 146)), (("computed_torque", True), (6.36, 134, 146)),
                    (("feedforward", False), (1.71, 11.6, 15.6)), (("pid", False), (5.52, 156, 130)),
                    (("passivity", False), (12.2, 128, 139)), (("sliding_mode", False), (5.33, 112, 115)))
CONTROLLER_PEAK_WIDTHS = dict(CONTROLLER_CASES)


def controller_label(kind, acceleration_feedforward):
    """A case's name in docs/examples.md's table."""
    return f"`{kind}`" + (", `acceleration_feedforward = true`" if acceleration_feedforward else "")


def test_the_controllers_example_is_the_pick_and_place_move_under_each_kind():
    path = EXAMPLES / "controllers.toml"
    study = descriptions.load(path)
    base = load(EXAMPLES / "pick_and_place.toml")
    assert study.base_file == str(EXAMPLES / "pick_and_place.toml")
    cases = [(case.scenario.controller.kind, case.scenario.controller.acceleration_feedforward)
             for case in study.cases]
    assert cases == list(CONTROLLER_PEAK_WIDTHS)
    assert {kind for kind, _ in cases} == set(KINDS)  # every kind, computed torque also with feed-forward
    for case, (kind, feedforward) in zip(study.cases, cases):
        # Nothing but the law and the outputs differs from the example: its payload, friction and move.
        expected = dataclasses.replace(
            base, controller=ControllerSettings(kind=kind, acceleration_feedforward=feedforward),
            analysis=dataclasses.replace(base.analysis, outputs=("e_sum", "tau1", "tau2")))
        assert descriptions.scenario_digest(case.scenario) == descriptions.scenario_digest(expected)
        assert case.scenario.uncertain == ("v1", "v2", "d1", "d2", "m_payload")


def test_the_docs_give_the_controllers_study_s_numbers():
    readme, examples = (ROOT / "README.md").read_text(), (ROOT / "docs" / "examples.md").read_text()
    for case, (e_sum, tau1, tau2) in CONTROLLER_CASES:
        label = controller_label(*case)
        assert f"| {label} | {e_sum:g} |" in examples and f"| {tau1:g} | {tau2:g} |" in examples, label
    assert ("at most 1.71 mrad wide (sliding mode\n5.33, PID 5.52, computed torque 6.36 with the reference "
            "acceleration fed\nforward and 6.49 without, passivity 12.2)") in readme
    assert "at most 11.6 / 15.6 N m wide (tau1 / tau2), against 112 / 115" in readme


@pytest.mark.slow
def test_the_controllers_study_gives_the_numbers_of_the_docs(tmp_path):
    """The whole study (about 1.5 min on 2 processes of a 2-core machine), and its comparison figure."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import uncertainty
    from uncertainty.report.study_plots import peak_widths

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        dataset = uncertainty.study(EXAMPLES / "controllers.toml", pool, directory=tmp_path / "study",
                                    case_figures=False, progress=False)
    assert (tmp_path / "study" / "controllers.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    widths, alpha_level = peak_widths(dataset)
    assert alpha_level == 0.0
    cases = list(zip(map(str, dataset["controller.kind"].values),
                     map(bool, dataset["controller.acceleration_feedforward"].values)))
    assert cases == list(CONTROLLER_PEAK_WIDTHS)
    for index, case in enumerate(cases):
        found = [1e3 * float(widths.isel(case=index).sel(output="e_sum"))] + [
            float(widths.isel(case=index).sel(output=name)) for name in ("tau1", "tau2")]
        np.testing.assert_allclose(found, CONTROLLER_PEAK_WIDTHS[case], rtol=5e-3, err_msg=str(case))


#: The example design's numbers that README.md states: the chosen design's omega_r, xi, kind and worst
#: e_sum (mrad), the base's worst e_sum (mrad), and the range of the peak torque over the front (N m).
DESIGN_NUMBERS = {"omega_r": 115.0, "xi": 1.28, "kind": "computed_torque", "worst": 1.82, "base_worst": 6.49,
                  "effort": (157.7, 159.6)}


def test_the_readme_gives_the_design_example_s_numbers():
    readme = (ROOT / "README.md").read_text()
    numbers = DESIGN_NUMBERS
    assert (f"{numbers['effort'][0]:g} to {numbers['effort'][1]:g} N m over the whole\nfront") in readme
    assert (f"computed torque at omega_r = {numbers['omega_r']:g} rad/s, xi = {numbers['xi']:g} keeps e_sum\n"
            f"within {numbers['worst']:g} mrad, 72 % below the base gains' {numbers['base_worst']:g} mrad") in readme


@pytest.mark.slow
def test_the_design_example_gives_the_numbers_of_the_readme(tmp_path):
    """The whole design (about 10 min on 2 processes of a 2-core machine), without best/'s full analyses."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import uncertainty

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        outcome = uncertainty.design(EXAMPLES / "design_pick_and_place.toml", pool, directory=tmp_path / "design",
                                     progress=False, full_analyses=False)
    best = outcome.rows[outcome.best]
    assert best.values["controller.kind"] == DESIGN_NUMBERS["kind"]
    assert abs(best.values["controller.omega_r"] - DESIGN_NUMBERS["omega_r"]) <= 0.5
    assert abs(best.values["controller.xi"] - DESIGN_NUMBERS["xi"]) <= 5e-3
    np.testing.assert_allclose(1e3 * np.array([best.criteria["worst"], outcome.base.criteria["worst"]]),
                               [DESIGN_NUMBERS["worst"], DESIGN_NUMBERS["base_worst"]], atol=5e-3)
    front = [row.criteria["effort"] for row, rank in zip(outcome.rows, outcome.ranks) if rank == 0]
    np.testing.assert_allclose([min(front), max(front)], DESIGN_NUMBERS["effort"], atol=0.05)
    assert (tmp_path / "design" / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_vertical_example_has_gravity_and_uncertain_masses_only():
    scenario = load(EXAMPLES / "vertical_via_points.toml")
    assert scenario.robot[INDEX["g_y"]] == -9.81 and scenario.robot[INDEX["g_x"]] == 0.0
    assert scenario.uncertain == MASSES  # friction is crisp
    for name, number in scenario.fuzzy_numbers().items():
        value = scenario.robot[INDEX[name]]
        np.testing.assert_allclose(number.points, (0.95 * value, value, 1.05 * value), rtol=1e-15)
    path = scenario.trajectory.describe()
    assert path["kind"] == "via_points" and len(path["points"]) == 5
    assert path["times"][-1] < scenario.simulation.duration


def feedforward(scenario, robot_changes=None):
    robot = with_values(scenario.robot, robot_changes or {})
    controller = dataclasses.replace(scenario.controller, acceleration_feedforward=True)
    return dataclasses.replace(scenario, robot=robot, controller=controller)


def test_gravity_is_compensated_exactly_on_the_vertical_example():
    """Plant = model, feed-forward on: gravity changes the error by nothing; what error is left is RK4's.

    The friction-only roll-out (which the nominal plant runs) cancels the plant's
    and the controller's G_t symbolically; the general one computes both and
    subtracts them.  Either way the error equals the horizontal robot's, and
    that error is the integrator's truncation error on the reference: it falls
    as dt^4 (a factor of 16 per halving of dt).
    """
    vertical = one_substep(feedforward(load(EXAMPLES / "vertical_via_points.toml")))  # RK4's order in dt
    horizontal = feedforward(vertical, {"g_y": 0.0})
    simulator = Simulator.from_scenario(vertical)
    nominal = simulator.model_parameters[None]
    assert simulator.friction_only(nominal)
    error = simulator.run().e
    _, general = lane_run(simulator, nominal, "general")
    flat = Simulator.from_scenario(horizontal).run().e
    print(f"\nmax |e| with gravity, feed-forward on: {np.abs(error).max():.3e} rad (friction-only roll-out), "
          f"{np.abs(general[0, :, 0:2]).max():.3e} rad (general); without gravity {np.abs(flat).max():.3e} rad")
    np.testing.assert_array_equal(error, flat)
    assert np.abs(general[0, :, 0:2] - flat).max() <= 1e-14
    # The residual is the integrator's: fourth order in dt, below 1e-9 rad at the example's dt = 0.5 ms.
    assert vertical.simulation.dt == 5e-4
    assert np.abs(error).max() < 1e-9
    peaks = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        refined = dataclasses.replace(vertical, simulation=dataclasses.replace(vertical.simulation, dt=dt))
        peaks.append(np.abs(Simulator.from_scenario(refined).run().e).max())
    print("max |e| at dt = 1, 0.5, 0.25 ms: " + ", ".join(f"{peak:.3e}" for peak in peaks) + " rad")
    assert peaks[1] == np.abs(error).max()
    for coarse, fine in zip(peaks, peaks[1:]):
        assert 12 < coarse / fine < 20


def test_without_feedforward_the_vertical_example_needs_no_gravity_model_error():
    """Plant = model, no feed-forward: the nominal error does not depend on gravity (e'' = qd'' - w)."""
    vertical = load(EXAMPLES / "vertical_via_points.toml")
    horizontal = dataclasses.replace(vertical, robot=with_values(vertical.robot, {"g_y": 0.0}))
    simulator = Simulator.from_scenario(vertical)
    _, upright = lane_run(simulator, simulator.model_parameters[None], "general")
    flat = Simulator.from_scenario(horizontal).run().e
    assert np.abs(flat).max() > 1e-5
    assert np.abs(upright[0, :, 0:2] - flat).max() <= 1e-12



@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda path: path.name)
def test_fig6_arrow_points_along_the_path(path):
    """The drawn arrow of Fig. 6 runs forward along the path, however short the path is on the page."""
    scenario = load(path)
    simulator = Simulator.from_scenario(scenario)
    xy = simulator.xy_reference
    fig = plots.workspace(xy, scenario.robot, simulator.reference[0:2, 0])
    fig.canvas.draw()
    ax = fig.axes[0]
    [arrow] = [child.arrow_patch for child in ax.get_children() if isinstance(child, Annotation)]
    drawn = arrow.get_path()  # display coordinates: the shaft from tail to tip, then the head
    moves = np.flatnonzero(drawn.codes == Path.MOVETO)
    shaft = drawn.vertices[moves[0]:moves[1]]
    tail, tip = shaft[0], shaft[-1]
    near = np.argmin(np.hypot(*(ax.transData.transform(xy) - tip).T))
    ahead = ax.transData.transform(xy[min(near + 20, len(xy) - 1)]) - ax.transData.transform(xy[max(near - 20, 0)])
    along = np.dot(tip - tail, ahead) / (np.hypot(*(tip - tail)) * np.hypot(*ahead))
    plt.close(fig)
    assert along > 0.9, f"the arrow points {np.degrees(np.arccos(along)):.0f} degrees off the path's direction"
