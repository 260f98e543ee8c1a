"""First-order optimality of every bound's incumbent, from exact sensitivities.

A bound (output, alpha-level, lower or upper, instant) is certified when the
first-order gain its incumbent could still make over the box is at most
``CERTIFY_TOLERANCE`` of the output's envelope peak: the Karush-Kuhn-Tucker
conditions of its box problem, to that tolerance.
"""

import numpy as np

from uncertainty.sensitivity import output_sensitivities

#: A bound is certified when the first-order gain its incumbent could still make
#: over the box is at most this fraction of the output's envelope peak.
CERTIFY_TOLERANCE = 1e-4


RAW_ROWS = {"e1": 0, "e2": 1, "xp": 2, "yp": 3}


def first_order_gains(points, gradients, box, direction):
    """Gain a first-order move inside the box could still make, for many bounds at once.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
        Incumbents and the gradients of their objectives there.
    box : ndarray (n_vars, 2)
    direction : float or ndarray (n,)
        1 for a maximum, -1 for a minimum.

    Returns
    -------
    numpy.ndarray (n,)
        sum_i max(g_i, 0) (room up) + max(-g_i, 0) (room down), g = direction * gradient:
        zero exactly where the first-order (KKT) conditions of the box problem hold.
    """
    g = np.asarray(direction)[..., None] * gradients
    width = box[:, 1] - box[:, 0]
    tol = 1e-12 * np.maximum(np.abs(box).max(axis=1), 1.0)
    room_up = np.where(width > 0, box[:, 1] - points, 0.0)
    room_down = np.where(width > 0, points - box[:, 0], 0.0)
    room_up = np.where(room_up > tol, room_up, 0.0)
    room_down = np.where(room_down > tol, room_down, 0.0)
    return np.sum(np.maximum(g, 0.0) * room_up + np.maximum(-g, 0.0) * room_down, axis=-1)


class BoundCertifier:
    """First-order optimality of every bound's incumbent, from exact sensitivities.

    ``gains[o, a, side, k]`` is the first-order gain still available to the
    bound (output o, level a, lower/upper side, instant k), relative to the
    output's envelope peak; a bound is certified when it is at most
    ``CERTIFY_TOLERANCE``.  A minimum of e_sum whose incumbent has e_i = 0
    sits on a kink; it is never certified by this test (the polish decides).
    """

    rows = {"e1": 0, "e2": 1, "xp": 2, "yp": 3}

    def __init__(self, study, boxes, levels):
        self.study = study
        self.boxes = boxes
        self.levels = levels
        self.cache = {}
        envelope = study.envelope
        scale = np.max(envelope.bounds[..., 1] - envelope.bounds[..., 0], axis=(1, 2))
        self.scale = np.where(scale > 0, scale, 1.0)
        n_out, _, n_t, _ = envelope.bounds.shape
        self.gains = np.zeros((n_out, len(boxes), 2, n_t))

    def sensitivities(self, points):
        """Cache y, dy/dx for the points not seen yet."""
        new = [p for p in np.unique(np.atleast_2d(points), axis=0) if p.tobytes() not in self.cache]
        if new:
            y, dy = output_sensitivities(self.study.simulator, self.study.plants(np.array(new)), self.study.indices)
            for i, point in enumerate(new):
                self.cache[point.tobytes()] = (y[i], dy[i])

    def prune(self):
        """Forget the sensitivities of points that no longer hold any bound (about 0.5 MB each)."""
        arguments = self.study.envelope.arguments[:, self.levels].reshape(-1, len(self.study.indices))
        current = {point.tobytes() for point in np.unique(arguments, axis=0)}
        for key in [key for key in self.cache if key not in current]:
            del self.cache[key]

    def refresh(self, mask=None):
        """Recompute the gains of the bounds in ``mask`` (o, a, side, k), or of all."""
        envelope = self.study.envelope
        arguments = envelope.arguments.transpose(0, 1, 3, 2, 4)  # (o, a, side, k, n_vars)
        if mask is None:
            mask = np.zeros(self.gains.shape, dtype=bool)
            mask[:, self.levels] = True
        if "e_sum" in self.study.outputs:
            # A minimum of |e1| + |e2| at most the tolerance is certified by its value alone.
            o = self.study.outputs.index("e_sum")
            value = envelope.bounds[o, :, :, 0] / self.scale[o]
            settled = mask[o, :, 0] & (value <= CERTIFY_TOLERANCE)
            self.gains[o, :, 0][settled] = value[settled]
            mask = mask.copy()
            mask[o, :, 0] &= ~settled
        selected = np.argwhere(mask)
        if selected.size == 0:
            return
        points = arguments[tuple(selected.T)]
        self.sensitivities(points)
        keys = [p.tobytes() for p in points]
        for key in set(keys):
            rows = selected[[i for i, k in enumerate(keys) if k == key]]
            y, dy = self.cache[key]
            point = np.frombuffer(key)
            for o in np.unique(rows[:, 0]):
                name = self.study.outputs[o]
                part = rows[rows[:, 0] == o]
                k = part[:, 3]
                direction = np.where(part[:, 2] == 1, 1.0, -1.0)
                if name == "e_sum":
                    e = y[k, 0:2]
                    signs = np.where(e >= 0, 1.0, -1.0)
                    gradient = np.einsum("ni,niv->nv", signs, dy[k, 0:2, :])
                    kink = (direction < 0) & np.any(np.abs(e) < 1e-14, axis=1) & \
                        np.any(np.abs(dy[k, 0:2, :]).sum(axis=2) > 0, axis=1)
                else:
                    gradient = dy[k, RAW_ROWS[name], :]
                    kink = np.zeros(len(k), dtype=bool)
                for a in np.unique(part[:, 1]):
                    here = part[:, 1] == a
                    gains = first_order_gains(np.broadcast_to(point, (here.sum(), len(point))),
                                              gradient[here], self.boxes[a], direction[here]) / self.scale[o]
                    if name == "e_sum":
                        # |e1| + |e2| >= 0: a minimum cannot fall by more than its value.
                        value = np.abs(y[k[here], 0:2]).sum(axis=1) / self.scale[o]
                        gains = np.where(direction[here] < 0, np.minimum(gains, value), gains)
                    gains = np.where(kink[here], np.inf, gains)
                    self.gains[o, a, part[here, 2], part[here, 3]] = gains
        self.prune()
