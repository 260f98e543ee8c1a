"""Each fuzzy parameter's share of the envelope width, and the table that ranks the parameters by it.

The contributions themselves (first order, from the bounds' gradients) are
computed by ``uncertainty.search.contributions``; this module only normalises
and tabulates them.
"""

import numpy as np


def shares(contributions):
    """Contributions (..., n_vars) normalised to sum to 1 along the last axis (0 where they are all 0)."""
    contributions = np.asarray(contributions, dtype=float)
    total = contributions.sum(axis=-1, keepdims=True)
    return np.divide(contributions, total, out=np.zeros_like(contributions), where=total > 0)


#: The ranking table considers the instants where an output's width is at least this fraction of its peak.
TABLE_WIDTH_FRACTION = 0.1


def ranking_table(t, share_array, bounds, outputs, alpha_levels, uncertain, top=None):
    """Text table ranking the parameters by their largest share, with where it is reached.

    Parameters
    ----------
    t : ndarray (n_instants,)
    share_array : ndarray (n_outputs, n_alpha, n_instants, n_vars)
    bounds : ndarray (n_outputs, n_alpha, n_instants, 2)
    outputs, alpha_levels, uncertain : sequences of names and levels
    top : int, optional
        Rows at most (default: every parameter).

    Returns
    -------
    str
        One line per parameter, largest share first: the share, the output,
        level and instant where it is reached, and per output its mean share
        at the widest level.  Only instants where the output's width is at
        least ``TABLE_WIDTH_FRACTION`` of its peak count (a width that is nearly
        zero is shared by whatever moves it at all).
    """
    width = bounds[..., 1] - bounds[..., 0]
    peak = np.max(width, axis=(1, 2), keepdims=True)
    counted = (width >= TABLE_WIDTH_FRACTION * peak) & (peak > 0)  # (n_out, n_alpha, n_t)
    masked = np.where(counted[..., None], share_array, -1.0)
    flat = masked.reshape(-1, masked.shape[-1])
    best = flat.max(axis=0)
    where = flat.argmax(axis=0)
    widest = int(np.argmin(alpha_levels))
    means = np.array([[share_array[o, widest][counted[o, widest]].mean(axis=0)[i] if counted[o, widest].any()
                       else 0.0 for o in range(len(outputs))] for i in range(len(uncertain))])
    order = np.argsort(-best, kind="stable")[:top]
    name_width = max(9, *(len(name) for name in uncertain))
    header = (f"{'parameter':<{name_width}}  largest share  where (output, alpha, t)  "
              + "  ".join(f"mean {name:<5}" for name in outputs))
    lines = [f"share of the envelope width per fuzzy parameter (largest over outputs, levels and the instants "
             f"where the width is at least {TABLE_WIDTH_FRACTION:g} of its peak; means at alpha = "
             f"{alpha_levels[widest]:g}):", header]
    for i in order:
        o, a, k = np.unravel_index(int(where[i]), masked.shape[:3])
        place = f"{outputs[o]}, {alpha_levels[a]:g}, {t[k]:.3f} s" if best[i] >= 0 else "-"
        lines.append(f"{uncertain[i]:<{name_width}}  {max(best[i], 0.0):13.3f}  {place:<24}  "
                     + "  ".join(f"{means[i, o]:10.3f}" for o in range(len(outputs))))
    return "\n".join(lines)
