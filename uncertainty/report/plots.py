"""Figures of the paper (Figs. 6-9) and of the sum of joint errors (Eq. 24).

Each function takes ``ax=None`` (or ``axes=None``) and returns the figure; no
function here computes anything but what it draws, and none calls
``plt.show()``.

Every figure of an envelope says what was fuzzy: its title names the
uncertain parameters (``uncertain=``) with their dispersion or shape when the
scenario's ``fuzzy`` settings give them (``fuzzy=``).  The alpha-levels are
drawn as nested, opaque bands, widest (alpha = 0) first, each in the colour of
one colour map sampled at its level (:func:`level_colors`), so the legend
shows exactly the drawn colours; the top level, when it is a single line (a
triangular number's peak), is the nominal line in black.  Legends sit outside
the axes.
"""

import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from generated import fivebar  # noqa: E402
from uncertainty.model.parameters import INDEX  # noqa: E402
from uncertainty.report.magnification import DEFAULT_MAGNIFICATION, check_magnification  # noqa: E402

#: Colour map of the alpha-levels, and the part of it that alpha = 0 ... 1 spans
#: (its darkest end is left out, too heavy for a wide band, and its palest, too pale on white).
DEFAULT_COLORMAP = "viridis"
COLOR_RANGE = (0.2, 0.95)
NOMINAL_COLOR = "black"
REFERENCE_COLOR = "tab:red"
#: Longest parameter list written out in a title, in characters; longer lists are abbreviated.
TITLE_LIST_WIDTH = 64
#: Characters per line of a legend title.
LEGEND_TITLE_WIDTH = 26
SHAPE_NAMES = {"triangular": "triangular", "trapezoidal": "trapezoidal", "points": "piecewise linear"}


# ---------------------------------------------------------------- what was fuzzy


def _shape_name(description):
    """Name of a fuzzy number's shape from its entry in ``fuzzy.parameters`` (None if unknown)."""
    if isinstance(description, str):
        return SHAPE_NAMES.get(description, description)
    if isinstance(description, dict):
        for key in ("shape", "kind"):
            if isinstance(description.get(key), str):
                return SHAPE_NAMES.get(description[key], description[key])
        for key, name in SHAPE_NAMES.items():
            if key in description:
                return name
    return None


def _tags(uncertain, fuzzy):
    """{name: '±5 %' or 'triangular' or None} for each uncertain parameter."""
    fuzzy = fuzzy or {}
    dispersion = fuzzy.get("dispersion") or {}
    shapes = fuzzy.get("parameters") or {}
    tags = {}
    for name in uncertain:
        if name in dispersion:
            tags[name] = f"±{float(dispersion[name]):g} %"
        elif name in shapes:
            tags[name] = _shape_name(shapes[name])
        else:
            tags[name] = None
    return tags


def _common_dispersion(uncertain, fuzzy):
    """The one dispersion (percent) all uncertain parameters share, or None."""
    dispersion = (fuzzy or {}).get("dispersion") or {}
    values = {float(dispersion[name]) for name in uncertain if name in dispersion}
    if len(values) == 1 and all(name in dispersion for name in uncertain):
        return values.pop()
    return None


def fuzzy_description(uncertain, fuzzy=None, width=TITLE_LIST_WIDTH):
    """What was fuzzy, in one short line: ``"fuzzy: v1, v2, d1, d2 (±5 %)"``.

    Parameters
    ----------
    uncertain : sequence of str
        Names of the uncertain parameters (``FuzzyResult.uncertain``).
    fuzzy : dict, optional
        The scenario's ``fuzzy`` settings (``FuzzyResult.settings["fuzzy"]``):
        ``dispersion`` (name -> percent) and, where given, ``parameters``
        (name -> shape); used to state each parameter's dispersion or shape.
    width : int
        Longest list written out; a longer one is abbreviated to
        ``"22 fuzzy parameters: l1_1, l1_2, ... (±5 %; see meta.json)"``.

    Returns
    -------
    str
        Empty when nothing is uncertain.
    """
    uncertain = tuple(uncertain)
    if not uncertain:
        return ""
    tags = _tags(uncertain, fuzzy)
    groups = {}
    for name in uncertain:
        groups.setdefault(tags[name], []).append(name)
    full = "; ".join(", ".join(names) + (f" ({tag})" if tag else "") for tag, names in groups.items())
    if len(full) <= width:
        return f"fuzzy: {full}"
    common = next(iter(groups)) if len(groups) == 1 else None
    suffix = f" ({common}; see meta.json)" if common else " (see meta.json)"
    head = f"{len(uncertain)} fuzzy parameters: "
    shown = []
    for name in uncertain:
        if shown and len(head + ", ".join(shown + [name]) + ", ..." + suffix) > width:
            break
        shown.append(name)
    listed = ", ".join(shown) + (", ..." if len(shown) < len(uncertain) else "")
    return head + listed + suffix


def _legend_title(uncertain):
    if not uncertain:
        return "alpha-levels"
    names = ", ".join(uncertain)
    if len(names) > 2 * LEGEND_TITLE_WIDTH:
        names = f"{len(uncertain)} fuzzy parameters"
    return "\n".join(["alpha-cuts of"] + textwrap.wrap(names, LEGEND_TITLE_WIDTH))


def _title(what, uncertain, fuzzy):
    """``what`` and what was fuzzy, on one line if it fits, else on two."""
    description = fuzzy_description(uncertain, fuzzy)
    if not description:
        return what
    joined = f"{what}, {description}"
    return joined if len(joined) <= TITLE_LIST_WIDTH + 8 else f"{what}\n{description}"


def level_colors(alpha_levels, cmap=DEFAULT_COLORMAP):
    """One colour per alpha-level, sampled from one colour map at the level's value.

    The same level gets the same colour in every figure and every run; alpha = 0
    ... 1 spans ``COLOR_RANGE`` of the map.

    Parameters
    ----------
    alpha_levels : sequence of float
    cmap : str or matplotlib.colors.Colormap

    Returns
    -------
    list of tuple
        RGBA colours, in the order of ``alpha_levels``.
    """
    colormap = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    low, high = COLOR_RANGE
    return [tuple(float(c) for c in colormap(low + (high - low) * float(level))) for level in alpha_levels]


# ---------------------------------------------------------------- drawing helpers


def _axes(ax, figsize=(6.4, 4.8)):
    if ax is None:
        fig, ax = plt.subplots(figsize=figsize, layout="constrained")
        return fig, ax
    return ax.figure, ax


def _legend_outside(ax, **kwargs):
    """A legend to the right of ``ax``, outside its data area."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize="small",
                     title_fontsize="small", **kwargs)


def _level_label(alpha_level, common_dispersion):
    label = f"alpha = {alpha_level:.3g}"
    if common_dispersion is not None:
        label += f" (±{common_dispersion * (1 - alpha_level):.3g} %)"
    return label


#: A level whose bounds differ by less than this, relative to the largest bound of the
#: figure, is crisp (drawn as a line): rounding, not width, parts them.
CRISP_TOLERANCE = 1e-9


def _is_line(bounds, scale):
    """True when every lower bound equals its upper bound to ``CRISP_TOLERANCE * scale``."""
    return all(np.allclose(b[..., 0], b[..., 1], rtol=0.0, atol=CRISP_TOLERANCE * scale) for b in bounds)


def _level_styles(alpha_levels, level_bounds, cmap, common_dispersion):
    """Per level, widest first: (index, colour, label, drawn as a line).

    ``level_bounds(k)`` gives the bounds of level k drawn in the figure; the
    top level is the black nominal line when it is crisp.
    """
    colors = level_colors(alpha_levels, cmap)
    order = [int(k) for k in np.argsort(alpha_levels)]
    scale = max(float(np.max(np.abs(b))) for k in order for b in level_bounds(k))
    styles = []
    for rank, k in enumerate(order):
        line = _is_line(level_bounds(k), scale)
        label = _level_label(alpha_levels[k], common_dispersion)
        color = colors[k]
        if line and rank == len(order) - 1:
            color, label = NOMINAL_COLOR, f"alpha = {alpha_levels[k]:.3g} (nominal)"
        styles.append((k, color, label, line))
    return styles


def _mark_motion_end(ax, motion_end, t):
    if motion_end is not None and t[0] < motion_end < t[-1]:
        ax.axvline(motion_end, color="0.35", ls=":", lw=1.2, label=f"motion ends (t = {motion_end:g} s)")


def _time_axis(ax, t):
    ax.set_xlim(t[0], t[-1])
    ax.grid(True, alpha=0.3)


def _bands(ax, t, bounds, styles, scale, nominal=None, nominal_label=True):
    """Nested bands of ``bounds`` (n_alpha, n, 2), widest first, times ``scale``."""
    for zorder, (k, color, label, line) in enumerate(styles, start=2):
        lower, upper = bounds[k, :, 0] * scale, bounds[k, :, 1] * scale
        if line:
            ax.plot(t, lower, color=color, lw=1.2, label=label, zorder=zorder)
        else:
            ax.fill_between(t, lower, upper, facecolor=color, edgecolor=color, lw=0.3, label=label, zorder=zorder)
    if nominal is not None and not styles[-1][3]:
        ax.plot(t, nominal * scale, color=NOMINAL_COLOR, lw=1.2, label="nominal" if nominal_label else None,
                zorder=len(styles) + 2)


# ---------------------------------------------------------------- figures


def draw_robot(ax, qa, p, label=None):
    """Draw the two chains at active angles ``qa`` (base A_i, elbow B_i, end effector P)."""
    qp, xy = (np.asarray(a).ravel() for a in fivebar.forward_kinematics(qa, p))
    for chain in (0, 1):
        a = np.array([p[INDEX[f"xa_{chain + 1}"]], 0.0])
        b = a + p[INDEX[f"l1_{chain + 1}"]] * np.array([np.cos(qa[chain]), np.sin(qa[chain])])
        ax.plot(*np.column_stack([a, b, xy]), "-o", color="0.45", markersize=4,
                label=label if chain == 0 else None)
    return xy


#: Length of the direction arrow of Fig. 6, in points: a little more than its head (6.4
#: points), so that the arrow is its head on the path, fixed on the page whatever the
#: path's length (a length in data units can be shorter than the head and the arrow's
#: shrink margins, which then turn the head backwards).
ARROW_POINTS = 8.0


def _direction_arrow(ax, xy):
    """An arrow along the path where it has covered about a sixth of its length, pointing along it.

    Its tip lies on the path; its tail is ``ARROW_POINTS`` back along the
    path's direction there (the axes have equal aspect, so the direction on
    the page is the direction in the plane).
    """
    steps = np.hypot(*np.diff(xy, axis=0).T)
    total = steps.sum()
    if total <= 0:
        return
    covered = np.concatenate([[0.0], np.cumsum(steps)])
    i = int(np.searchsorted(covered, total / 6))
    j = int(np.searchsorted(covered, covered[i] + 0.02 * total))
    i, j = min(i, len(xy) - 2), min(max(j, i + 1), len(xy) - 1)
    direction = xy[j] - xy[i]
    if not np.hypot(*direction) > 0:
        return
    tail = -ARROW_POINTS * direction / np.hypot(*direction)
    ax.annotate("", xy=xy[j], xytext=(float(tail[0]), float(tail[1])), textcoords="offset points",
                arrowprops={"arrowstyle": "-|>", "color": REFERENCE_COLOR, "lw": 1.5, "mutation_scale": 16,
                            "shrinkA": 0.0, "shrinkB": 0.0})


def workspace(xy_reference, p, qa_start, ax=None, kind=None, via_points=None, via_times=None):
    """Fig. 6: the reference path of P in the plane, with the robot at t = 0.

    Parameters
    ----------
    xy_reference : ndarray (n, 2)
        Reference path (m), of any shape.
    p : ndarray
        Parameters (geometry) used to draw the robot.
    qa_start : ndarray (2,)
        Active angles at t = 0.
    ax : matplotlib.axes.Axes, optional
    kind : str, optional
        The trajectory's kind (``Trajectory.describe()["kind"]``), named in the title.
    via_points : array_like (m, 2), optional
        Points the path passes through (m), marked and numbered.
    via_times : sequence of float, optional
        Their times (s), written beside their numbers.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _axes(ax, figsize=(7.8, 4.0))
    xy_reference = np.asarray(xy_reference, dtype=float)
    draw_robot(ax, qa_start, p, label="robot at t = 0")
    ax.plot(xy_reference[:, 0], xy_reference[:, 1], color=REFERENCE_COLOR, lw=2, label="reference path of P")
    _direction_arrow(ax, xy_reference)
    ax.plot(*xy_reference[0], "s", color=REFERENCE_COLOR, markersize=9, markerfacecolor="white", markeredgewidth=2,
            label="start", zorder=4)
    ax.plot(*xy_reference[-1], "x", color="black", markersize=9, markeredgewidth=2, label="end", zorder=5)
    if via_points is not None:
        via_points = np.asarray(via_points, dtype=float).reshape(-1, 2)
        if via_times is not None and len(via_times) != len(via_points):
            raise ValueError(f"via_times: {len(via_times)} times for {len(via_points)} via points")
        ax.plot(via_points[:, 0], via_points[:, 1], "D", color="tab:purple", markersize=6, linestyle="none",
                label="via points", zorder=6)
        centre = xy_reference.mean(axis=0)
        for i, point in enumerate(via_points):
            text = f"{i + 1}" if via_times is None else f"{i + 1} (t = {via_times[i]:g} s)"
            away = point - centre
            away = away / np.hypot(*away) if np.hypot(*away) > 0 else np.array([0.0, 1.0])
            ax.annotate(text, point, xytext=tuple(14 * away), textcoords="offset points", fontsize="small",
                        color="tab:purple", ha="left" if away[0] >= 0 else "right",
                        va="bottom" if away[1] >= 0 else "top", zorder=7,
                        bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none",
                              "alpha": 0.85})
    ax.margins(0.06)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    name = kind.replace("_", " ") if kind else None
    ax.set_title(f"Workspace reference: {name} trajectory" if name else "Workspace reference path")
    _legend_outside(ax)
    ax.grid(True, alpha=0.3)
    return fig


def joint_reference(t, qd, ax=None, motion_end=None):
    """Fig. 7: the joint references theta_a1^d(t), theta_a2^d(t) (rad).

    Parameters
    ----------
    t : ndarray (n,)
    qd : ndarray (n, 2)
    ax : matplotlib.axes.Axes, optional
    motion_end : float, optional
        Time the reference comes to rest (s), marked by a dotted line.
    """
    fig, ax = _axes(ax, figsize=(7.4, 4.8))
    ax.plot(t, qd[:, 0], label=r"$\theta_{a1}^d$")
    ax.plot(t, qd[:, 1], label=r"$\theta_{a2}^d$")
    _mark_motion_end(ax, motion_end, t)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("joint reference (rad)")
    ax.set_title("Joint reference of the active joints")
    _time_axis(ax, t)
    _legend_outside(ax)
    return fig


def run_joint_error(t, e, ax=None, motion_end=None, title="Joint tracking errors of one run"):
    """The joint tracking errors e1(t), e2(t) of one closed-loop run (``fivebar simulate``), in mrad.

    Parameters
    ----------
    t : ndarray (n,)
        Time (s).
    e : ndarray (n, 2)
        e = qd - qa of the two active joints (rad), as ``SimulationResult.e``.
    ax : matplotlib.axes.Axes, optional
    motion_end : float, optional
        Time the reference comes to rest (s), marked by a dotted line.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    t, e = np.asarray(t, dtype=float), np.asarray(e, dtype=float)
    if e.shape != (len(t), 2):
        raise ValueError(f"e: expected shape ({len(t)}, 2), got {e.shape}")
    fig, ax = _axes(ax, figsize=(8.4, 4.2))
    ax.plot(t, e[:, 0] * 1e3, lw=1.2, label=r"$e_1$")
    ax.plot(t, e[:, 1] * 1e3, lw=1.2, label=r"$e_2$")
    _mark_motion_end(ax, motion_end, t)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("joint error e = q_d - q_a (mrad)")
    _time_axis(ax, t)
    ax.set_title(title)
    _legend_outside(ax)
    return fig


def _joint_panels(t, envelopes, names, labels, scale, alpha_levels, axes, uncertain, fuzzy, nominal, motion_end,
                  cmap, what, figsize):
    """One panel per joint quantity in ``names`` (y labels ``labels``, values times ``scale``) with its
    envelopes at every alpha-level, the legend beside the first and ``what`` in the title."""
    if axes is None:
        fig, axes = plt.subplots(len(names), 1, figsize=figsize, sharex=True, layout="constrained", squeeze=False)
        axes = axes[:, 0]
    else:
        fig = axes[0].figure
    styles = _level_styles(alpha_levels, lambda k: [envelopes[name][k] for name in names], cmap,
                           _common_dispersion(uncertain, fuzzy))
    for ax, name, label in zip(axes, names, labels):
        _bands(ax, t, envelopes[name], styles, scale, None if nominal is None else nominal[name])
        _mark_motion_end(ax, motion_end, t)
        ax.set_ylabel(label)
        _time_axis(ax, t)
    _legend_outside(axes[0], title=_legend_title(uncertain))
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(_title(what, uncertain, fuzzy))
    return fig


def joint_error(t, envelopes, alpha_levels, axes=None, uncertain=(), fuzzy=None, nominal=None, motion_end=None,
                cmap=DEFAULT_COLORMAP):
    """Fig. 8: joint errors with their fuzzy envelopes at every alpha-level.

    Parameters
    ----------
    t : ndarray (n,)
    envelopes : dict
        ``{"e1": bounds, "e2": bounds}``, bounds of shape (n_alpha, n, 2) (lower, upper), in rad.
    alpha_levels : sequence of float
    axes : sequence of two Axes, optional
    uncertain : sequence of str
        Names of the uncertain parameters, named in the title.
    fuzzy : dict, optional
        The scenario's ``fuzzy`` settings (see :func:`fuzzy_description`).
    nominal : dict, optional
        ``{"e1": (n,), "e2": (n,)}`` nominal errors (rad), drawn in black when
        the top level is not already a line.
    motion_end : float, optional
        Time the reference comes to rest (s), marked by a dotted line.
    cmap : str or Colormap
        Colour map of the alpha-levels (:func:`level_colors`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    return _joint_panels(t, envelopes, ("e1", "e2"), (r"$e_1$ (mrad)", r"$e_2$ (mrad)"), 1e3, alpha_levels, axes,
                         uncertain, fuzzy, nominal, motion_end, cmap, "Joint tracking errors", (8.4, 6.4))


def joint_torques(t, envelopes, alpha_levels, axes=None, uncertain=(), fuzzy=None, nominal=None, motion_end=None,
                  cmap=DEFAULT_COLORMAP):
    """The controller's joint torques with their fuzzy envelopes at every alpha-level (Fig. 8's conventions).

    Parameters
    ----------
    t : ndarray (n,)
    envelopes : dict
        ``{"tau1": bounds, ...}`` of the torques to draw (one panel each, in the order tau1, tau2), bounds of
        shape (n_alpha, n, 2) (lower, upper), in N m.
    alpha_levels : sequence of float
    axes : sequence of Axes, optional
        One per torque in ``envelopes``.
    uncertain, fuzzy, nominal, motion_end, cmap
        As :func:`joint_error` (``nominal`` in N m).

    Returns
    -------
    matplotlib.figure.Figure
    """
    names = [name for name in ("tau1", "tau2") if name in envelopes]
    if not names:
        raise KeyError("joint_torques: no torque (tau1, tau2) in the envelopes")
    return _joint_panels(t, envelopes, names, [rf"$\tau_{name[-1]}$ (N m)" for name in names], 1.0, alpha_levels,
                         axes, uncertain, fuzzy, nominal, motion_end, cmap, "Joint torques",
                         (8.4, 3.2 * len(names) + 0.8))


def error_sum(t, bounds, alpha_levels, ax=None, uncertain=(), fuzzy=None, nominal=None, motion_end=None,
              cmap=DEFAULT_COLORMAP):
    """The sum of joint errors e_sum = |e1| + |e2| (Eq. 24) with its envelope at every alpha-level.

    Parameters
    ----------
    t : ndarray (n,)
    bounds : ndarray (n_alpha, n, 2)
        Lower and upper bounds of e_sum (rad).
    alpha_levels : sequence of float
    ax : matplotlib.axes.Axes, optional
    uncertain, fuzzy, nominal, motion_end, cmap
        As in :func:`joint_error` (``nominal`` an (n,) array).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _axes(ax, figsize=(8.4, 4.2))
    styles = _level_styles(alpha_levels, lambda k: [bounds[k]], cmap, _common_dispersion(uncertain, fuzzy))
    _bands(ax, t, bounds, styles, 1e3, nominal)
    _mark_motion_end(ax, motion_end, t)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$e_{sum} = |e_1| + |e_2|$ (mrad)")
    _time_axis(ax, t)
    ax.set_title(_title("Sum of joint errors (Eq. 24)", uncertain, fuzzy))
    _legend_outside(ax, title=_legend_title(uncertain))
    return fig


def _boxes(reference, x_bounds, y_bounds, magnification):
    """Rectangles P_ref(t) + M (box(t) - P_ref(t)), one per instant, as (n, 4, 2) vertices."""
    xl = reference[:, 0] + magnification * (x_bounds[:, 0] - reference[:, 0])
    xu = reference[:, 0] + magnification * (x_bounds[:, 1] - reference[:, 0])
    yl = reference[:, 1] + magnification * (y_bounds[:, 0] - reference[:, 1])
    yu = reference[:, 1] + magnification * (y_bounds[:, 1] - reference[:, 1])
    return np.stack([np.column_stack(c) for c in ((xl, yl), (xu, yl), (xu, yu), (xl, yu))], axis=1)


def end_effector(t, xy_reference, x_bounds, y_bounds, alpha_levels, axes=None, magnification=DEFAULT_MAGNIFICATION,
                 uncertain=(), fuzzy=None, nominal=None, motion_end=None, cmap=DEFAULT_COLORMAP):
    """Fig. 9: the end-effector envelope, in the xy-plane and as deviations in time.

    The envelope is millimetres wide about a path of centimetres, so the left
    panel draws, at every instant, the box of the bounds of x_P and y_P about
    the reference point magnified along the actual path,
    P_ref(t) + M (P_bound(t) - P_ref(t)), whatever the path's shape, with a
    fixed magnification M stated in the title; the right panels the
    deviations x_P - x_ref, y_P - y_ref (mm) against time.

    Parameters
    ----------
    t : ndarray (n,)
    xy_reference : ndarray (n, 2)
    x_bounds, y_bounds : ndarray (n_alpha, n, 2)
    alpha_levels : sequence of float
    axes : sequence of three Axes (plane, x deviation, y deviation), optional
    magnification : float, optional
        M of the left panel; fixed (default, also for None,
        ``DEFAULT_MAGNIFICATION``), not taken from the data, so that two runs
        compare by eye.
    uncertain, fuzzy, motion_end, cmap
        As in :func:`joint_error`.
    nominal : dict, optional
        ``{"xp": (n,), "yp": (n,)}`` nominal position (m), drawn in black when
        the top level is not already a line.

    Returns
    -------
    matplotlib.figure.Figure
    """
    magnification = check_magnification(DEFAULT_MAGNIFICATION if magnification is None else magnification)
    if axes is None:
        fig = plt.figure(figsize=(13.0, 6.2), layout="constrained")
        grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.25])
        plane = fig.add_subplot(grid[:, 0])
        x_axis = fig.add_subplot(grid[0, 1])
        axes = (plane, x_axis, fig.add_subplot(grid[1, 1], sharex=x_axis))
    fig = axes[0].figure
    plane, deviations = axes[0], axes[1:]
    reference = np.asarray(xy_reference, dtype=float)
    styles = _level_styles(alpha_levels, lambda k: [x_bounds[k], y_bounds[k]], cmap,
                           _common_dispersion(uncertain, fuzzy))
    for zorder, (k, color, label, line) in enumerate(styles, start=2):
        boxes = _boxes(reference, x_bounds[k], y_bounds[k], magnification)
        if line:
            plane.plot(boxes[:, 0, 0], boxes[:, 0, 1], color=color, lw=1.2, label=label, zorder=zorder)
        else:
            plane.add_collection(PolyCollection(boxes, facecolors=[color], edgecolors=[color], linewidths=0.3,
                                                label=label, zorder=zorder))
    if nominal is not None and not styles[-1][3]:
        nominal_xy = reference + magnification * (np.column_stack([nominal["xp"], nominal["yp"]]) - reference)
        plane.plot(*nominal_xy.T, color=NOMINAL_COLOR, lw=1.2, label="nominal", zorder=len(styles) + 2)
    plane.plot(reference[:, 0], reference[:, 1], "--", color=REFERENCE_COLOR, lw=1, label="reference",
               zorder=len(styles) + 3)
    plane.autoscale_view()
    plane.set_aspect("equal", adjustable="datalim")
    plane.set_xlabel("x (m)")
    plane.set_ylabel("y (m)")
    plane.set_title(f"Plane view: deviation from the reference magnified x {magnification:g}")
    plane.grid(True, alpha=0.3)
    for deviation, bounds, centre, name in zip(deviations, (x_bounds, y_bounds), (reference[:, 0], reference[:, 1]),
                                               ("x", "y")):
        shifted = bounds - centre[None, :, None]
        _bands(deviation, t, shifted, styles, 1e3,
               None if nominal is None else nominal[f"{name}p"] - centre, nominal_label=False)
        _mark_motion_end(deviation, motion_end, t)
        deviation.set_ylabel(f"${name}_P - {name}_{{ref}}$ (mm)")
        _time_axis(deviation, t)
    handles, labels = plane.get_legend_handles_labels()
    extra_handles, extra_labels = deviations[0].get_legend_handles_labels()
    for handle, label in zip(extra_handles, extra_labels):
        if label.startswith("motion ends"):
            handles.append(handle)
            labels.append(label)
    _legend_outside(deviations[0], handles=handles, labels=labels, title=_legend_title(uncertain))
    deviations[0].set_title("Deviation from the reference path")
    deviations[-1].set_xlabel("t (s)")
    fig.suptitle(_title("End-effector position", uncertain, fuzzy))
    return fig
