"""The points a refinement round proposes for an uncertified bound, from its incumbent and trust region.

Each function takes the bounds' incumbents (one row per bound, in box-width
units where it says so), their gradients and boxes and returns the proposals,
one row per bound: the projected-gradient step, the compass (coordinate)
steps, the parallel-tangents step, the BFGS model and its quasi-Newton step,
and the minimum-norm Newton step of e_sum's minima towards e1 = e2 = 0.
``uncertainty.search.refine`` says when each is proposed.
"""

import numpy as np
import scipy.optimize
import scipy.sparse

#: Multiples of the last two moves of a bound's incumbent proposed along their line.
PARALLEL_TANGENTS = (1.0,)


def gradient_step(point, gradient, box, direction, radius):
    """Steepest feasible move of ``direction * f`` in width-scaled infinity-norm of size ``radius``.

    The gradient is projected on the box first: a coordinate at an end of its
    interval that the gradient pushes outward does not move (else it would set
    the step's scale and be clipped back, leaving the others a fraction of it).
    Returns None where no coordinate can move (``gradient_steps`` for many).
    """
    step = gradient_steps(point[None], gradient[None], box[None], np.array([direction]), np.array([radius]))
    return None if np.isnan(step[0, 0]) else step[0]


def gradient_steps(points, gradients, boxes, directions, radii):
    """``gradient_step`` of many points at once.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
    boxes : ndarray (n, n_vars, 2)
    directions, radii : ndarray (n,)
        1 for a maximum, -1 for a minimum; trust radii in box widths.

    Returns
    -------
    numpy.ndarray (n, n_vars)
        The steps' end points; rows of NaN where no coordinate can move.
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    width = upper - lower
    scaled = directions[:, None] * gradients * width
    scaled = np.where(pushed_out(points, scaled, lower, upper), 0.0, scaled)
    size = np.max(np.abs(scaled), axis=1)
    movable = size > 0
    steps = np.full(points.shape, np.nan)
    steps[movable] = np.clip(points[movable] + radii[movable, None] * width[movable] * scaled[movable]
                             / size[movable, None], lower[movable], upper[movable])
    return steps


def pushed_out(points, rising, lower, upper):
    """The coordinates at an end of the box that the ascent direction ``rising`` pushes outward (they stay).

    Parameters
    ----------
    points, rising : ndarray (n, n_vars)
        Points and the direction their objective rises in (any positive scaling of it).
    lower, upper : ndarray (n, n_vars)
        The box's ends.

    Returns
    -------
    numpy.ndarray of bool (n, n_vars)
    """
    return ((points >= upper) & (rising > 0)) | ((points <= lower) & (rising < 0))


def free_coordinates(points, gradients, boxes, directions):
    """Which coordinates of each incumbent its bound's objective could still move.

    A coordinate is held when it has zero width or sits at an end of the box
    that the ascent direction (``directions`` times the gradient) pushes
    outward; every other coordinate is free.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
    boxes : ndarray (n, n_vars, 2)
    directions : ndarray (n,)
        1 for a maximum, -1 for a minimum.

    Returns
    -------
    numpy.ndarray of bool (n, n_vars)
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    return (upper > lower) & ~pushed_out(points, directions[:, None] * gradients, lower, upper)


def compass_steps(points, gradients, boxes, directions, radii, least_gain=0.0):
    """One-coordinate moves of ``radii`` box widths, each coordinate the way its gradient component rises.

    For incumbents on a ridge (a crease of the output across some coordinates),
    where the gradient step falls because its largest components cross the
    ridge while moves along the others still rise.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
    boxes : ndarray (n, n_vars, 2)
    directions, radii : ndarray (n,)
        1 for a maximum, -1 for a minimum; trust radii in box widths.
    least_gain : float or ndarray (n,)
        A move is proposed only where its first-order gain (the gradient
        component times the move, clipped to the box) exceeds this.

    Returns
    -------
    numpy.ndarray (n * n_vars, n_vars)
        Block j of n rows moves coordinate j, clipped to the box; rows of NaN
        where that coordinate cannot move the way it rises by more than ``least_gain``.
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    width = upper - lower
    rising = np.sign(directions[:, None] * gradients)
    moved_to = np.clip(points + rising * radii[:, None] * width, lower, upper)
    gain = np.abs(gradients) * np.abs(moved_to - points)
    movable = gain > np.broadcast_to(np.asarray(least_gain, dtype=float), radii.shape)[:, None]
    blocks = []
    for j in range(points.shape[1]):
        moved = points.copy()
        moved[:, j] = moved_to[:, j]
        moved[~movable[:, j]] = np.nan
        blocks.append(moved)
    return np.vstack(blocks)


def parallel_tangent_steps(points, earlier, boxes):
    """Points along the line from ``earlier`` incumbents through ``points``, at ``PARALLEL_TANGENTS`` multiples.

    Parameters
    ----------
    points, earlier : ndarray (n, n_vars)
        Incumbents now and two moves ago (rows of NaN: none).
    boxes : ndarray (n, n_vars, 2)

    Returns
    -------
    numpy.ndarray (len(PARALLEL_TANGENTS) * n, n_vars)
        The proposals, clipped to the boxes, one block of n per multiple; rows of
        NaN where there is no earlier incumbent other than the present one.
    """
    move = points - earlier
    usable = np.all(np.isfinite(move), axis=1) & np.any(move != 0, axis=1)
    move[~usable] = np.nan
    return np.vstack([np.clip(points + factor * move, boxes[..., 0], boxes[..., 1]) for factor in PARALLEL_TANGENTS])


def bfgs_update(hessians, steps, changes):
    """BFGS updates of Hessian approximations of functions to minimise, where the curvature condition holds.

    Parameters
    ----------
    hessians : ndarray (n, n_vars, n_vars)
        Symmetric positive-definite approximations B.
    steps, changes : ndarray (n, n_vars)
        The moves s of the points and the changes y of the gradients along them.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        B - B s s^T B / (s^T B s) + y y^T / (y^T s), which satisfies the secant
        condition B s = y, where y^T s > 0 (the function curves up along s);
        the unchanged B elsewhere.  And which rows were updated.
    """
    hessians, steps, changes = (np.asarray(x, dtype=float) for x in (hessians, steps, changes))
    curvature = np.einsum("nv,nv->n", steps, changes)
    moved = np.einsum("nvw,nw->nv", hessians, steps)
    along = np.einsum("nv,nv->n", steps, moved)
    scale = np.linalg.norm(steps, axis=1) * np.linalg.norm(changes, axis=1)
    ok = (curvature > 1e-12 * scale) & (along > 0)
    updated = hessians.copy()
    updated[ok] += (np.einsum("nv,nw->nvw", changes[ok], changes[ok]) / curvature[ok, None, None]
                    - np.einsum("nv,nw->nvw", moved[ok], moved[ok]) / along[ok, None, None])
    return updated, ok


def quasi_newton_steps(points, gradients, hessians, boxes, directions, radii):
    """Quasi-Newton steps of ``direction * f`` on the coordinates free to move, inside each trust region.

    In box-width units u: the coordinates at an end of the box that the
    gradient pushes outward stay, and so do those of zero width (a parameter
    crisp at this level); on the others the step d solves B d = g of
    the model -direction f(u + d) ~ -direction f(u) - g^T d + d^T B d / 2, is
    shortened to ``radii`` in the infinity norm where longer, and the point is
    clipped to the box.

    Parameters
    ----------
    points, gradients : ndarray (n, n_vars)
        Gradients of f in parameter units.
    hessians : ndarray (n, n_vars, n_vars)
        Positive-definite approximations of the Hessian of -direction f in box-width units (``bfgs_update``).
    boxes : ndarray (n, n_vars, 2)
    directions, radii : ndarray (n,)
        1 for a maximum, -1 for a minimum; the largest step, in box widths.

    Returns
    -------
    numpy.ndarray (n, n_vars)
        The steps' end points; rows of NaN where no coordinate is free or the
        model's step does not rise.
    """
    lower, upper = boxes[..., 0], boxes[..., 1]
    width = upper - lower
    rising = directions[:, None] * gradients * width
    u = (points - lower) / np.where(width > 0, width, 1.0)
    free = free_coordinates(points, gradients, boxes, directions)
    # The free coordinates' system, with the fixed ones' rows and columns replaced by the identity (d = 0 there).
    system = np.where(free[:, :, None] & free[:, None, :], hessians, 0.0)
    fixed = np.flatnonzero(~free.ravel())
    system.reshape(-1, system.shape[2])[fixed, fixed % system.shape[2]] = 1.0
    steps = np.full(points.shape, np.nan)
    usable = np.any(free, axis=1) & np.all(np.isfinite(system), axis=(1, 2)) & (np.linalg.cond(system) < 1e12)
    if not np.any(usable):
        return steps
    d = np.linalg.solve(system[usable], np.where(free, rising, 0.0)[usable][..., None])[..., 0]
    rises = np.einsum("nv,nv->n", d, rising[usable]) > 0
    size = np.max(np.abs(d), axis=1)
    d *= np.minimum(1.0, radii[usable] / np.where(size > 0, size, 1.0))[:, None]
    moved = np.clip(u[usable] + d, 0.0, 1.0) * width[usable] + lower[usable]
    steps[np.flatnonzero(usable)[rises]] = moved[rises]
    return steps


def secant_pairs(incumbents, gradients_before, points, gradients, boxes, directions):
    """The moves and gradient changes, in box-width units, of bounds whose incumbents moved (``bfgs_update``).

    Parameters
    ----------
    incumbents, gradients_before : ndarray (n, n_vars)
        Each bound's incumbent and its objective's gradient there, before the move.
    points, gradients : ndarray (n, n_vars)
        The same after it.
    boxes : ndarray (n, n_vars, 2)
    directions : ndarray (n,)

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        s and y (n, n_vars) of -direction f, the function the models minimise.
    """
    width = boxes[..., 1] - boxes[..., 0]
    return ((points - incumbents) / np.where(width > 0, width, 1.0),
            -directions[:, None] * (gradients - gradients_before) * width)


def zero_error_steps(points, errors, jacobians, boxes, radii):
    """Steps towards e = 0 (``steps_towards_zero``) inside each point's trust region and box.

    Parameters
    ----------
    points : ndarray (n, n_vars)
    errors : ndarray (n, 2)
    jacobians : ndarray (n, 2, n_vars)
        d(e1, e2)/dx in parameter units.
    boxes : ndarray (n, n_vars, 2)
    radii : ndarray (n,)
        Trust regions, in box widths about each point.

    Returns
    -------
    numpy.ndarray (n, n_vars)
    """
    width = boxes[..., 1] - boxes[..., 0]
    trust = np.stack([np.maximum(boxes[..., 0], points - radii[:, None] * width),
                      np.minimum(boxes[..., 1], points + radii[:, None] * width)], axis=-1)
    trust_width = np.where(trust[..., 1] > trust[..., 0], trust[..., 1] - trust[..., 0], 1.0)
    return steps_towards_zero(points, errors, jacobians * trust_width[:, None, :], trust)


#: Problems per linear program of ``least_absolute_steps`` (HiGHS solves a block-diagonal
#: program of a few hundred small ones fastest).
LP_CHUNK = 250


def least_absolute_steps(errors, jacobians, lower, upper):
    """Steps d in [lower, upper] minimising |e1 + J1 d| + |e2 + J2 d|, for many problems at once.

    Each problem is the linear program min t1 + t2 subject to
    -t_i <= e_i + J_i d <= t_i and lower <= d <= upper; the problems of a
    chunk of ``LP_CHUNK`` are stacked into one block-diagonal sparse program and
    solved by HiGHS (``scipy.optimize.linprog``), whose simplex returns an
    exact vertex solution of each block.  The cost grows like the number of
    variables, not like the number of vertices (which is exponential in it).

    Parameters
    ----------
    errors : ndarray (m, 2)
    jacobians : ndarray (m, 2, n)
    lower, upper : ndarray (m, n)
        Bounds of the steps (lower <= 0 <= upper).

    Returns
    -------
    numpy.ndarray (m, n)
        The best step of each problem (the zero step where the solver fails or
        is not better).
    """
    errors, jacobians = np.asarray(errors, dtype=float), np.asarray(jacobians, dtype=float)
    m, n = np.shape(lower)
    best = np.zeros((m, n))
    for start in range(0, m, LP_CHUNK):
        part = slice(start, min(start + LP_CHUNK, m))
        best[part] = _least_absolute_block(errors[part], jacobians[part], np.asarray(lower, dtype=float)[part],
                                           np.asarray(upper, dtype=float)[part])
    value = np.abs(errors + np.einsum("mij,mj->mi", jacobians, best)).sum(axis=1)
    return np.where((value <= np.abs(errors).sum(axis=1))[:, None], best, 0.0)


def _least_absolute_block(errors, jacobians, lower, upper):
    """``least_absolute_steps`` of a few hundred problems as one block-diagonal linear program."""
    m, n = lower.shape
    n_columns = n + 2  # d, then t1, t2
    row = np.arange(m)[:, None] * 4
    column = np.arange(m)[:, None] * n_columns
    rows, columns, values = [], [], []
    for i in range(2):
        for sign, offset in ((1.0, 0), (-1.0, 2)):  # +(e_i + J_i d) <= t_i, then -(e_i + J_i d) <= t_i
            rows += [np.repeat(row + offset + i, n, axis=1).ravel(), (row + offset + i).ravel()]
            columns += [(column + np.arange(n)[None, :]).ravel(), (column + n + i).ravel()]
            values += [sign * jacobians[:, i, :].ravel(), np.full(m, -1.0)]
    matrix = scipy.sparse.csr_matrix((np.concatenate(values), (np.concatenate(rows), np.concatenate(columns))),
                                     shape=(4 * m, n_columns * m))
    right = np.column_stack([-errors[:, 0], -errors[:, 1], errors[:, 0], errors[:, 1]]).ravel()
    cost = np.tile(np.r_[np.zeros(n), 1.0, 1.0], m)
    bounds = np.column_stack([np.column_stack([lower, np.zeros((m, 2))]).ravel(),
                              np.column_stack([upper, np.full((m, 2), np.inf)]).ravel()])
    found = scipy.optimize.linprog(cost, A_ub=matrix, b_ub=right, bounds=bounds, method="highs")
    if found.status != 0 or found.x is None:
        return np.zeros((m, n))
    return np.clip(found.x.reshape(m, n_columns)[:, :n], lower, upper)


def steps_towards_zero(points, errors, jacobians, box):
    """Next iterates towards e = 0 from ``points`` (n, n_vars), Jacobians in box-width units.

    The minimum-norm solution of e + J d = 0 where it stays in the box, the
    least-absolute-value step inside the box (``least_absolute_steps``)
    elsewhere.  ``box`` is (n_vars, 2), or (n, n_vars, 2): one box per point.
    """
    lower, upper = np.broadcast_to(box[..., 0], points.shape), np.broadcast_to(box[..., 1], points.shape)
    width = np.where(upper > lower, upper - lower, 1.0)
    normal = np.einsum("nij,nkj->nik", jacobians, jacobians)
    solvable = np.abs(np.linalg.det(normal)) > 1e-300
    steps = np.zeros(points.shape)
    steps[solvable] = -np.einsum("nij,ni->nj", jacobians[solvable], np.linalg.solve(
        normal[solvable], errors[solvable][..., None])[..., 0])
    candidates = points + steps * width
    outside = np.flatnonzero(~(solvable & np.all((candidates >= lower) & (candidates <= upper), axis=1)))
    if outside.size:
        steps = least_absolute_steps(errors[outside], jacobians[outside],
                                     (lower[outside] - points[outside]) / width[outside],
                                     (upper[outside] - points[outside]) / width[outside])
        candidates[outside] = points[outside] + steps * width[outside]
    return np.clip(candidates, lower, upper)
