"""Exact forward sensitivities of the closed-loop outputs to plant parameters.

One run gives, for one plant vector, the outputs y(t_k) at every instant and
their derivatives with respect to chosen parameters, by forward-mode automatic
differentiation through the RK4 roll-out (no finite differences).  The runs
are the lane-vectorised kernels of ``uncertainty.lanes``;
``sensitivity_function`` keeps the scalar compiled roll-out for comparisons.
"""

from functools import lru_cache

import numpy as np

from generated import fivebar
from uncertainty import lanes, validity
from uncertainty.compiled import NativeFunction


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

    Raises
    ------
    uncertainty.validity.PlantError
        Before any run, for a plant that is not physically admissible
        (``Simulator.check_plants``); after the runs, as
        ``uncertainty.validity.NonFiniteError``, for one whose outputs or
        sensitivities hold a NaN or an infinite number.
    """
    plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
    simulator.check_plants(plants)
    n, m = simulator.settings.n_steps, len(indices)
    directions = np.zeros((fivebar.N_PARAMETERS, m), order="F")
    for j, index in enumerate(indices):
        directions[index, j] = 1.0
    friction_only = simulator.friction_only_rows(plants) & (set(indices) <= set(fivebar.FRICTION_INDICES))
    x0, r, p_model, s, dt = simulator._shared
    # The kernels write each time series contiguously: per instant the derivative row by row.
    y_all = np.empty((len(plants), 6, n + 1))
    dy_rows = np.empty((len(plants), 6 * m, n + 1)) if m else None
    calls = []
    for variant in (True, False):
        rows = np.flatnonzero(friction_only == variant)
        if rows.size:  # the kernel is loaded (or built) before the threads start
            calls += lanes.sensitivity_kernel(m, variant).blocks(rows, x0, r, plants, p_model, s, dt, directions,
                                                                  None, y_all, dy_rows)
    lanes.run_blocks(calls, simulator.n_threads)
    derivatives = tuple(f"d{output}/d{fivebar.PARAMETERS[index]}" for output in fivebar.OUTPUTS for index in indices)
    qd = simulator.reference[0:2, ::2]
    validity.check_finite(plants, simulator.times, simulator.model_parameters,
                          ((fivebar.OUTPUTS, y_all),) + (((derivatives, dy_rows),) if m else ()),
                          joint_angles=lambda i: qd - y_all[i, 0:2], margin=simulator.settings.singularity_margin)
    dy_all = dy_rows.reshape(len(plants), 6, m, n + 1).transpose(0, 3, 1, 2) if m else \
        np.empty((len(plants), n + 1, 6, 0))
    return y_all.transpose(0, 2, 1), dy_all
