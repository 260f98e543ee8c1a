"""The comparison figure of a study over controller kinds, drawn from a synthetic study dataset.

The bounds are chosen so that every peak width is known beforehand: the
lower bound is 0 and the upper one ``peak * sin(pi t)`` on t = 0 ... 1 s,
whose maximum, ``peak``, lies on the grid at t = 0.5 s.  The legend must
print those widths (e_sum in mrad, the torques in N m), each kind must keep
one colour, and cases of another swept key must not share a panel.
"""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from uncertainty.report import controller_plots  # noqa: E402

T = np.linspace(0.0, 1.0, 101)
OUTPUT_UNITS = {"e_sum": "rad", "tau1": "N m", "tau2": "N m", "xp": "m"}


def synthetic_study(coordinates, peaks, outputs=("e_sum", "tau1", "tau2"), alpha_levels=(0.0, 1.0)):
    """A study dataset whose case i has, at alpha = 0, the envelope [0, peaks[i][output] * sin(pi t)].

    ``coordinates`` maps each swept key to its values along ``case``; at alpha = 1 the envelope is a line.
    """
    n_cases = len(peaks)
    bounds = np.zeros((n_cases, len(outputs), len(alpha_levels), T.size, 2))
    for case, case_peaks in enumerate(peaks):
        for index, output in enumerate(outputs):
            bounds[case, index, 0, :, 1] = case_peaks[output] * np.sin(np.pi * T)
    coords = {"case": np.arange(n_cases), "output": list(outputs), "alpha": list(alpha_levels), "t": T,
              "bound": ["lower", "upper"], "unit": ("output", [OUTPUT_UNITS[name] for name in outputs])}
    coords.update({key: ("case", np.asarray(values)) for key, values in coordinates.items()})
    return xr.Dataset({"bounds": (("case", "output", "alpha", "t", "bound"), bounds)}, coords=coords,
                      attrs={"swept_keys": json.dumps(list(coordinates))})


def legend_texts(ax):
    return [text.get_text() for text in ax.get_legend().get_texts()]


def legend_colors(ax):
    return [to_rgba(handle.get_color()) for handle in ax.get_legend().legend_handles]


KINDS = ["computed_torque", "pid", "passivity", "sliding_mode"]
PEAKS = [{"e_sum": 0.5e-3, "tau1": 1.25, "tau2": 2.0}, {"e_sum": 4e-3, "tau1": 10.0, "tau2": 20.0},
         {"e_sum": 1.5e-3, "tau1": 3.0, "tau2": 4.0}, {"e_sum": 0.75e-3, "tau1": 7.5, "tau2": 1.0}]


def test_one_panel_per_output_one_legend_entry_per_kind_with_its_peak_width():
    figure = controller_plots.comparison(synthetic_study({"controller.kind": KINDS}, PEAKS))
    axes = figure.axes
    assert len(axes) == 3
    assert [ax.get_ylabel() for ax in axes] == ["e_sum (mrad)", "tau1 (N m)", "tau2 (N m)"]
    assert axes[-1].get_xlabel() == "t (s)"
    widths = {"e_sum": ["0.5 mrad", "4 mrad", "1.5 mrad", "0.75 mrad"], "tau1": ["1.25 N m", "10 N m", "3 N m",
                                                                              "7.5 N m"],
              "tau2": ["2 N m", "20 N m", "4 N m", "1 N m"]}
    for ax, output in zip(axes, ("e_sum", "tau1", "tau2")):
        assert legend_texts(ax) == [f"{kind}: peak width {width}" for kind, width in zip(KINDS, widths[output])]
        # The drawn envelope is the dataset's, in the axis' unit: its top is the peak.
        scale = 1e3 if output == "e_sum" else 1.0
        for line, peaks in zip(ax.get_lines()[1::2], PEAKS):
            np.testing.assert_allclose(line.get_ydata(), scale * peaks[output] * np.sin(np.pi * T), rtol=1e-12)
    plt.close(figure)


def test_every_kind_keeps_one_colour_and_the_kinds_differ():
    figure = controller_plots.comparison(synthetic_study({"controller.kind": KINDS}, PEAKS))
    colors = [legend_colors(ax) for ax in figure.axes]
    assert colors[0] == colors[1] == colors[2]
    assert len(set(colors[0])) == len(KINDS)
    assert colors[0] == [to_rgba(controller_plots.KIND_COLORS[kind]) for kind in KINDS]
    # The band between the bounds is filled in the kind's colour.
    fills = figure.axes[0].collections
    assert [to_rgba(fill.get_facecolor()[0], 1.0) for fill in fills] == colors[0]
    plt.close(figure)


def test_cases_of_another_swept_key_are_columns_and_a_kind_s_own_key_is_a_variant_line():
    coordinates = {"controller.kind": ["pid", "sliding_mode", "sliding_mode"] * 2,
                   "controller.omega_r": [40, 40, 40, 70, 70, 70],
                   "controller.switching_gain": [10.0, 10.0, 20.0] * 2}
    peaks = [{"e_sum": (i + 1) * 1e-3, "tau1": float(i + 1), "tau2": 1.0} for i in range(6)]
    figure = controller_plots.comparison(synthetic_study(coordinates, peaks))
    axes = np.array(figure.axes).reshape(3, 2)
    assert [ax.get_title() for ax in axes[0]] == ["controller.omega_r = 40", "controller.omega_r = 70"]
    assert legend_texts(axes[0, 1]) == ["pid: peak width 4 mrad",  # pid has no switching gain: none named
                                        "sliding_mode, switching_gain = 10.0: peak width 5 mrad",
                                        "sliding_mode, switching_gain = 20.0: peak width 6 mrad"]
    styles = [line.get_linestyle() for line in axes[1, 0].get_legend().legend_handles]
    colors = legend_colors(axes[1, 0])
    assert colors[1] == colors[2] != colors[0] and styles[1] != styles[2]
    plt.close(figure)


def test_without_torques_only_e_sum_is_drawn_and_without_e_sum_every_output():
    only_e_sum = synthetic_study({"controller.kind": KINDS[:2]}, PEAKS[:2], outputs=("e_sum",))
    figure = controller_plots.comparison(only_e_sum)
    assert [ax.get_ylabel() for ax in figure.axes] == ["e_sum (mrad)"]
    plt.close(figure)
    positions = synthetic_study({"controller.kind": KINDS[:2]}, [{"xp": 1e-3}, {"xp": 2e-3}], outputs=("xp",))
    figure = controller_plots.comparison(positions)
    assert legend_texts(figure.axes[0]) == ["computed_torque: peak width 1 mm", "pid: peak width 2 mm"]
    plt.close(figure)


def test_legends_lie_outside_the_panels_and_inside_the_figure():
    coordinates = {"controller.kind": KINDS * 2, "fuzzy.dispersion.v1": [2] * 4 + [5] * 4}
    figure = controller_plots.comparison(synthetic_study(coordinates, PEAKS * 2))
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    panels = [ax.get_window_extent(renderer) for ax in figure.axes]
    for ax in figure.axes:
        box = ax.get_legend().get_window_extent(renderer)
        for panel in panels:
            overlap = min(box.x1, panel.x1) - max(box.x0, panel.x0), min(box.y1, panel.y1) - max(box.y0, panel.y0)
            assert overlap[0] <= 0 or overlap[1] <= 0
    tight = figure.get_tightbbox(renderer)
    assert tight.x0 >= -1e-6 and tight.x1 <= figure.get_figwidth() + 1e-6
    plt.close(figure)


def test_a_study_that_does_not_sweep_the_kind_is_refused():
    dataset = synthetic_study({"controller.omega_r": [40, 70]}, PEAKS[:2])
    with pytest.raises(ValueError, match="does not sweep controller.kind"):
        controller_plots.comparison(dataset)
    assert controller_plots.sweeps_kind(["controller.omega_r", "controller.kind"])
    assert not controller_plots.sweeps_kind(["controller.omega_r"])


def test_a_key_of_one_value_in_every_case_makes_no_column():
    outputs = json.dumps(["e_sum", "tau1", "tau2"])
    coordinates = {"controller.kind": KINDS, "analysis.outputs": [outputs] * 4, "controller.omega_r": [70] * 4}
    figure = controller_plots.comparison(synthetic_study(coordinates, PEAKS))
    assert len(figure.axes) == 3 and figure.axes[0].get_title() == ""
    assert len(legend_texts(figure.axes[0])) == 4
    plt.close(figure)
