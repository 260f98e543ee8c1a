"""Which fuzzy parameter drives the envelope: each one's share of the width, per output, level and instant.

The anchor is Hanss's influence measure of the transformation method: the
average slope of the output along a parameter, times the width of the
parameter's interval, normalised over the parameters.  Here the slopes are
exact gradients at the parameter vectors that attain the bounds, and only the
coordinates that are active there count:

    c_i = 1/2 sum over the two bounds of  [x_i at an end of its interval] |g_i| (b_i - a_i),
    share_i = c_i / sum_j c_j,

with g the gradient of the output at the bound's argument x, and [a_i, b_i]
the alpha-cut of parameter i.  It is the first-order decomposition of the
width W = upper - lower by the envelope theorem: a bound attained with x_i at
an end of its interval moves by |g_i| per unit that end moves (the KKT
multiplier of that end), so c_i is, to first order, how much narrower the
envelope would be were parameter i crisp at the middle of its interval, and
for a response linear in the parameters sum_i c_i = W exactly.  A coordinate
inside its interval at the argument gets no share: at a stationary point its
gradient is zero anyway, and next to a switching surface (the supremum after a
velocity reversal, reached as one coordinate tends to the surface from inside)
the bound does not move when that interval shrinks, as long as the surface
stays inside it.  So at switching surfaces the shares are those of the side of
the surface the argument lies on, a first-order statement that says nothing
of how the surface itself moves with the other parameters.  A minimum of
e_sum = |e1| + |e2| at a kink (e1 or e2 zero, most of them inside the box)
takes no share: to first order no parameter can lower it.  Where the width is
positive but no coordinate is active at either argument (both bounds inside
the box), the shares fall back to |g_i| (b_i - a_i) without the activity test;
where the width is zero (alpha = 1, t = 0) every share is 0.
"""

import numpy as np

from uncertainty.search.certify import incumbent_sensitivities

#: A coordinate is at an end of its interval when within this fraction of the interval's width.
ACTIVE_TOLERANCE = 1e-9
#: A minimum of e_sum at most this fraction of e_sum's peak width sits on a kink (as it is certified
#: by its value alone: ``uncertainty.search.certify.CERTIFY_TOLERANCE``).
KINK_TOLERANCE = 1e-4


def incumbent_gradients(analysis, levels):
    """Gradients of every bound's output at its incumbent, from exact sensitivities.

    Parameters
    ----------
    analysis : uncertainty.search.state.AnalysisState
    levels : sequence of int
        The non-degenerate levels (the others have no width to share).

    Returns
    -------
    numpy.ndarray (n_outputs, n_alpha, n_instants, 2, n_vars)
        Zero at the levels not in ``levels`` (minima of e_sum at a kink are
        left out later, by ``first_order_contributions``).
    """
    n_out, n_alpha, n_t, _ = analysis.envelope.bounds.shape
    gradients = np.zeros((n_out, n_alpha, n_t, 2, len(analysis.indices)))
    if not levels:
        return gradients
    mask = np.zeros((n_out, n_alpha, n_t, 2), dtype=bool)
    mask[:, levels] = True
    o, a, k, side = np.argwhere(mask).T
    for served, _, _, gradient in incumbent_sensitivities(analysis, o, a, side, k):
        gradients[o[served], a[served], k[served], side[served]] = gradient
    return gradients


def first_order_contributions(bounds, arguments, gradients, boxes, outputs):
    """Each parameter's first-order contribution c_i to the envelope's width (module docstring).

    Parameters
    ----------
    bounds : ndarray (n_outputs, n_alpha, n_instants, 2)
    arguments : ndarray (n_outputs, n_alpha, n_instants, 2, n_vars)
        The parameter vectors attaining the bounds.
    gradients : ndarray, like ``arguments``
        The gradient of each bound's output at its argument.
    boxes : ndarray (n_alpha, n_vars, 2)
    outputs : sequence of str

    Returns
    -------
    numpy.ndarray (n_outputs, n_alpha, n_instants, n_vars)
        In the output's unit; 0 where the width is 0.
    """
    width = boxes[:, :, 1] - boxes[:, :, 0]  # (n_alpha, n_vars)
    lower, upper = boxes[None, :, None, None, :, 0], boxes[None, :, None, None, :, 1]
    tolerance = ACTIVE_TOLERANCE * width[None, :, None, None, :]
    active = (width[None, :, None, None, :] > 0) & ((np.abs(arguments - lower) <= tolerance)
                                                    | (np.abs(arguments - upper) <= tolerance))
    slope = np.abs(np.nan_to_num(gradients)) * width[None, :, None, None, :]
    if "e_sum" in outputs:
        o = list(outputs).index("e_sum")
        peak = np.nanmax(bounds[o, ..., 1] - bounds[o, ..., 0])
        # The minimum's value is |e1| + |e2|; at or near zero it sits on a kink.
        at_kink = bounds[o, :, :, 0] <= KINK_TOLERANCE * max(peak, np.finfo(float).tiny)
        slope[o, :, :, 0][at_kink] = 0.0
    contribution = 0.5 * np.where(active, slope, 0.0).sum(axis=3)
    fallback = 0.5 * slope.sum(axis=3)
    contribution = np.where(contribution.sum(axis=-1, keepdims=True) > 0, contribution, fallback)
    positive = (bounds[..., 1] - bounds[..., 0]) > 0
    return np.where(positive[..., None], contribution, 0.0)
