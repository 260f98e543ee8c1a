"""Running min/max envelopes of simulated outputs over nested alpha-cut boxes.

Every simulated trajectory updates the bounds at every instant of every
alpha-level whose box contains its parameter vector; boxes are nested, so a
point of an inner box also informs every outer one and the bounds are nested
by construction.
"""

import numpy as np

OUTPUT_NAMES = ("e1", "e2", "e_sum", "xp", "yp", "tau1", "tau2")


def output_values(raw, names):
    """Outputs of Eq. 22 from raw roll-out outputs.

    Parameters
    ----------
    raw : ndarray (..., n_instants, 6)
        (e1, e2, xp, yp, tau1, tau2) per instant.
    names : sequence of str
        Outputs among ``OUTPUT_NAMES``.

    Returns
    -------
    numpy.ndarray (..., len(names), n_instants)
    """
    # The roll-outs' arrays hold each quantity's time series contiguously: copied whole, row by row.
    by_row = np.moveaxis(raw, -1, -2)
    values = np.empty(raw.shape[:-2] + (len(names), raw.shape[-2]))
    for j, name in enumerate(names):
        if name == "e_sum":
            np.abs(by_row[..., 0, :], out=values[..., j, :])
            values[..., j, :] += np.abs(by_row[..., 1, :])
        else:
            values[..., j, :] = by_row[..., RAW_ROWS[name], :]
    return values


#: Row of each output in the roll-out's raw outputs (e_sum is made of rows 0 and 1).
RAW_ROWS = {"e1": 0, "e2": 1, "xp": 2, "yp": 3, "tau1": 4, "tau2": 5}


def output_gradients(names, errors, sensitivities):
    """Gradients of outputs from the raw outputs' sensitivities, one output per row.

    Parameters
    ----------
    names : sequence of str (m,)
        The output of each row, among ``OUTPUT_NAMES``.
    errors : ndarray (m, 2)
        (e1, e2) at each row's point and instant (their signs make e_sum's gradient).
    sensitivities : ndarray (m, 6, n_vars)
        d(raw outputs)/dx at each row's point and instant.

    Returns
    -------
    numpy.ndarray (m, n_vars)
        d(output)/dx; for e_sum = |e1| + |e2|, sign(e1) de1/dx + sign(e2) de2/dx
        (the branch of e_i >= 0 at e_i = 0).
    """
    is_sum = np.array([name == "e_sum" for name in names], dtype=bool)
    rows = np.array([RAW_ROWS.get(name, 0) for name in names], dtype=np.int64)
    signs = np.where(errors >= 0, 1.0, -1.0)
    of_sum = np.einsum("mi,miv->mv", signs, sensitivities[:, 0:2, :])
    return np.where(is_sum[:, None], of_sum, sensitivities[np.arange(len(rows)), rows, :])


class Envelope:
    """Lower and upper bounds per alpha-level, output and instant, with their arguments.

    Parameters
    ----------
    boxes : ndarray (n_alpha, n_vars, 2)
        Nested boxes, one per alpha-level.
    n_outputs, n_instants : int
    """

    def __init__(self, boxes, n_outputs, n_instants):
        self.boxes = np.asarray(boxes, dtype=float)
        n_alpha, n_vars = self.boxes.shape[0], self.boxes.shape[1]
        self.bounds = np.empty((n_outputs, n_alpha, n_instants, 2))
        self.bounds[..., 0] = np.inf
        self.bounds[..., 1] = -np.inf
        self.arguments = np.full((n_outputs, n_alpha, n_instants, 2, n_vars), np.nan)
        self.n_points = 0

    def inside(self, points):
        """Boolean (n_points, n_alpha): which boxes contain each point."""
        points = np.atleast_2d(points)
        lower, upper = self.boxes[None, :, :, 0], self.boxes[None, :, :, 1]
        p = points[:, None, :]
        return np.all((p >= lower) & (p <= upper), axis=2)

    def update(self, points, values):
        """Take simulated points (n, n_vars) and their outputs (n, n_outputs, n_instants).

        NaN values (instants a run did not reach) are ignored.
        """
        points = np.atleast_2d(points)
        membership = self.inside(points)
        self.n_points += len(points)
        partial = bool(np.isnan(values).any())
        low, high = (np.fmin.reduce, np.fmax.reduce) if partial else (np.min, np.max)
        arg_low, arg_high = (np.nanargmin, np.nanargmax) if partial else (np.argmin, np.argmax)
        for a in range(self.boxes.shape[0]):
            chosen = np.flatnonzero(membership[:, a])
            if chosen.size == 0:
                continue
            v = values if chosen.size == len(points) else values[chosen]
            self._take(a, 0, v, points[chosen], low(v, axis=0) < self.bounds[:, a, :, 0], arg_low)
            self._take(a, 1, v, points[chosen], high(v, axis=0) > self.bounds[:, a, :, 1], arg_high)

    def _take(self, a, side, v, points, better, arg):
        """Store, where ``better`` (n_outputs, n_instants), the extreme of v over its first axis."""
        if not better.any():
            return
        # Only the improved bounds need their argument: gather those columns first
        # (arg-reductions along a long, strided first axis are slow).
        columns = v[:, better]
        which = arg(np.ascontiguousarray(columns.T), axis=1)
        self.bounds[:, a, :, side][better] = columns[which, np.arange(columns.shape[1])]
        self.arguments[:, a, :, side][better] = points[which]

    def improvement(self, values, reference_bounds, scale):
        """Sum over outputs, instants and both bounds of how far values pass ``reference_bounds``.

        values : (n, n_outputs, n_instants); reference_bounds : (n_outputs, n_instants, 2);
        scale : (n_outputs,) normalisation.  Returns (n,).
        """
        below = np.maximum(reference_bounds[None, :, :, 0] - values, 0.0)
        above = np.maximum(values - reference_bounds[None, :, :, 1], 0.0)
        return ((below + above).sum(axis=2) / scale[None, :]).sum(axis=1)

    def peak_widths(self):
        """(n_outputs,) the largest width over levels and instants (1 where there is none yet)."""
        width = self.bounds[..., 1] - self.bounds[..., 0]
        width = np.where(np.isfinite(width), width, 0.0).max(axis=(1, 2))
        return np.where(width > 0, width, 1.0)
