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


def draw_robot(ax, qa, p, label=None):
    """Draw the two chains at active angles ``qa`` (base A_i, elbow B_i, end effector P)."""
    qp, xy = (np.asarray(a).ravel() for a in fivebar.forward_kinematics(qa, p))
    for chain in (0, 1):
        a = np.array([p[INDEX[f"xa_{chain + 1}"]], 0.0])
        b = a + p[INDEX[f"l1_{chain + 1}"]] * np.array([np.cos(qa[chain]), np.sin(qa[chain])])
        ax.plot(*np.column_stack([a, b, xy]), "-o", color="0.45", markersize=4,
                label=label if chain == 0 else None)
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


def end_effector(t, xy_reference, x_bounds, y_bounds, alpha_levels, axes=None, magnification=None):
    """Fig. 9: the end-effector envelope, in the xy-plane and as deviations in time.

    The envelope is millimetres wide about a circle of centimetres, so the left
    panel draws P_ref + M (P - P_ref) with a stated magnification M, and the
    right panel the deviations x_P - x_ref, y_P - y_ref (mm) against time.

    Parameters
    ----------
    t : ndarray (n,)
    xy_reference : ndarray (n, 2)
    x_bounds, y_bounds : ndarray (n_alpha, n, 2)
    alpha_levels : sequence of float
    axes : sequence of two Axes, optional
    magnification : float, optional
        M of the left panel (default: the envelope's widest point drawn at a
        tenth of the path's size).
    """
    if axes is None:
        fig = plt.figure(figsize=(12.0, 5.8), layout="constrained")
        grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.2])
        plane = fig.add_subplot(grid[:, 0])
        x_axis = fig.add_subplot(grid[0, 1])
        axes = (plane, x_axis, fig.add_subplot(grid[1, 1], sharex=x_axis))
    fig = axes[0].figure
    plane, deviations = axes[0], axes[1:]
    reference_x, reference_y = xy_reference[:, 0], xy_reference[:, 1]
    if magnification is None:
        widest = max(np.max(np.abs(x_bounds[..., k] - reference_x[None])) for k in (0, 1))
        widest = max(widest, max(np.max(np.abs(y_bounds[..., k] - reference_y[None])) for k in (0, 1)))
        size = np.ptp(xy_reference, axis=0).max()
        magnification = max(1.0, round(0.1 * size / widest)) if widest > 0 else 1.0
    plane.plot(reference_x, reference_y, "--", color="tab:red", lw=1, label="reference")
    for k in np.argsort(alpha_levels):
        alpha_level = alpha_levels[k]
        color, shade = _alpha_style(alpha_level)
        xl = reference_x + magnification * (x_bounds[k, :, 0] - reference_x)
        xu = reference_x + magnification * (x_bounds[k, :, 1] - reference_x)
        yl = reference_y + magnification * (y_bounds[k, :, 0] - reference_y)
        yu = reference_y + magnification * (y_bounds[k, :, 1] - reference_y)
        label = f"alpha = {alpha_level:g}"
        if np.allclose(x_bounds[k, :, 0], x_bounds[k, :, 1]) and np.allclose(y_bounds[k, :, 0], y_bounds[k, :, 1]):
            plane.plot(xl, yl, color=color, lw=1, label=label + " (nominal)")
        else:
            for i in range(0, len(xl), max(1, len(xl) // 500)):
                plane.add_patch(plt.Rectangle((xl[i], yl[i]), xu[i] - xl[i], yu[i] - yl[i], color=color,
                                              alpha=shade, lw=0))
            plane.plot([], [], "s", color=color, alpha=shade, label=label)
        for deviation, bounds, centre in zip(deviations, (x_bounds, y_bounds), (reference_x, reference_y)):
            lower, upper = (bounds[k, :, 0] - centre) * 1e3, (bounds[k, :, 1] - centre) * 1e3
            if np.allclose(lower, upper):
                deviation.plot(t, lower, color=color, lw=1, label=label + " (nominal)")
            else:
                deviation.fill_between(t, lower, upper, color=color, alpha=shade, lw=0, label=label)
    plane.set_aspect("equal")
    plane.set_xlabel("x (m)")
    plane.set_ylabel("y (m)")
    plane.set_title(f"End effector in the plane (deviation from the reference x {magnification:g})")
    plane.legend(loc="upper right", fontsize="small")
    plane.grid(True, alpha=0.3)
    for deviation, name in zip(deviations, ("x", "y")):
        deviation.set_ylabel(f"${name}_P - {name}_{{ref}}$ (mm)")
        deviation.legend(loc="upper right", fontsize="x-small")
        deviation.grid(True, alpha=0.3)
    deviations[0].set_title("Deviation from the reference path")
    deviations[-1].set_xlabel("t (s)")
    fig.suptitle("Tracking position of the end effector with fuzzy friction")
    return fig
