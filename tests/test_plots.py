"""Figures say what was fuzzy and fit any task.

The figures are built from small synthetic results (made-up bounds about a
path through via points that ends at rest, no analysis), for 2, 3 and 7
alpha-levels and 1, 4 and all uncertain parameters.  What is checked is read
back from the returned figures: titles, legend handles against the drawn
artists, window extents after drawing, and the vertices of the drawn boxes
against P_ref + M (P_bound - P_ref) computed here from the bounds.
"""

import dataclasses

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from generated import fivebar  # noqa: E402
from uncertainty.cli import parser as cli  # noqa: E402
from uncertainty.model.parameters import PARAMETERS, paper_vector  # noqa: E402
from uncertainty.report import plots
from uncertainty.report.result import FuzzyResult  # noqa: E402

OUTPUTS = ("e1", "e2", "e_sum", "xp", "yp")
FRICTION = ("v1", "v2", "d1", "d2")
VIA_POINTS = np.array([[-0.04, 0.08], [0.0, 0.13], [0.03, 0.09], [0.05, 0.11]])
VIA_TIMES = [0.0, 0.6, 1.2, 2.0]
MOTION_END = VIA_TIMES[-1]
DURATION = 3.0


def via_point_path(t):
    """A path through VIA_POINTS at VIA_TIMES (piecewise linear), at rest after the last."""
    return np.column_stack([np.interp(t, VIA_TIMES, VIA_POINTS[:, i]) for i in (0, 1)])


def synthetic_result(n_levels=3, uncertain=FRICTION, dispersion=5.0, scale=1.0, crisp_top=True):
    """A FuzzyResult with made-up nested bounds; its deviations die out after the motion ends."""
    t = np.linspace(0.0, DURATION, 601)
    alpha_levels = tuple(np.linspace(0.0, 1.0, n_levels).tolist())
    xy = via_point_path(t)
    activity = np.where(t <= MOTION_END, 1.0, np.exp(-(t - MOTION_END) / 0.1))
    shape = scale * 1e-3 * activity * (1.2 + np.sin(7 * t))
    nominal_error = 1e-4 * activity * np.sin(3 * t)
    bounds = np.empty((len(OUTPUTS), n_levels, len(t), 2))
    for k, alpha_level in enumerate(alpha_levels):
        half = (1 - alpha_level) * shape + (0.0 if crisp_top else 0.1 * shape)
        for i, centre in enumerate((nominal_error, -nominal_error)):
            bounds[i, k, :, 0], bounds[i, k, :, 1] = centre - half, centre + half
        bounds[2, k, :, 0] = np.maximum(0.0, 2 * np.abs(nominal_error) - 2 * half)
        bounds[2, k, :, 1] = 2 * np.abs(nominal_error) + 2 * half
        for i, centre in ((3, xy[:, 0]), (4, xy[:, 1])):
            bounds[i, k, :, 0], bounds[i, k, :, 1] = centre - 0.3 * half, centre + 0.5 * half
    nominal = np.array([nominal_error, -nominal_error, 2 * np.abs(nominal_error), xy[:, 0], xy[:, 1]])
    robot = paper_vector()
    qd = np.asarray(fivebar.inverse_kinematics.map(len(t))(xy.T, robot)).T
    settings = {"trajectory": {"kind": "via_points", "points": VIA_POINTS.tolist(), "times": VIA_TIMES},
                "fuzzy": {"alpha_levels": list(alpha_levels), "dispersion": {name: dispersion for name in uncertain}}}
    return FuzzyResult(t=t, outputs=OUTPUTS, alpha_levels=alpha_levels, bounds=bounds,
                       arguments=np.zeros(bounds.shape + (len(uncertain),)), uncertain=tuple(uncertain),
                       boxes=np.zeros((n_levels, len(uncertain), 2)), nominal=nominal, xy_reference=xy, qd=qd,
                       robot=robot, n_simulations=0, counts={}, settings=settings, seed=0, wall_s=0.0)


def envelope_figures(result):
    return {"fig8": result.plot_joint_error(), "fig8b": result.plot_error_sum(), "fig9": result.plot_end_effector()}


def titles(fig):
    found = [ax.get_title() for ax in fig.axes if ax.get_title()]
    if fig._suptitle is not None:
        found.append(fig._suptitle.get_text())
    return found


def legends(fig):
    return [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)


def handle_color(handle):
    if isinstance(handle, Line2D):
        return to_rgba(handle.get_color())
    return tuple(handle.get_facecolor())


def artists_labelled(fig, label):
    """(kind, colour) of every drawn line and filled collection labelled ``label``."""
    found = []
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_label() == label:
                found.append(("line", to_rgba(line.get_color())))
        for collection in ax.collections:
            if collection.get_label() == label:
                for color in collection.get_facecolor():
                    found.append(("fill", tuple(color)))
    return found


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.mark.parametrize("uncertain", [("m2_1",), FRICTION, PARAMETERS], ids=["1", "4", "all"])
def test_titles_name_the_uncertain_parameters(uncertain):
    result = synthetic_result(uncertain=uncertain)
    for name, fig in envelope_figures(result).items():
        text = "\n".join(titles(fig))
        assert "friction" not in text, name
        if len(uncertain) <= 4:
            assert all(parameter in text for parameter in uncertain), (name, text)
            assert "±5 %" in text
        else:
            assert f"{len(PARAMETERS)} fuzzy parameters: l1_1, l1_2" in text
            assert "see meta.json" in text and "±5 %" in text
        for title in titles(fig):
            lines = title.split("\n")
            assert len(lines) <= 2 and max(len(line) for line in lines) <= 80, (name, title)


def test_description_of_mixed_dispersions_and_shapes():
    fuzzy = {"dispersion": {"v1": 5.0, "d1": 5.0, "m2_1": 10.0},
             "parameters": {"m_payload": {"triangular": [0.4, 0.5, 0.7]}, "l2_1": {"shape": "trapezoidal"}}}
    text = plots.fuzzy_description(("m2_1", "v1", "d1", "m_payload", "l2_1"), fuzzy, width=200)
    assert text == "fuzzy: m2_1 (±10 %); v1, d1 (±5 %); m_payload (triangular); l2_1 (trapezoidal)"
    assert plots.fuzzy_description(("m2_1", "l2_1")) == "fuzzy: m2_1, l2_1"
    assert plots.fuzzy_description(()) == ""
    short = plots.fuzzy_description(PARAMETERS, {"dispersion": {"v1": 5.0}}, width=55)
    assert short.startswith(f"{len(PARAMETERS)} fuzzy parameters: l1_1") and short.endswith(", ... (see meta.json)")
    assert len(short) <= 55 and "l1_1, l1_2, ..." in short


@pytest.mark.parametrize("n_levels", [2, 3, 7])
def test_legend_colours_are_the_drawn_colours_and_distinct(n_levels):
    result = synthetic_result(n_levels=n_levels)
    expected = [to_rgba(matplotlib.colormaps["viridis"](plots.COLOR_RANGE[0] + (plots.COLOR_RANGE[1]
                                                                                 - plots.COLOR_RANGE[0]) * a))
                for a in result.alpha_levels[:-1]] + [to_rgba("black")]
    for name, fig in envelope_figures(result).items():
        (legend,) = legends(fig)
        level_colors = []
        for handle, text in zip(legend.legend_handles, legend.get_texts()):
            drawn = artists_labelled(fig, text.get_text())
            assert drawn, (name, text.get_text())
            for _, color in drawn:
                np.testing.assert_allclose(color, handle_color(handle), atol=1e-12, err_msg=f"{name} {text}")
            if text.get_text().startswith("alpha = "):
                level_colors.append(handle_color(handle))
        assert len(level_colors) == n_levels
        np.testing.assert_allclose(level_colors, expected, atol=1e-12)
        assert len({tuple(np.round(c, 6)) for c in level_colors}) == n_levels, name


def test_a_top_level_with_width_keeps_its_colour_and_the_nominal_line_is_black():
    result = synthetic_result(n_levels=3, crisp_top=False)
    fig = result.plot_joint_error()
    labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
    assert "alpha = 1 (±0 %)" in labels and "nominal" in labels
    assert artists_labelled(fig, "alpha = 1 (±0 %)")[0][0] == "fill"
    nominal_lines = [line for line in fig.axes[0].get_lines() if line.get_label() == "nominal"]
    np.testing.assert_array_equal(nominal_lines[0].get_ydata(), result.nominal[0] * 1e3)
    assert to_rgba(nominal_lines[0].get_color()) == to_rgba("black")


def test_a_top_level_parted_by_rounding_only_is_the_nominal_line():
    result = synthetic_result(n_levels=3)
    bounds = result.bounds.copy()
    bounds[:, -1, :, 1] += 4.4e-16  # what two batched runs of one plant may differ by
    fig = dataclasses.replace(result, bounds=bounds).plot_joint_error()
    (nominal,) = artists_labelled(fig, "alpha = 1 (nominal)")[:1]
    assert nominal == ("line", to_rgba("black"))


@pytest.mark.parametrize("n_levels", [2, 7])
def test_legends_lie_outside_every_axes_and_nothing_is_cut_off(n_levels):
    result = synthetic_result(n_levels=n_levels, uncertain=PARAMETERS)
    figures = {**envelope_figures(result), "fig6": result.plot_workspace(), "fig7": result.plot_joint_reference()}
    for name, fig in figures.items():
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        found = legends(fig)
        assert len(found) == 1, name
        box = found[0].get_window_extent(renderer)
        for ax in fig.axes:
            axes_box = ax.get_window_extent(renderer)
            overlap_x = min(box.x1, axes_box.x1) - max(box.x0, axes_box.x0)
            overlap_y = min(box.y1, axes_box.y1) - max(box.y0, axes_box.y0)
            assert overlap_x <= 0 or overlap_y <= 0, (name, box, axes_box)
        tight = fig.get_tightbbox(renderer)  # inches
        assert tight.x0 >= -1e-6 and tight.y0 >= -1e-6, name
        assert tight.x1 <= fig.get_figwidth() + 1e-6 and tight.y1 <= fig.get_figheight() + 1e-6, name


def plane_boxes(fig):
    """The plane view's box collections by label."""
    return {c.get_label(): c for c in fig.axes[0].collections if isinstance(c, PolyCollection)}


def test_magnification_is_fixed_stated_and_applied_along_the_path():
    small, large = synthetic_result(scale=0.2), synthetic_result(scale=5.0)
    for result in (small, large):
        fig = result.plot_end_effector()
        assert fig.axes[0].get_title().endswith(f"magnified x {plots.DEFAULT_MAGNIFICATION:g}")
    none = plots.end_effector(large.t, large.xy_reference, large.bound("xp", 0.0)[None], large.bound("yp", 0.0)[None],
                              (0.0,), magnification=None)
    assert none.axes[0].get_title().endswith(f"magnified x {plots.DEFAULT_MAGNIFICATION:g}")
    fig = large.plot_end_effector(magnification=25)
    assert "magnified x 25" in fig.axes[0].get_title()
    xp, yp = large.bound("xp", 0.0), large.bound("yp", 0.0)
    reference = large.xy_reference
    collection = plane_boxes(fig)["alpha = 0 (±5 %)"]
    paths = collection.get_paths()
    assert len(paths) == len(large.t)
    for n in (0, 100, 350, 400, 600):  # moving, at a via point, at rest
        corners = paths[n].vertices[:4]
        expected_x = reference[n, 0] + 25 * (xp[n] - reference[n, 0])
        expected_y = reference[n, 1] + 25 * (yp[n] - reference[n, 1])
        np.testing.assert_allclose(np.sort(np.unique(corners[:, 0])), np.sort(expected_x), rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.sort(np.unique(corners[:, 1])), np.sort(expected_y), rtol=0, atol=1e-15)


@pytest.mark.parametrize("bad", [0, -2.0, float("nan"), float("inf"), "10", True])
def test_a_bad_magnification_is_refused(bad):
    with pytest.raises(ValueError, match="magnification"):
        synthetic_result().plot_end_effector(magnification=bad)


def test_error_sum_figure_draws_the_e_sum_envelope():
    result = synthetic_result(n_levels=3)
    fig = result.plot_error_sum()
    (ax,) = fig.axes
    assert "e_{sum}" in ax.get_ylabel() and "Eq. 24" in ax.get_title()
    fills = {c.get_label(): c for c in ax.collections}
    widest = fills["alpha = 0 (±5 %)"].get_paths()[0].vertices
    bounds = result.bound("e_sum", 0.0) * 1e3
    np.testing.assert_allclose([widest[:, 1].min(), widest[:, 1].max()], [bounds[:, 0].min(), bounds[:, 1].max()],
                               rtol=1e-12)
    (nominal,) = [line for line in ax.get_lines() if line.get_label() == "alpha = 1 (nominal)"]
    np.testing.assert_allclose(nominal.get_ydata(), result.bound("e_sum", 1.0)[:, 0] * 1e3, rtol=1e-12)


def test_time_axes_span_the_whole_move_and_mark_its_end():
    result = synthetic_result()
    figures = {**envelope_figures(result), "fig7": result.plot_joint_reference()}
    for name, fig in figures.items():
        time_axes = fig.axes[1:] if name == "fig9" else fig.axes
        for ax in time_axes:
            assert ax.get_xlim() == (0.0, DURATION), name
            marks = [line for line in ax.get_lines() if list(line.get_xdata()) == [MOTION_END, MOTION_END]]
            assert len(marks) == 1, name
        labels = [text.get_text() for legend in legends(fig) for text in legend.get_texts()]
        assert f"motion ends (t = {MOTION_END:g} s)" in labels, name


def test_workspace_draws_any_path_with_start_end_and_via_points():
    result = synthetic_result()
    fig = result.plot_workspace()
    (ax,) = fig.axes
    assert ax.get_title() == "Workspace reference: via points trajectory"
    lines = {line.get_label(): line for line in ax.get_lines()}
    np.testing.assert_array_equal(lines["reference path of P"].get_xydata(), result.xy_reference)
    np.testing.assert_array_equal(lines["start"].get_xydata()[0], result.xy_reference[0])
    np.testing.assert_array_equal(lines["end"].get_xydata()[0], result.xy_reference[-1])
    np.testing.assert_array_equal(lines["via points"].get_xydata(), VIA_POINTS)
    assert "robot at t = 0" in lines
    notes = [text for text in ax.texts if text.get_text()[:1].isdigit()]
    assert [text.get_text() for text in notes] == [f"{i + 1} (t = {t:g} s)" for i, t in enumerate(VIA_TIMES)]
    np.testing.assert_array_equal([text.xy for text in notes], VIA_POINTS)
    legend_labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert {"start", "end", "via points", "reference path of P", "robot at t = 0"} <= set(legend_labels)


def test_workspace_keeps_its_positional_signature_and_checks_via_times():
    result = synthetic_result()
    fig = plots.workspace(result.xy_reference, result.robot, result.qd[0])
    assert fig.axes[0].get_title() == "Workspace reference path"
    with pytest.raises(ValueError, match="via_times"):
        plots.workspace(result.xy_reference, result.robot, result.qd[0], via_points=VIA_POINTS, via_times=[0, 1])
    circle = plots.workspace(result.xy_reference, result.robot, result.qd[0], kind="circle")
    assert circle.axes[0].get_title() == "Workspace reference: circle trajectory"


def test_plots_draw_into_given_axes():
    result = synthetic_result()
    fig, axes = plt.subplots(1, 3)
    assert result.plot_end_effector(axes=axes) is fig
    fig, axes = plt.subplots(2, 1)
    assert result.plot_joint_error(axes=axes) is fig
    fig, ax = plt.subplots()
    assert result.plot_error_sum(ax=ax) is fig
    without_e_sum = dataclasses.replace(result, outputs=("e1", "e2", "tau1", "xp", "yp"))
    with pytest.raises(KeyError, match="output 'e_sum' not in this result"):
        without_e_sum.plot_error_sum()


def test_the_cli_refuses_a_bad_magnification_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["analyze", "--preset", "paper", "--out", str(out), "--magnification", "-1"]) == 2
    assert "magnification" in capsys.readouterr().err
    assert not out.exists()


def test_the_cli_writes_the_error_sum_figure(tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text("[trajectory]\nduration = 0.1\n[fuzzy]\nalpha_levels = [0, 1]\n[fuzzy.dispersion]\n"
                        "v1 = 5\n[analysis]\ngenerations = 2\n")
    out = tmp_path / "out"
    assert cli.main(["analyze", str(scenario), "--out", str(out), "--no-progress", "--magnification", "25"]) == 0
    for figure in ("fig6_workspace.png", "fig7_joint_reference.png", "fig8_joint_error.png", "fig8b_error_sum.png",
                   "fig9_end_effector.png"):
        assert (out / figure).stat().st_size > 10_000, figure


def test_the_joint_errors_of_one_run_are_drawn_as_given_in_mrad():
    t = np.linspace(0.0, DURATION, 601)
    e = np.column_stack([1e-4 * np.sin(3 * t), -2e-4 * np.cos(5 * t)])
    fig = plots.run_joint_error(t, e, motion_end=MOTION_END)
    (ax,) = fig.axes
    lines = {line.get_label(): line for line in ax.get_lines()}
    for label, column in ((r"$e_1$", 0), (r"$e_2$", 1)):
        np.testing.assert_array_equal(lines[label].get_xdata(), t)
        np.testing.assert_allclose(lines[label].get_ydata() / 1e3, e[:, column], rtol=1e-15, atol=0)
    assert ax.get_xlabel() == "t (s)" and ax.get_ylabel().endswith("(mrad)")
    assert ax.get_xlim() == (0.0, DURATION)
    assert f"motion ends (t = {MOTION_END:g} s)" in lines
    _, given = plt.subplots()
    assert plots.run_joint_error(t, e, ax=given) is given.figure
    with pytest.raises(ValueError, match="e: expected shape"):
        plots.run_joint_error(t, e.T)
