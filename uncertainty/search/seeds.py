"""Deterministic seed points of an alpha-cut box: its corners (edges: ``uncertainty.search.lines``)."""

import numpy as np


def corners(box):
    """All 2^n corners of a box (n_vars, 2), with repeated corners of zero-width sides removed."""
    n = box.shape[0]
    codes = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1
    points = np.where(codes == 1, box[None, :, 1], box[None, :, 0])
    return np.unique(points, axis=0)
