"""Figures of the paper (Figs. 6-9).  Each takes ``ax=None`` and returns the figure.

No function here computes anything but what it draws, and none calls
``plt.show()``.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from generated import fivebar  # noqa: E402
from uncertainty.parameters import INDEX  # noqa: E402

ALPHA_STYLES = {0.0: ("tab:blue", 0.25), 0.5: ("tab:orange", 0.45), 1.0: ("black", 1.0)}


def _axes(ax, figsize=(6.4, 4.8)):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
        return fig, ax
    return ax.figure, ax


def draw_robot(ax, qa, p, **style):
    """Draw the two chains at active angles ``qa`` (base A_i, elbow B_i, end effector P)."""
    qp, xy = (np.asarray(a).ravel() for a in fivebar.forward_kinematics(qa, p))
    for chain in (0, 1):
        a = np.array([p[INDEX[f"xa_{chain + 1}"]], 0.0])
        b = a + p[INDEX[f"l1_{chain + 1}"]] * np.array([np.cos(qa[chain]), np.sin(qa[chain])])
        ax.plot(*np.column_stack([a, b, xy]), "-o", color="0.45", markersize=4, **style)
    return xy


def workspace(xy_reference, p, qa_start, ax=None):
    """Fig. 6: the reference path of P in the plane, with the robot at t = 0.

    Parameters
    ----------
    xy_reference : ndarray (n, 2)
        Reference path (m).
    p : ndarray
        Parameters (geometry) used to draw the robot.
    qa_start : ndarray (2,)
        Active angles at t = 0.
    ax : matplotlib.axes.Axes, optional
    """
    fig, ax = _axes(ax)
    draw_robot(ax, qa_start, p, label="robot at t = 0")
    ax.plot(xy_reference[:, 0], xy_reference[:, 1], color="tab:red", lw=2, label="reference path of P")
    ax.plot(*xy_reference[0], "s", color="tab:red", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Workspace reference: circular trajectory")
    ax.legend(loc="upper right", fontsize="small")
    ax.grid(True, alpha=0.3)
    return fig


def joint_reference(t, qd, ax=None):
    """Fig. 7: the joint references theta_a1^d(t), theta_a2^d(t) (rad)."""
    fig, ax = _axes(ax)
    ax.plot(t, qd[:, 0], label=r"$\theta_{a1}^d$")
    ax.plot(t, qd[:, 1], label=r"$\theta_{a2}^d$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("joint reference (rad)")
    ax.set_title("Joint reference of the active joints")
    ax.legend()
    ax.grid(True, alpha=0.3)
    return fig


def _alpha_style(alpha_level):
    return ALPHA_STYLES.get(round(alpha_level, 6), ("tab:green", 0.35))


def joint_error(t, envelopes, alpha_levels, axes=None):
    """Fig. 8: joint errors with their fuzzy envelopes at every alpha-level.

    Parameters
    ----------
    t : ndarray (n,)
    envelopes : dict
        ``{"e1": bounds, "e2": bounds}``, bounds of shape (n_alpha, n, 2) (lower, upper), in rad.
    alpha_levels : sequence of float
    axes : sequence of two Axes, optional
    """
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.4), sharex=True, layout="constrained")
    else:
        fig = axes[0].figure
    for ax, name, label in zip(axes, ("e1", "e2"), (r"$e_1$", r"$e_2$")):
        bounds = envelopes[name]
        for k in np.argsort(alpha_levels):
            alpha_level = alpha_levels[k]
            color, shade = _alpha_style(alpha_level)
            lower, upper = bounds[k, :, 0] * 1e3, bounds[k, :, 1] * 1e3
            if np.allclose(lower, upper):
                ax.plot(t, lower, color=color, lw=1, label=f"alpha = {alpha_level:g} (nominal)")
            else:
                ax.fill_between(t, lower, upper, color=color, alpha=shade, lw=0,
                                label=f"alpha = {alpha_level:g}")
        ax.set_ylabel(f"{label} (mrad)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("Joint tracking error with fuzzy friction")
    return fig


def end_effector(xy_reference, x_bounds, y_bounds, alpha_levels, ax=None):
    """Fig. 9: the end-effector envelope in the xy-plane.

    The envelope at each alpha-level is drawn as the rectangles
    [x_lower, x_upper] x [y_lower, y_upper] at every instant, filled.

    Parameters
    ----------
    xy_reference : ndarray (n, 2)
    x_bounds, y_bounds : ndarray (n_alpha, n, 2)
    alpha_levels : sequence of float
    """
    fig, ax = _axes(ax, figsize=(6.4, 6.0))
    ax.plot(xy_reference[:, 0], xy_reference[:, 1], "--", color="tab:red", lw=1, label="reference")
    for k in np.argsort(alpha_levels):
        alpha_level = alpha_levels[k]
        color, shade = _alpha_style(alpha_level)
        xl, xu = x_bounds[k, :, 0], x_bounds[k, :, 1]
        yl, yu = y_bounds[k, :, 0], y_bounds[k, :, 1]
        if np.allclose(xl, xu) and np.allclose(yl, yu):
            ax.plot(xl, yl, color=color, lw=1, label=f"alpha = {alpha_level:g} (nominal)")
            continue
        for i in range(0, len(xl), max(1, len(xl) // 400)):
            ax.add_patch(plt.Rectangle((xl[i], yl[i]), xu[i] - xl[i], yu[i] - yl[i], color=color,
                                       alpha=shade, lw=0))
        ax.plot([], [], "s", color=color, alpha=shade, label=f"alpha = {alpha_level:g}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("End-effector position with fuzzy friction")
    ax.legend(loc="upper right", fontsize="small")
    ax.grid(True, alpha=0.3)
    return fig


def inset_zoom(fig, ax, xy, width=0.004):
    """Zoom of ``ax`` around point ``xy`` (a square of side ``width`` m) as an inset."""
    inset = ax.inset_axes([0.03, 0.03, 0.36, 0.36])
    for artist in ax.get_children():
        if isinstance(artist, plt.Rectangle) and artist is not ax.patch:
            inset.add_patch(plt.Rectangle(artist.get_xy(), artist.get_width(), artist.get_height(),
                                          color=artist.get_facecolor(), lw=0))
    for line in ax.get_lines():
        inset.plot(*line.get_data(), line.get_linestyle(), color=line.get_color(), lw=line.get_linewidth())
    inset.set_xlim(xy[0] - width / 2, xy[0] + width / 2)
    inset.set_ylim(xy[1] - width / 2, xy[1] + width / 2)
    inset.set_xticks([])
    inset.set_yticks([])
    ax.indicate_inset_zoom(inset, edgecolor="0.3")
    return inset
