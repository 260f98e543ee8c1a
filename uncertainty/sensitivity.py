"""Exact forward sensitivities of the closed-loop outputs to plant parameters.

One run gives, for one plant vector, the outputs y(t_k) at every instant and
their derivatives with respect to chosen parameters, by forward-mode automatic
differentiation through the RK4 roll-out (no finite differences).
"""

from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import casadi as ca
import numpy as np

from generated import fivebar
from uncertainty.compiled import NativeFunction


@lru_cache(maxsize=8)
def sensitivity_function(n_steps, n_directions, friction_only=False):
    """Compiled ``(x0, r, p_plant, p_model, s, dt, directions) -> (y, dy)``.

    ``directions`` is n_parameters x n_directions; ``dy`` is 6 x (n_instants *
    n_directions), the directional derivatives stacked horizontally.
    """
    rollout = fivebar.rk4_rollout(n_steps, friction_only)
    x0, p_plant = ca.MX.sym("x0", 6), ca.MX.sym("p_plant", fivebar.N_PARAMETERS)
    p_model, s, dt = ca.MX.sym("p_model", fivebar.N_PARAMETERS), ca.MX.sym("s", 5), ca.MX.sym("dt")
    r = ca.MX.sym("r", 6, 2 * n_steps + 1)
    directions = ca.MX.sym("directions", fivebar.N_PARAMETERS, n_directions)
    _, y = rollout(x0, r, p_plant, p_model, s, dt)
    dy = ca.jtimes(y, p_plant, directions)
    name = f"sensitivity_{'friction_' if friction_only else ''}{n_steps}_{n_directions}"
    function = ca.Function(name, [x0, r, p_plant, p_model, s, dt, directions],
                           [y, dy])
    return NativeFunction(function)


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
    function = sensitivity_function(n, len(indices), friction_only)
    x0, r, p_model, s, dt = simulator._shared
    y_all = np.empty((len(plants), n + 1, 6))
    dy_all = np.empty((len(plants), n + 1, 6, len(indices)))

    def work(i):
        y, dy = function(x0, r, np.ascontiguousarray(plants[i]), p_model, s, dt, directions)
        y_all[i] = y.T
        # dy is 6 x (n_instants * n_directions), one block of columns per direction.
        dy_all[i] = dy.reshape(6, n + 1, len(indices), order="F").transpose(1, 0, 2)

    with ThreadPoolExecutor(min(simulator.n_threads, len(plants))) as pool:
        list(pool.map(work, range(len(plants))))
    return y_all, dy_all
