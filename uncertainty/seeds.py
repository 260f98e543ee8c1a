"""Deterministic seed points of an alpha-cut box: its corners and a lattice on its edges."""

import numpy as np


def edge_lattice(box, points_per_edge):
    """Points on every edge of a box (n 2^(n-1) edges), ``points_per_edge`` per edge, corners included.

    The extremes of these responses mostly sit on corners; where they do not,
    one coordinate is usually interior: an edge.
    """
    n = box.shape[0]
    fractions = np.linspace(0.0, 1.0, points_per_edge)
    codes = (np.arange(2 ** (n - 1))[:, None] >> np.arange(n - 1)[None, :]) & 1
    points = []
    for free in range(n):
        others = [j for j in range(n) if j != free]
        unit = np.zeros((len(codes), len(fractions), n))
        unit[:, :, others] = codes[:, None, :]
        unit[:, :, free] = fractions[None, :]
        points.append(unit.reshape(-1, n))
    unit = np.vstack(points)
    return np.unique(box[:, 0] + unit * (box[:, 1] - box[:, 0]), axis=0)


def corners(box):
    """All 2^n corners of a box (n_vars, 2), with repeated corners of zero-width sides removed."""
    n = box.shape[0]
    codes = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1
    points = np.where(codes == 1, box[None, :, 1], box[None, :, 0])
    return np.unique(points, axis=0)
