"""Exact forward sensitivities of the closed-loop outputs to plant parameters.

One run gives, for one plant vector, the outputs y(t_k) at every instant and
their derivatives with respect to chosen parameters, by forward-mode automatic
differentiation through the RK4 roll-out (no finite differences).  The runs
are the lane-vectorised kernels of ``uncertainty.simulation.lanes``;
``sensitivity_function`` keeps the scalar compiled roll-out for comparisons.

A kernel carries a fixed number of directions, and its C grows (and gcc's time
with it, faster than linearly) with that number.  So at most
``DIRECTIONS_PER_PASS`` directions go through one pass; more parameters run in
passes, each pass with the next columns of the direction matrix (an input of
the kernel, not compiled into it): full passes of ``DIRECTIONS_PER_PASS`` and,
for the remainder, one pass of that many directions (``pass_widths``).  Each
pass repeats the roll-out itself (about a fifth of a full pass's cost), and the
kernels compiled never carry more than ``DIRECTIONS_PER_PASS`` directions,
whatever the number of parameters; the general variant's passes run kernels of
at most two, one after the other (``uncertainty.simulation.lane_source.KERNEL_DIRECTIONS``),
with the same numbers.
"""

from functools import lru_cache

import numpy as np

from generated import fivebar
from uncertainty.model import validity
from uncertainty.simulation import lanes
from uncertainty.simulation.compiled import NativeFunction

#: Directions per kernel call: more parameters run in passes (compile time independent of their number).
DIRECTIONS_PER_PASS = 4
#: Bytes of derivative output a batch of ``output_sensitivities`` may fill (``points_per_batch``).
BATCH_BYTES = 64 * 2 ** 20


def pass_width(n_directions):
    """Directions of the widest pass for ``n_directions`` parameters: all of them up to ``DIRECTIONS_PER_PASS``."""
    return pass_widths(n_directions)[0]


def pass_widths(n_directions):
    """Directions of each pass for ``n_directions`` parameters: full passes, then the remainder.

    >>> pass_widths(10)
    [4, 4, 2]
    """
    n = max(1, int(n_directions))
    full, remainder = divmod(n, DIRECTIONS_PER_PASS)
    return [DIRECTIONS_PER_PASS] * full + ([remainder] if remainder else [])


def points_per_batch(n_directions, n_instants, largest=128, smallest=16):
    """Points per batch of sensitivity runs whose derivatives fit in ``BATCH_BYTES`` (between the limits)."""
    per_point = 8 * 6 * max(1, int(n_directions)) * int(n_instants)
    return int(min(largest, max(smallest, BATCH_BYTES // per_point)))


@lru_cache(maxsize=8)
def sensitivity_function(n_steps, n_directions, variant="general"):
    """The compiled ``generated.fivebar.rk4_sensitivity_rollout`` (scalar, one plant per call)."""
    return NativeFunction(fivebar.rk4_sensitivity_rollout(n_steps, n_directions, variant))


def output_sensitivities(simulator, plants, indices, horizons=None):
    """Outputs and their derivatives with respect to the parameters ``indices``.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    plants : ndarray (n_points, n_parameters)
    indices : sequence of int
        Parameters to differentiate with respect to.  Each plant runs the
        cheapest roll-out variant that holds these parameters and the ones in
        which it differs from the model (``Simulator.variant_rows``); each
        plant's result depends on that plant alone.
    horizons : ndarray (n_points,) of int, optional
        The last instant each plant's outputs are needed at: its run stops
        there, or later with the other plants of its block of
        ``uncertainty.simulation.lanes.WIDTH`` (blocks are formed in the order of the
        horizons and run to their largest); outputs and derivatives after the
        block's horizon are NaN.  Up to a plant's horizon they equal those of
        a whole run bit for bit.  Default: every run goes to the end.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        y of shape (n_points, n_instants, 6) and dy/dx of shape
        (n_points, n_instants, 6, len(indices)).

    Raises
    ------
    uncertainty.model.validity.PlantError
        Before any run, for a plant that is not physically admissible
        (``Simulator.check_plants``); after the runs, as
        ``uncertainty.model.validity.NonFiniteError``, for one whose outputs or
        sensitivities hold a NaN or an infinite number.
    """
    plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
    simulator.check_plants(plants)
    indices = list(indices)
    n, m = simulator.settings.n_steps, len(indices)
    variants = simulator.variant_rows(plants, indices)
    # The kernels write each time series contiguously: per instant the derivative row by row.
    y_all = np.empty((len(plants), 6, n + 1))
    if horizons is not None:
        horizons = np.minimum(np.asarray(horizons, dtype=np.int64), n)
        if horizons.shape != (len(plants),) or np.any(horizons < 0):
            raise ValueError(f"horizons must be {len(plants)} non-negative instants, got {horizons!r}")
        if horizons.size and horizons.min() == n:
            horizons = None
    if m == 0:
        _run_pass(simulator, plants, variants, [], y_all, None, horizons)
        return y_all.transpose(0, 2, 1), np.empty((len(plants), n + 1, 6, 0))
    if m <= DIRECTIONS_PER_PASS:  # one pass: the derivatives are a view of the kernel's output
        dy_rows = np.empty((len(plants), 6 * m, n + 1))
        _run_pass(simulator, plants, variants, indices, y_all, dy_rows, horizons)
        return y_all.transpose(0, 2, 1), dy_rows.reshape(len(plants), 6, m, n + 1).transpose(0, 3, 1, 2)
    # Laid out like one pass's (each derivative's time series contiguous): a pass's block is copied
    # whole series at a time, and the result is a view, as for one pass.
    dy_all = np.empty((len(plants), 6, m, n + 1))
    first = 0
    for width in pass_widths(m):
        columns = indices[first:first + width]
        dy_rows = np.empty((len(plants), 6 * width, n + 1))
        _run_pass(simulator, plants, variants, columns, y_all, dy_rows, horizons)
        dy_all[:, :, first:first + width, :] = dy_rows.reshape(len(plants), 6, width, n + 1)
        first += width
    return y_all.transpose(0, 2, 1), dy_all.transpose(0, 3, 1, 2)


def _run_pass(simulator, plants, variants, columns, y_all, dy_rows, horizons=None):
    """One kernel call per block: outputs into ``y_all``, derivatives along ``columns`` into ``dy_rows``.

    The kernel has ``len(columns)`` directions (at most ``DIRECTIONS_PER_PASS``).
    With ``horizons``, each block of plants (in the order of their horizons) runs
    to its largest horizon, into arrays of its own, copied into place after.
    """
    width = len(columns)
    directions = np.zeros((fivebar.N_PARAMETERS, width), order="F")
    for j, index in enumerate(columns):
        directions[index, j] = 1.0
    x0, r, p_model, s, dt = simulator._shared
    calls, copies = [], []
    for variant, rows in lanes.variant_groups(variants):
        kernel = lanes.sensitivity_kernel(width, variant)  # loaded (or built) before the threads start
        if horizons is None:
            calls += kernel.blocks(rows, x0, r, plants, p_model, s, dt, directions, None, y_all, dy_rows,
                                   substeps=simulator.substeps)
            continue
        for block, steps in lanes.horizon_blocks(rows, horizons):
            r_block, substeps = simulator.truncated(steps)
            y_block = np.empty((len(block), 6, steps + 1))
            dy_block = np.empty((len(block), dy_rows.shape[1], steps + 1)) if dy_rows is not None else None
            calls += kernel.blocks(np.arange(len(block)), x0, r_block, np.ascontiguousarray(plants[block]), p_model,
                                   s, dt, directions, None, y_block, dy_block, substeps=substeps)
            copies.append((block, steps, y_block, dy_block))
    lanes.run_blocks(calls, simulator.n_threads)
    if horizons is None:
        _check_finite(simulator, plants, np.arange(len(plants)), columns, y_all, dy_rows)
        return
    for block, steps, y_block, dy_block in copies:  # the blocks cover every row
        _check_finite(simulator, plants, block, columns, y_block, dy_block)
        y_all[block, :, :steps + 1] = y_block
        y_all[block, :, steps + 1:] = np.nan
        if dy_block is not None:
            dy_rows[block, :, :steps + 1] = dy_block
            dy_rows[block, :, steps + 1:] = np.nan


def _check_finite(simulator, plants, rows, columns, y, dy):
    """``uncertainty.model.validity.check_finite`` on the runs of ``plants[rows]`` in ``y``, ``dy``.

    (as long as they ran)
    """
    n_instants = y.shape[2]
    derivatives = tuple(f"d{output}/d{fivebar.PARAMETERS[index]}" for output in fivebar.OUTPUTS for index in columns)
    arrays = ((fivebar.OUTPUTS, y),) + (((derivatives, dy),) if dy is not None else ())
    qd = simulator.reference_outputs[0:2, :n_instants]
    validity.check_finite_rows(plants, rows, simulator.times[:n_instants], simulator.model_parameters, arrays,
                               joint_angles=lambda i: qd - y[i, 0:2], margin=simulator.settings.singularity_margin)
