"""Exact forward sensitivities of the closed-loop outputs to plant parameters.

One run gives, for one plant vector, the outputs y(t_k) at every instant and
their derivatives with respect to chosen parameters, by forward-mode automatic
differentiation through the RK4 roll-out (no finite differences).  The runs
are the lane-vectorised kernels of ``uncertainty.lanes``;
``sensitivity_function`` keeps the scalar compiled roll-out for comparisons.

A kernel carries a fixed number of directions, and its C grows (and gcc's time
with it, faster than linearly) with that number: 4 directions compile in about
half a minute, 22 in about five.  So at most ``DIRECTIONS_PER_PASS`` directions
go through one kernel; more parameters run in passes over the same kernel,
each pass with the next columns of the direction matrix (an input of the
kernel, not compiled into it), the last one padded with zero columns.  Each
pass repeats the roll-out itself (about a fifth of a pass's cost), and the
kernels compiled never depend on the number of parameters.
"""

from functools import lru_cache

import numpy as np

from generated import fivebar
from uncertainty import lanes
from uncertainty.compiled import NativeFunction

#: Directions per kernel call: more parameters run in passes (compile time independent of their number).
DIRECTIONS_PER_PASS = 4
#: Bytes of derivative output a batch of ``output_sensitivities`` may fill (``points_per_batch``).
BATCH_BYTES = 64 * 2 ** 20


def pass_width(n_directions):
    """Directions per kernel call for ``n_directions`` parameters: all of them up to ``DIRECTIONS_PER_PASS``."""
    return max(1, min(int(n_directions), DIRECTIONS_PER_PASS))


def points_per_batch(n_directions, n_instants, largest=128, smallest=16):
    """Points per batch of sensitivity runs whose derivatives fit in ``BATCH_BYTES`` (between the limits)."""
    per_point = 8 * 6 * max(1, int(n_directions)) * int(n_instants)
    return int(min(largest, max(smallest, BATCH_BYTES // per_point)))


@lru_cache(maxsize=8)
def sensitivity_function(n_steps, n_directions, friction_only=False):
    """The compiled ``generated.fivebar.rk4_sensitivity_rollout`` (scalar, one plant per call)."""
    return NativeFunction(fivebar.rk4_sensitivity_rollout(n_steps, n_directions, friction_only))


def output_sensitivities(simulator, plants, indices):
    """Outputs and their derivatives with respect to the parameters ``indices``.

    Parameters
    ----------
    simulator : uncertainty.simulate.Simulator
    plants : ndarray (n_points, n_parameters)
    indices : sequence of int
        Parameters to differentiate with respect to.  When they are friction
        parameters only, the plants that equal the model elsewhere run the
        friction-only roll-out (exact in that case), the others the general one;
        each plant's result depends on that plant alone.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        y of shape (n_points, n_instants, 6) and dy/dx of shape
        (n_points, n_instants, 6, len(indices)).
    """
    plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
    indices = list(indices)
    n, m = simulator.settings.n_steps, len(indices)
    friction_only = simulator.friction_only_rows(plants) & (set(indices) <= set(fivebar.FRICTION_INDICES))
    # The kernels write each time series contiguously: per instant the derivative row by row.
    y_all = np.empty((len(plants), 6, n + 1))
    if m == 0:
        _run_pass(simulator, plants, friction_only, [], 0, y_all, None)
        return y_all.transpose(0, 2, 1), np.empty((len(plants), n + 1, 6, 0))
    width = pass_width(m)
    dy_rows = np.empty((len(plants), 6 * width, n + 1))
    if width == m:  # one pass: the derivatives are a view of the kernel's output
        _run_pass(simulator, plants, friction_only, indices, width, y_all, dy_rows)
        return y_all.transpose(0, 2, 1), dy_rows.reshape(len(plants), 6, m, n + 1).transpose(0, 3, 1, 2)
    dy_all = np.empty((len(plants), n + 1, 6, m))
    for first in range(0, m, width):
        columns = indices[first:first + width]
        _run_pass(simulator, plants, friction_only, columns, width, y_all, dy_rows)
        dy_all[..., first:first + len(columns)] = \
            dy_rows.reshape(len(plants), 6, width, n + 1).transpose(0, 3, 1, 2)[..., :len(columns)]
    return y_all.transpose(0, 2, 1), dy_all


def _run_pass(simulator, plants, friction_only, columns, width, y_all, dy_rows):
    """One kernel call per block: outputs into ``y_all``, derivatives along ``columns`` into ``dy_rows``.

    The kernel has ``width`` directions; columns beyond ``len(columns)`` are zero.
    """
    directions = np.zeros((fivebar.N_PARAMETERS, width), order="F")
    for j, index in enumerate(columns):
        directions[index, j] = 1.0
    x0, r, p_model, s, dt = simulator._shared
    calls = []
    for variant in (True, False):
        rows = np.flatnonzero(friction_only == variant)
        if rows.size:  # the kernel is loaded (or built) before the threads start
            calls += lanes.sensitivity_kernel(width, variant).blocks(rows, x0, r, plants, p_model, s, dt, directions,
                                                                     None, y_all, dy_rows)
    lanes.run_blocks(calls, simulator.n_threads)
