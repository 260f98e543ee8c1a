"""The figures of a design: the Pareto front of two objectives, or the convergence of one.

Both take the dataset of ``design.nc`` (``uncertainty.designs.outputs.dataset``
or ``xarray.open_dataset``), compute nothing but what they draw, and return
the figure.  Objectives are drawn in the unit of their output as the
analysis' figures show it (mrad, mm, N m; ``uncertainty.report.units.DISPLAY``).
"""

import json

import numpy as np

from uncertainty.report.plots import plt
from uncertainty.report.units import DISPLAY, OUTPUT_UNITS


def _scaled(dataset, name):
    """(values in display units, axis label) of an objective."""
    criterion = json.loads(dataset.attrs["objectives"])[name]
    outputs = criterion["output"] if isinstance(criterion["output"], list) else [criterion["output"]]
    unit = OUTPUT_UNITS[outputs[0]]
    scale, unit = DISPLAY.get(unit, (1.0, unit))
    values = dataset["objectives"].sel(objective=name).values * scale
    label = f"{name}: {criterion['statistic']} of {' and '.join(outputs)} at alpha = {criterion['alpha']:g} ({unit})"
    return values, label


def _masks(dataset):
    feasible = dataset["feasible"].values.astype(bool)
    valid = dataset["valid"].values.astype(bool)
    base = dataset["origin"].values == "base"
    return feasible, valid, base


def pareto(dataset, objectives=None, ax=None):
    """The evaluated designs in the plane of two objectives, the front joined, the base and the best marked.

    Parameters
    ----------
    dataset : xarray.Dataset
        ``design.nc``.
    objectives : (str, str), optional
        Default: the first two.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    names = list(objectives or dataset["objective"].values[:2])
    x, x_label = _scaled(dataset, names[0])
    y, y_label = _scaled(dataset, names[1])
    feasible, valid, base = _masks(dataset)
    front = dataset["pareto_rank"].values == 0
    figure, ax = (plt.subplots(figsize=(7.0, 5.2)) if ax is None else (ax.figure, ax))
    ax.scatter(x[feasible & ~front], y[feasible & ~front], s=18, color="0.6", label="feasible designs")
    infeasible = valid & ~feasible
    if infeasible.any():
        ax.scatter(x[infeasible], y[infeasible], s=22, marker="x", color="tab:red",
                   label="beyond a constraint")
    order = np.argsort(x[front])
    ax.plot(x[front][order], y[front][order], "-o", color="tab:blue", ms=5, label="Pareto front")
    if base.any() and valid[base].all():
        ax.scatter(x[base], y[base], s=90, marker="s", facecolor="none", edgecolor="k", label="base design")
    best = int(dataset["best_design"])
    if best >= 0:
        ax.scatter([x[best]], [y[best]], s=160, marker="*", color="tab:orange", zorder=5, label="chosen design")
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    refused = int((~valid).sum())
    ax.set_title(f"{len(x)} designs ({refused} out of reach or refused)" if refused else f"{len(x)} designs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    figure.tight_layout()
    return figure


def convergence(dataset, ax=None):
    """One objective over the evaluations: each design's value, the best so far, the base's.

    Parameters
    ----------
    dataset : xarray.Dataset
        ``design.nc`` with one objective.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    name = str(dataset["objective"].values[0])
    values, label = _scaled(dataset, name)
    feasible, valid, base = _masks(dataset)
    optimiser = ~base
    figure, ax = (plt.subplots(figsize=(7.0, 4.4)) if ax is None else (ax.figure, ax))
    number = np.arange(1, optimiser.sum() + 1)
    shown = np.where(feasible[optimiser], values[optimiser], np.nan)
    ax.plot(number, shown, "o", color="0.5", ms=4, label="evaluated design")
    running = np.fmin.accumulate(np.where(np.isnan(shown), np.inf, shown))
    ax.step(number, np.where(np.isinf(running), np.nan, running), where="post", color="tab:blue",
            label="best so far")
    if base.any() and feasible[base].all():
        ax.axhline(values[base][0], color="k", ls="--", lw=1, label="base design")
    ax.set_xlabel("evaluation")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    figure.tight_layout()
    return figure
