"""Figure of each fuzzy parameter's share of the envelope width over time (``uncertainty.search.contributions``).

Like every figure of ``uncertainty.report.plots``, the function takes ``axes=None``
and returns the figure; it draws what it is given and computes nothing else.
"""

import numpy as np

from uncertainty.report import plots

#: Parameters drawn by name; the others are summed into one grey band.
DEFAULT_TOP = 8
OTHERS_COLOR = "0.75"


def _ranked(shares, top):
    """Indices of the ``top`` parameters of largest mean share over time (the largest over outputs)."""
    means = np.max([np.mean(array, axis=0) for array in shares.values()], axis=0)
    return [int(i) for i in np.argsort(-means, kind="stable")[:top]]


def contribution_shares(t, shares, uncertain, alpha_level, axes=None, top=DEFAULT_TOP, motion_end=None):
    """Stacked shares of the envelope width over time, one panel per output.

    Parameters
    ----------
    t : ndarray (n_instants,)
    shares : dict
        Output name -> (n_instants, n_uncertain) shares (rows summing to 1 where
        the width is positive, 0 where it is 0), e.g. ``FuzzyResult.contributions``.
    uncertain : sequence of str
        Names of the parameters (columns of the shares).
    alpha_level : float
        The level the shares belong to (for the title).
    axes : sequence of matplotlib.axes.Axes, optional
        One per output; default: a new figure with one row per output.
    top : int
        Parameters drawn by name, those of largest mean share first; the
        others are summed as "others" (grey).
    motion_end : float, optional
        Time the reference comes to rest, marked when given.

    Returns
    -------
    matplotlib.figure.Figure
    """
    names = list(shares)
    if not names:
        raise ValueError("shares: no output to draw")
    if axes is None:
        figure, axes = plots.plt.subplots(len(names), 1, sharex=True, figsize=(8.0, 1.9 * len(names) + 1.2),
                                          squeeze=False)
        axes = axes[:, 0]
    else:
        axes = list(axes)
        if len(axes) != len(names):
            raise ValueError(f"axes: {len(axes)} given for {len(names)} outputs")
        figure = axes[0].figure
    chosen = _ranked(shares, top)
    rest = [i for i in range(len(uncertain)) if i not in chosen]
    colors = plots.plt.get_cmap("tab10" if len(chosen) <= 10 else "tab20")(np.arange(len(chosen)))
    labels = [uncertain[i] for i in chosen] + (["others"] if rest else [])
    for ax, name in zip(axes, names):
        array = np.asarray(shares[name])
        layers = [array[:, i] for i in chosen] + ([array[:, rest].sum(axis=1)] if rest else [])
        ax.stackplot(t, np.vstack(layers), colors=list(colors) + ([OTHERS_COLOR] if rest else []), labels=labels,
                     linewidth=0)
        ax.set_ylim(0.0, 1.0)
        ax.set_xlim(t[0], t[-1])
        ax.set_ylabel(f"{name}\nshare")
        if motion_end is not None:
            ax.axvline(motion_end, color="0.3", linestyle=":", linewidth=1)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"share of the envelope width per fuzzy parameter, alpha = {alpha_level:g}\n"
                      f"(first order, at the bounds' arguments)", fontsize="medium")
    handles, legend_labels = axes[0].get_legend_handles_labels()
    axes[0].legend(handles, legend_labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
                   title="parameter")
    figure.tight_layout()
    return figure
