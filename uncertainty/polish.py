"""IPOPT polish of one bound: max or min of an output at one instant over a box.

The problems are built once per study with CasADi's ``nlpsol('ipopt')`` on the
RK4 roll-out, with exact gradients by automatic differentiation (the Hessian
by IPOPT's limited-memory approximation).  Which output and instant is chosen
by a parameter: a selection vector over the flattened outputs, so one solver
serves every instant.

The absolute values of e_sum = |e1| + |e2| are handled smoothly: a maximum is
polished on the smooth branch s1 e1 + s2 e2 of the incumbent's signs; a
minimum by the epigraph min t1 + t2 subject to -t_i <= e_i <= t_i.
"""

import casadi as ca
import numpy as np

from generated import fivebar

OUTPUT_ROWS = {"e1": 0, "e2": 1, "xp": 2, "yp": 3}
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                 "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-10,
                 "ipopt.acceptable_tol": 1e-8, "ipopt.max_iter": 60}


class BoundPolisher:
    """IPOPT problems over the uncertain parameters of one simulator.

    Parameters
    ----------
    simulator : uncertainty.simulate.Simulator
    base_plant : ndarray (n_parameters,)
        Values of the parameters that are not uncertain.
    indices : sequence of int
        Indices of the uncertain parameters (the optimisation variables).
    """

    def __init__(self, simulator, base_plant, indices):
        self.simulator = simulator
        self.indices = list(indices)
        self.base_plant = np.asarray(base_plant, dtype=float)
        n_instants = simulator.settings.n_steps + 1
        self.n_instants = n_instants
        x = ca.MX.sym("x", len(self.indices))
        plant = ca.MX(ca.DM(self.base_plant))
        for j, index in enumerate(self.indices):
            plant[index] = x[j]
        rollout = fivebar.rk4_rollout(simulator.settings.n_steps)
        _, y = rollout(simulator.initial_state, simulator.reference, plant, simulator.model_parameters,
                       simulator.control_vector, simulator.settings.dt)
        flat = ca.vec(y)
        weights = ca.MX.sym("w", flat.shape[0])
        self._linear = ca.nlpsol("polish_linear", "ipopt", {"x": x, "p": weights, "f": -ca.dot(weights, flat)},
                                 IPOPT_OPTIONS)
        w1, w2 = ca.MX.sym("w1", flat.shape[0]), ca.MX.sym("w2", flat.shape[0])
        t = ca.MX.sym("t", 2)
        e1, e2 = ca.dot(w1, flat), ca.dot(w2, flat)
        self._epigraph = ca.nlpsol(
            "polish_epigraph", "ipopt",
            {"x": ca.vertcat(x, t), "p": ca.vertcat(w1, w2), "f": t[0] + t[1],
             "g": ca.vertcat(t[0] - e1, t[0] + e1, t[1] - e2, t[1] + e2)}, IPOPT_OPTIONS)

    def _selector(self, row, instant, sign=1.0):
        w = np.zeros(6 * self.n_instants)
        w[instant * 6 + row] = sign
        return w

    def plant(self, x):
        """The full plant vector for values ``x`` of the uncertain parameters."""
        plant = self.base_plant.copy()
        plant[self.indices] = x
        return plant

    def polish(self, output, direction, instant, box, start, incumbent_e=None):
        """Run IPOPT from ``start``; return the candidate point (inside the box) and IPOPT's status.

        Parameters
        ----------
        output : {"e1", "e2", "xp", "yp", "e_sum"}
        direction : {1, -1}
            1 for the maximum, -1 for the minimum.
        instant : int
        box : ndarray (n_vars, 2)
        start : ndarray (n_vars,)
        incumbent_e : ndarray (2,), optional
            e1, e2 at ``start`` (the signs of the branch to polish a maximum of e_sum on).

        Returns
        -------
        (numpy.ndarray, str)
            The point, clipped to the box against IPOPT's bound relaxation, and the return status.
        """
        lbx, ubx = box[:, 0], box[:, 1]
        if output == "e_sum" and direction < 0:
            e_start = np.abs(incumbent_e) if incumbent_e is not None else np.zeros(2)
            weights = np.concatenate([self._selector(0, instant), self._selector(1, instant)])
            solution = self._epigraph(x0=np.concatenate([start, e_start]), p=weights,
                                      lbx=np.concatenate([lbx, [0.0, 0.0]]), ubx=np.concatenate([ubx, [np.inf] * 2]),
                                      lbg=0.0, ubg=np.inf)
            status = self._epigraph.stats()["return_status"]
            x = np.asarray(solution["x"]).ravel()[: len(self.indices)]
        else:
            if output == "e_sum":
                signs = np.where(np.asarray(incumbent_e) >= 0, 1.0, -1.0)
                weights = signs[0] * self._selector(0, instant) + signs[1] * self._selector(1, instant)
            else:
                weights = self._selector(OUTPUT_ROWS[output], instant)
            solution = self._linear(x0=start, p=direction * weights, lbx=lbx, ubx=ubx)
            status = self._linear.stats()["return_status"]
            x = np.asarray(solution["x"]).ravel()
        return np.clip(x, lbx, ubx), status
