"""Exact forward sensitivities of the closed-loop outputs to plant parameters.

One run gives, for one plant vector, the outputs y(t_k) at every instant and
their derivatives with respect to chosen parameters, by forward-mode automatic
differentiation through the RK4 roll-out (no finite differences).
"""

from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np

from generated import fivebar
from uncertainty.compiled import NativeFunction


@lru_cache(maxsize=8)
def sensitivity_function(n_steps, n_directions, friction_only=False):
    """The compiled ``generated.fivebar.rk4_sensitivity_rollout``."""
    return NativeFunction(fivebar.rk4_sensitivity_rollout(n_steps, n_directions, friction_only))


def output_sensitivities(simulator, plants, indices):
    """Outputs and their derivatives with respect to the parameters ``indices``.

    Parameters
    ----------
    simulator : uncertainty.simulate.Simulator
    plants : ndarray (n_points, n_parameters)
    indices : sequence of int
        Parameters to differentiate with respect to.  When they are friction
        parameters only and the plants equal the model elsewhere, the
        friction-only roll-out is differentiated (exact in that case).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        y of shape (n_points, n_instants, 6) and dy/dx of shape
        (n_points, n_instants, 6, len(indices)).
    """
    plants = np.atleast_2d(plants)
    n = simulator.settings.n_steps
    directions = np.zeros((fivebar.N_PARAMETERS, len(indices)), order="F")
    for j, index in enumerate(indices):
        directions[index, j] = 1.0
    friction = set(fivebar.FRICTION_INDICES)
    friction_only = set(indices) <= friction and simulator.friction_only(plants)
    function = sensitivity_function(n, len(indices), friction_only)  # built before the threads start
    x0, r, p_model, s, dt = simulator._shared
    y_all = np.empty((len(plants), n + 1, 6))
    dy_all = np.empty((len(plants), n + 1, 6, len(indices)))

    def work(i):
        y, dy = function(x0, r, np.ascontiguousarray(plants[i]), p_model, s, dt, directions)
        y_all[i] = y.T
        # Column k of dy is the 6 x n_directions derivative at instant k, stacked column by column.
        dy_all[i] = dy.reshape(len(indices), 6, n + 1).transpose(2, 1, 0)

    with ThreadPoolExecutor(min(simulator.n_threads, len(plants))) as pool:
        list(pool.map(work, range(len(plants))))
    return y_all, dy_all
