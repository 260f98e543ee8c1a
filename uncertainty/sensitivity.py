"""Exact forward sensitivities of the closed-loop outputs to plant parameters.

One call gives, for one plant vector, the outputs y(t_k) at every instant and
their derivatives with respect to chosen parameter directions, by forward-mode
automatic differentiation through the RK4 roll-out (no finite differences).
"""

from functools import lru_cache

import casadi as ca
import numpy as np

from generated import fivebar
from uncertainty.compiled import compile_function


@lru_cache(maxsize=8)
def sensitivity_function(n_steps, n_directions):
    """Compiled ``(x0, r, p_plant, p_model, s, dt, directions) -> (y, dy)``.

    ``directions`` is n_parameters x n_directions; ``dy`` is 6 x (n_instants *
    n_directions), the directional derivatives stacked horizontally.
    """
    rollout = fivebar.rk4_rollout(n_steps)
    x0, p_plant = ca.MX.sym("x0", 6), ca.MX.sym("p_plant", fivebar.N_PARAMETERS)
    p_model, s, dt = ca.MX.sym("p_model", fivebar.N_PARAMETERS), ca.MX.sym("s", 5), ca.MX.sym("dt")
    r = ca.MX.sym("r", 6, 2 * n_steps + 1)
    directions = ca.MX.sym("directions", fivebar.N_PARAMETERS, n_directions)
    _, y = rollout(x0, r, p_plant, p_model, s, dt)
    dy = ca.jtimes(y, p_plant, directions)
    function = ca.Function(f"sensitivity_{n_steps}_{n_directions}", [x0, r, p_plant, p_model, s, dt, directions],
                           [y, dy])
    return compile_function(function)


def output_sensitivities(simulator, plant, indices):
    """Outputs and their derivatives with respect to the parameters ``indices``.

    Parameters
    ----------
    simulator : uncertainty.simulate.Simulator
    plant : ndarray (n_parameters,)
    indices : sequence of int
        Parameters to differentiate with respect to.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        y of shape (n_instants, 6) and dy/dx of shape (n_instants, 6, len(indices)).
    """
    n = simulator.settings.n_steps
    directions = np.zeros((fivebar.N_PARAMETERS, len(indices)))
    for j, index in enumerate(indices):
        directions[index, j] = 1.0
    function = sensitivity_function(n, len(indices))
    y, dy = function(simulator.initial_state, simulator.reference, plant, simulator.model_parameters,
                     simulator.control_vector, simulator.settings.dt, directions)
    y = np.asarray(y).T
    dy = np.asarray(dy).reshape(6, len(indices), n + 1).transpose(2, 0, 1)
    return y, dy
