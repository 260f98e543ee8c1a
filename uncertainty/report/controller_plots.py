"""The comparison figure of a study that sweeps ``controller.kind``: each kind's envelope, side by side.

``comparison(dataset)`` takes the dataset of ``uncertainty.study`` (or
``xarray.open_dataset("study.nc")``) and draws, at the lowest alpha-level
(alpha = 0, the support, when present), the envelope (lower and upper bound
over time) of ``e_sum`` and of ``tau1`` and ``tau2`` when the study has them
(every output when it has none of the three): one row of panels per output,
one colour per controller kind, the legend giving each kind's peak width
(the maximum over t of upper - lower) with its unit.

Cases that differ in another swept key (``controller.omega_r``, a dispersion)
are not mixed in one panel: every combination of the other keys' values is a
column of its own, titled with those values (a key of one value in every
case, such as the study's ``analysis.outputs``, makes no column).  A kind's
own keys (such as ``controller.switching_gain`` of ``sliding_mode``) make no
column either: they name a variant of that kind, drawn as its own line in the
kind's colour with another line style.  It computes nothing but what it draws
and returns the figure.
"""

import json

import numpy as np

from generated.table import KINDS
from uncertainty.model.settings import KIND_KEYS
from uncertainty.report.plots import plt
from uncertainty.report.study_plots import SCALES, output_unit, peak_widths
from uncertainty.report.units import axis_unit

#: The swept key this figure compares.
KIND_KEY = "controller.kind"
#: The outputs compared, in the order of the rows.
OUTPUTS = ("e_sum", "tau1", "tau2")
#: Swept keys that belong to one kind: they name a variant of the kind, not a column.
KIND_OWN_KEYS = {f"controller.{key}": kind for kind, keys in KIND_KEYS.items() for key in keys}
#: One colour per kind (the same in every figure), and the line styles of a kind's variants.
KIND_COLORS = {kind: plt.get_cmap("tab10")(index) for index, kind in enumerate(KINDS)}
VARIANT_STYLES = ("-", "--", ":", "-.")
FILL_OPACITY = 0.18


def sweeps_kind(keys):
    """Whether a study with these swept keys (``Study.keys``, ``study.nc``'s ``swept_keys``) compares kinds.

    Parameters
    ----------
    keys : iterable of str

    Returns
    -------
    bool
    """
    return KIND_KEY in tuple(keys)


def compared_outputs(outputs):
    """The outputs the figure draws: those of ``OUTPUTS`` the study has, else all of them.

    Parameters
    ----------
    outputs : sequence of str

    Returns
    -------
    list of str
    """
    chosen = [name for name in OUTPUTS if name in outputs]
    return chosen or list(outputs)


def _value(dataset, key, case):
    return dataset[key].values[case].item()


def _lines(dataset, keys):
    """{column: [(line label, kind, line style, case)]}: the cases grouped into columns, one line each."""
    # A key of one value in every case (e.g. the study's outputs) splits nothing and names no column.
    varying = [key for key in keys if len({json.dumps(_value(dataset, key, case))
                                           for case in range(dataset.sizes["case"])}) > 1]
    others = [key for key in varying if key != KIND_KEY and key not in KIND_OWN_KEYS]
    own = [key for key in varying if key in KIND_OWN_KEYS]
    columns, variants = {}, {}
    for case in range(dataset.sizes["case"]):
        kind = str(_value(dataset, KIND_KEY, case))
        column = tuple((key, _value(dataset, key, case)) for key in others)
        # Only the keys of the case's own kind describe it (another kind's key holds a default nobody reads).
        variant = tuple((key, _value(dataset, key, case)) for key in own if KIND_OWN_KEYS[key] == kind)
        columns.setdefault(column, []).append((kind, variant, case))
        kind_variants = variants.setdefault(kind, [])
        if variant not in kind_variants:
            kind_variants.append(variant)
    layout = {}
    for column, members in columns.items():
        labels = [kind + "".join(f", {key.split('.', 1)[1]} = {value}" for key, value in variant)
                  for kind, variant, _ in members]
        layout[column] = [
            # Two cases of one column and variant would be one scenario, which a study refuses; kept apart anyway.
            (label if labels.count(label) == 1 else f"{label} (case {case})", kind,
             VARIANT_STYLES[variants[kind].index(variant) % len(VARIANT_STYLES)], case)
            for label, (kind, variant, case) in zip(labels, members)]
    return layout


def _column_title(column):
    return ", ".join(f"{key} = {value}" for key, value in column)


def comparison(dataset, axes=None, alpha_level=None):
    """The envelope of each compared output, one colour per controller kind, peak widths in the legend.

    Parameters
    ----------
    dataset : xarray.Dataset
        A study's dataset (``uncertainty.study``, ``study.nc``) whose swept keys
        include ``controller.kind``.
    axes : 2-D array of matplotlib.axes.Axes, optional
        n_outputs x n_columns axes to draw in (rows: ``compared_outputs``; columns:
        the combinations of the other swept keys, in the order of the cases);
        default a new figure.
    alpha_level : float, optional
        Default: the lowest alpha-level of the dataset.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        When the study does not sweep ``controller.kind``.
    """
    keys = json.loads(dataset.attrs["swept_keys"])
    if not sweeps_kind(keys):
        raise ValueError(f"comparison: the study does not sweep {KIND_KEY} (swept: {', '.join(keys) or 'nothing'})")
    outputs = compared_outputs([str(name) for name in dataset.output.values])
    widths, alpha_level = peak_widths(dataset, alpha_level)
    bounds = dataset.bounds.sel(alpha=alpha_level)
    t = np.asarray(dataset.t.values, dtype=float)
    layout = _lines(dataset, keys)
    if axes is None:
        figure, axes = plt.subplots(len(outputs), len(layout), squeeze=False, sharex=True,
                                    figsize=(7.2 * len(layout) + 0.6, 2.6 * len(outputs) + 1.0),
                                    layout="constrained")
    else:
        axes = np.asarray(axes, dtype=object).reshape(len(outputs), len(layout))
        figure = axes[0, 0].figure
    for column, (combination, lines) in enumerate(layout.items()):
        for row, output in enumerate(outputs):
            ax = axes[row, column]
            unit = output_unit(dataset, output)
            scale, shown_unit = SCALES.get(unit, (1.0, unit))
            for label, kind, style, case in lines:
                lower = scale * np.asarray(bounds.isel(case=case).sel(output=output, bound="lower"), dtype=float)
                upper = scale * np.asarray(bounds.isel(case=case).sel(output=output, bound="upper"), dtype=float)
                color = KIND_COLORS.get(kind, "0.3")
                peak = scale * float(widths.isel(case=case).sel(output=output))
                ax.fill_between(t, lower, upper, facecolor=color, alpha=FILL_OPACITY, lw=0)
                ax.plot(t, lower, color=color, ls=style, lw=1.1)
                ax.plot(t, upper, color=color, ls=style, lw=1.1,
                        label=f"{label}: peak width {peak:.3g} {shown_unit}".rstrip())
            ax.set_xlim(t[0], t[-1])
            ax.grid(True, alpha=0.3)
            ax.set_ylabel(f"{output} ({axis_unit(shown_unit)})" if shown_unit else output)
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize="small")
            if row == 0:
                ax.set_title(_column_title(combination), fontsize="medium")
            if row == len(outputs) - 1:
                ax.set_xlabel("t (s)")
    figure.suptitle(f"Controllers compared: the alpha = {alpha_level:g} envelope (lower to upper bound) of each "
                    f"output\nlegend: each kind's peak width, the largest upper - lower over t", fontsize="medium")
    return figure
