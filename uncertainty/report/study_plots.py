"""The summary figure of a study: the peak envelope width of each output against each swept key.

``summary(dataset)`` takes the dataset of ``uncertainty.study`` (or
``xarray.open_dataset("study.nc")``) and draws one panel per output (rows)
and swept key (columns): the peak over time of upper - lower at the lowest
alpha-level (alpha = 0, the support), one line per combination of the other
keys' values (against the case index when no key is swept).  It computes
nothing but what it draws and returns the figure.

Every axis names its unit: a width in mrad or mm (``uncertainty.report.units.DISPLAY``),
a swept key in its own unit (the coordinate's ``units``, else
``uncertainty.report.units.setting_unit``), "dimensionless" for a key such as
``controller.xi``; a key that is not a quantity (a kind, a seed) and the case index carry none.
"""

import json

import numpy as np

from uncertainty.report.plots import plt
from uncertainty.report.units import DISPLAY, OUTPUT_UNITS, axis_unit, setting_unit

#: Display scale and unit of each output unit.
SCALES = DISPLAY


def peak_widths(dataset, alpha_level=None):
    """Peak over time of upper - lower per case and output, at one alpha-level.

    Parameters
    ----------
    dataset : xarray.Dataset
        With ``bounds`` (case, output, alpha, t, bound).
    alpha_level : float, optional
        Default: the lowest of the dataset (0, the support, when present).

    Returns
    -------
    (xarray.DataArray, float)
        Widths (case, output) and the alpha-level.
    """
    alpha_level = float(dataset.alpha.min()) if alpha_level is None else float(alpha_level)
    bounds = dataset.bounds.sel(alpha=alpha_level)
    width = bounds.sel(bound="upper") - bounds.sel(bound="lower")
    return width.max("t"), alpha_level


def _ordered(values):
    """Distinct values in plotting order: numbers ascending, anything else as first met."""
    distinct = list(dict.fromkeys(values.tolist()))
    if np.issubdtype(values.dtype, np.number) and values.dtype != bool:
        return sorted(distinct)
    return distinct


def key_unit(dataset, key):
    """The unit of a swept key's values: its coordinate's ``units``, else ``setting_unit`` (None: none)."""
    if key == "case":
        return None
    return dataset[key].attrs.get("units") or setting_unit(key)


def output_unit(dataset, output):
    """The unit of an output: its entry of the coordinate ``unit``, else ``OUTPUT_UNITS`` ("" if unknown)."""
    if "unit" in dataset.coords:
        return str(dataset.unit.sel(output=output).values)
    return OUTPUT_UNITS.get(output, "")


def _key_label(dataset, key):
    unit = key_unit(dataset, key)
    label = f"{key} ({axis_unit(unit)})" if unit else key
    also = dataset[key].attrs.get("also_sets") if key in dataset.variables else None
    return f"{label}\n(also sets {also})" if also else label


def summary(dataset, axes=None, alpha_level=None):
    """Peak envelope width of every output against every swept key.

    Parameters
    ----------
    dataset : xarray.Dataset
        A study's dataset (``uncertainty.study``, ``study.nc``).
    axes : 2-D array of matplotlib.axes.Axes, optional
        n_outputs x n_keys axes to draw in; default a new figure.
    alpha_level : float, optional
        Default: the lowest alpha-level.

    Returns
    -------
    matplotlib.figure.Figure
    """
    keys = json.loads(dataset.attrs["swept_keys"]) or ["case"]  # cases that set nothing: by their index
    outputs = [str(name) for name in dataset.output.values]
    widths, alpha_level = peak_widths(dataset, alpha_level)
    if axes is None:
        figure, axes = plt.subplots(len(outputs), len(keys), squeeze=False,
                                    figsize=(4.6 * len(keys) + 1.8, 2.3 * len(outputs) + 0.9),
                                    constrained_layout=True)
    else:
        axes = np.asarray(axes, dtype=object).reshape(len(outputs), len(keys))
        figure = axes[0, 0].figure
    coordinate = {key: np.asarray(dataset[key].values) for key in keys}
    for column, key in enumerate(keys):
        others = [other for other in keys if other != key]
        x_values = _ordered(coordinate[key])
        numeric = np.issubdtype(coordinate[key].dtype, np.number) and coordinate[key].dtype != bool
        groups = list(dict.fromkeys(tuple(coordinate[other][i].item() for other in others)
                                    for i in range(dataset.sizes["case"])))
        colors = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(groups), 1)))
        for row, output in enumerate(outputs):
            ax = axes[row, column]
            unit = output_unit(dataset, output)
            scale, shown_unit = SCALES.get(unit, (1.0, unit))
            for group, color in zip(groups, colors):
                members = [i for i in range(dataset.sizes["case"])
                           if tuple(coordinate[other][i].item() for other in others) == group]
                members.sort(key=lambda i: x_values.index(coordinate[key][i].item()))
                x = [coordinate[key][i].item() if numeric else x_values.index(coordinate[key][i].item())
                     for i in members]
                y = [scale * float(widths.isel(case=i).sel(output=output)) for i in members]
                label = ", ".join(f"{other} = {value}" for other, value in zip(others, group)) or "all cases"
                ax.plot(x, y, marker="o", color=color, label=label)
            if not numeric:
                ax.set_xticks(range(len(x_values)), [str(v) for v in x_values])
            ax.set_ylabel(f"{output} peak width ({axis_unit(shown_unit)})" if shown_unit else output)
            ax.grid(True, alpha=0.3)
            ax.set_ylim(bottom=0)
            if row == len(outputs) - 1:
                ax.set_xlabel(_key_label(dataset, key))
        if others:
            axes[0, column].legend(fontsize="small", loc="lower left", bbox_to_anchor=(0.0, 1.02), ncol=1,
                                   frameon=False)
    figure.suptitle(f"peak width of the alpha = {alpha_level:g} envelope (max over t of upper - lower) of each "
                    f"case")
    return figure
