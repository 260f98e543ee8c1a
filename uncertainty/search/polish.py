"""IPOPT polish of one bound: max or min of an output at one instant over a box.

The problems are built once per study with CasADi's ``nlpsol('ipopt')`` on the
compiled RK4 roll-out, with exact gradients by automatic differentiation (the
Hessian by IPOPT's limited-memory approximation).  Which output and instant is
chosen by parameters: two selection vectors over the flattened outputs, so one
solver serves every instant and output.

The absolute values of e_sum = |e1| + |e2| are handled smoothly: a maximum is
polished on the smooth branch s1 e1 + s2 e2 of the incumbent's signs; a minimum
by the epigraph min t1 + t2 subject to -t_i <= e_i <= t_i.
"""

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from generated import fivebar
from uncertainty.search.lockstep import LastPoint
from uncertainty.simulation.compiled import compile_function
from uncertainty.simulation.simulate import output_columns

#: The compiler's options for the polish's library (specialised to the scenario, so every scenario that
#: polishes compiles one): -Og compiles the paper preset's in 3.3 s instead of -O2's 4.6 s, the
#: pick-and-place example's in 4.2 s instead of 6.9 s, with the same bits (no fast math, no contraction);
#: an evaluation of the objective and its gradient took 1.0 to 1.13 times as long.
POLISH_FLAGS = ("-Og", "-fPIC", "-shared")
#: Rows of the roll-out outputs that the polish can select.
OUTPUT_ROWS = {"e1": 0, "e2": 1, "xp": 2, "yp": 3, "tau1": 4, "tau2": 5}
#: The outputs whose polish needs the library of the torques; without them it differentiates the first
#: ``ERROR_AND_POSITION_ROWS`` (errors and position), the smaller library (``polished_rows``).
TORQUE_ROWS = ("tau1", "tau2")
ERROR_AND_POSITION_ROWS = 4
#: In the torques' library, after the six outputs: the velocity of the active joint whose Coulomb compensation
#: each torque holds (the states theta_a1', theta_a2'), for the polish on one side of its reversal
#: (``BoundPolisher.polish_on_side``).
VELOCITY_ROWS = {"tau1": 6, "tau2": 7}
TORQUE_LIBRARY_ROWS = len(OUTPUT_ROWS) + len(VELOCITY_ROWS)
#: Position of the active joints' velocities in the roll-out's state (theta_a1, theta_a2, theta_a1', theta_a2',
#: z1, z2).
VELOCITY_STATES = slice(2, 4)
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                 "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-9,
                 "ipopt.acceptable_tol": 1e-7, "ipopt.acceptable_iter": 5, "ipopt.max_iter": 50,
                 "ipopt.mu_strategy": "adaptive"}
#: IPOPT stops when this many iterates (its first, the pushed start, included) have passed and none of them
#: has beaten the start (the incumbent).  Its interior-point start is pushed off the box's bounds, where
#: incumbents mostly sit, so a run that has not regained the incumbent by then has left its basin and
#: converges, if at all, on a lower local optimum: on the paper preset with ``substeps = "auto"`` such a run
#: took the whole ``max_iter`` (2.2 s) creeping from 0.3895 to 0.3895 of the width, below the incumbent's
#: 0.4030.  Each iterate costs a roll-out.
STALL_ITERATIONS = 10


#: The polish on one side of a reversal (``BoundPolisher.polish_on_side``): SLSQP's iterations and tolerance on
#: the objective (the torque over its envelope width).
ON_SIDE_ITERATIONS = 50
ON_SIDE_TOLERANCE = 1e-10

#: Position of the objective among the iteration callback's inputs (``casadi.nlpsol_out()``).
OBJECTIVE = ca.nlpsol_out().index("f")


class StallStop(ca.Callback):
    """IPOPT's iteration callback: stop after ``STALL_ITERATIONS`` iterates none of which beat the start.

    ``start_objective`` is set before each solve (the objective IPOPT minimises, at the incumbent); the
    callback sees every iterate's objective.  For the epigraph problem (t1 + t2 with t_i >= |e_i| only at
    feasible iterates) an infeasible iterate may look better than it is, which only makes the stop later.
    """

    def __init__(self, name, n_x, n_g, n_p):
        ca.Callback.__init__(self)
        self._sizes = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": n_p}
        self.start_objective = np.inf
        self.iterations = 0
        self.best = np.inf
        self.stalled = False
        self.construct(name, {})

    def reset(self, start_objective):
        """Arm the callback for a solve from a start of objective ``start_objective``."""
        self.start_objective, self.iterations, self.best, self.stalled = float(start_objective), 0, np.inf, False

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        self.best = min(self.best, float(arg[OBJECTIVE]))
        self.iterations += 1
        self.stalled = self.iterations >= STALL_ITERATIONS and not self.best < self.start_objective
        return [1 if self.stalled else 0]


def polished_rows(outputs):
    """How many rows a polish of ``outputs`` selects from: 8 with a torque (the six outputs and the two joint
    velocities, ``VELOCITY_ROWS``), else 4 (errors and position)."""
    with_torques = outputs is not None and set(outputs) & set(TORQUE_ROWS)
    return TORQUE_LIBRARY_ROWS if with_torques else ERROR_AND_POSITION_ROWS


def selected_outputs(simulator, base_plant, indices, n_rows=ERROR_AND_POSITION_ROWS):
    """The roll-out the polish differentiates: (x, selection, r_k, horizon) -> selection^T (n_rows rows).

    ``x`` are the values of the parameters ``indices`` (the others those of
    ``base_plant``); the rows are those of one instant k, from the state after
    ``horizon`` steps (``generated.fivebar.horizon_rollout``: the steps past k are
    held and cost next to nothing) and the reference ``r_k`` there: the first
    ``n_rows`` outputs (e1, e2, x_P, y_P), or with ``n_rows = 8``
    (``TORQUE_LIBRARY_ROWS``) all six outputs and the two active joints'
    velocities (``VELOCITY_ROWS``).  ``selection`` (n_rows x 2) holds two
    weightings of them.  Its library (with its Jacobian) is what `BoundPolisher`
    compiles.
    """
    indices = list(indices)
    base_plant = np.asarray(base_plant, dtype=float)
    variant = str(simulator.variant_rows(base_plant[None], indices)[0])
    n_steps = simulator.settings.n_steps
    x = ca.MX.sym("x", len(indices))
    plant = ca.MX(ca.DM(base_plant))
    for j, index in enumerate(indices):
        plant[index] = x[j]
    rollout = fivebar.horizon_rollout(n_steps, variant, simulator.substeps)
    horizon, r_k = ca.MX.sym("horizon"), ca.MX.sym("r_k", 6)
    state = rollout(simulator.initial_state, simulator.reference, plant, simulator.model_parameters,
                    simulator.control_vector, simulator.settings.dt, horizon)
    y = fivebar.LAW_OUTPUTS[fivebar.split_variant(variant)[0]](state, r_k, plant, simulator.model_parameters,
                                                                simulator.control_vector)
    if n_rows not in (ERROR_AND_POSITION_ROWS, TORQUE_LIBRARY_ROWS):
        raise ValueError(f"n_rows: {ERROR_AND_POSITION_ROWS} or {TORQUE_LIBRARY_ROWS}, got {n_rows!r}")
    rows = y[0:n_rows] if n_rows == ERROR_AND_POSITION_ROWS else ca.vertcat(y, state[VELOCITY_STATES])
    selection = ca.MX.sym("selection", n_rows, 2)
    name = f"polish_outputs_{rollout.name().removeprefix('horizon_rollout_')}_{len(indices)}"
    name += "" if n_rows == ERROR_AND_POSITION_ROWS else f"_rows{n_rows}"
    return ca.Function(name, [x, selection, r_k, horizon], [ca.mtimes(selection.T, rows)])


class BoundPolisher:
    """IPOPT problems over the uncertain parameters of one simulator.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    base_plant : ndarray (n_parameters,)
        Values of the parameters that are not uncertain.
    indices : sequence of int
        Indices of the uncertain parameters (the optimisation variables).
    outputs : sequence of str, optional
        The outputs it will polish (``polished_rows``); default those without the torques.
    """

    def __init__(self, simulator, base_plant, indices, outputs=None):
        self.indices = list(indices)
        self.base_plant = np.asarray(base_plant, dtype=float)
        self.n_rows = polished_rows(outputs)
        picked = compile_function(selected_outputs(simulator, self.base_plant, self.indices, self.n_rows),
                                  with_jacobian=True, flags=POLISH_FLAGS)
        # IPOPT works in the unit box u in [0, 1]^n (x = lower + u * width) on the
        # objective divided by the output's envelope width: unscaled, an objective
        # of 1e-3 rad under IPOPT's first barrier term (mu = 0.1) stays at the
        # centre of the box for dozens of iterations.
        n_vars = len(self.indices)
        u, lower, width = ca.MX.sym("u", n_vars), ca.MX.sym("lower", n_vars), ca.MX.sym("width", n_vars)
        inverse_scale, horizon, r_k = ca.MX.sym("inverse_scale"), ca.MX.sym("horizon"), ca.MX.sym("r_k", 6)
        w = ca.MX.sym("w", self.n_rows, 2)
        values = picked(lower + u * width, w, r_k, horizon) * inverse_scale
        parameters = ca.vertcat(ca.vec(w), lower, width, inverse_scale, r_k, horizon)
        self._horizons = np.concatenate([[0], np.cumsum(simulator.substeps)])  # steps up to each instant
        self._references = simulator.reference[:, output_columns(simulator.substeps)]  # r at each instant
        self._linear_stop = StallStop("polish_linear_stop", n_vars, 0, parameters.numel())
        self._linear = ca.nlpsol("polish_linear", "ipopt", {"x": u, "p": parameters, "f": -values[0]},
                                 {**IPOPT_OPTIONS, "iteration_callback": self._linear_stop})
        t = ca.MX.sym("t", 2)
        self._epigraph_stop = StallStop("polish_epigraph_stop", n_vars + 2, 4, parameters.numel())
        self._epigraph = ca.nlpsol(
            "polish_epigraph", "ipopt",
            {"x": ca.vertcat(u, t), "p": parameters, "f": t[0] + t[1],
             "g": ca.vertcat(t[0] - values[0], t[0] + values[0], t[1] - values[1], t[1] + values[1])},
            {**IPOPT_OPTIONS, "iteration_callback": self._epigraph_stop})
        self._on_side = None
        if self.n_rows == TORQUE_LIBRARY_ROWS:
            # Apart: SLSQP's line search asks for values alone, its iterates for the Jacobian too.
            self._on_side = (ca.Function("polish_on_side", [u, parameters], [values]),
                             ca.Function("polish_on_side_jacobian", [u, parameters], [ca.jacobian(values, u)]))

    def _selection(self, pairs):
        """Selection matrix (n_rows, 2) of one instant's outputs from {column: [(row, weight), ...]}."""
        w = np.zeros((self.n_rows, 2))
        for column, entries in pairs.items():
            for row, weight in entries:
                w[row, column] = weight
        return w.ravel(order="F")

    def _unit_problem(self, box, start, scale, instant):
        """The box's ends and widths, ``start`` in the unit box, and the problem's parameters after the weights.

        Returns (lbx, ubx, width, start_unit, scaling): a degenerate interval gets width 1 (its unit
        coordinate is held at 0); ``scaling`` is (lower, width, 1 / scale, r_k, horizon) at ``instant``.
        """
        lbx, ubx = box[:, 0], box[:, 1]
        width = np.where(ubx > lbx, ubx - lbx, 1.0)
        start_unit = np.clip((start - lbx) / width, 0.0, 1.0)
        scaling = np.concatenate([lbx, width, [1.0 / scale], self._references[:, instant],
                                  [float(self._horizons[instant])]])
        return lbx, ubx, width, start_unit, scaling

    def plant(self, x):
        """The full plant vector for values ``x`` of the uncertain parameters."""
        plant = self.base_plant.copy()
        plant[self.indices] = x
        return plant

    def polish(self, output, direction, instant, box, start, e_start, scale=1.0, start_value=None):
        """Run IPOPT from ``start``; return the candidate point and IPOPT's status.

        Parameters
        ----------
        output : {"e1", "e2", "xp", "yp", "e_sum", "tau1", "tau2"}
            A torque only if the polisher was built for its ``outputs``.
        direction : {1, -1}
            1 for the maximum, -1 for the minimum.
        instant : int
        box : ndarray (n_vars, 2)
        start : ndarray (n_vars,)
        e_start : ndarray (2,)
            e1, e2 at ``start`` (for e_sum: the branch of a maximum, the start of the epigraph).
        scale : float
            Typical size of the output (its envelope width): IPOPT sees the output divided by it.
        start_value : float, optional
            The output at ``start`` (the bound being polished): IPOPT stops after ``STALL_ITERATIONS``
            iterations none of which beat it (``StallStop``).  None: it runs to its own criteria.

        Returns
        -------
        (numpy.ndarray or None, str)
            The point, clipped to the box against IPOPT's bound relaxation, and IPOPT's return status; or
            (None, "stalled") when ``StallStop`` ended the run (its iterate is no candidate for the bound).
        """
        lbx, ubx, width, start_unit, scaling = self._unit_problem(box, start, scale, instant)
        zero, one = np.zeros(len(start)), np.where(ubx > lbx, 1.0, 0.0)
        if output == "e_sum" and direction < 0:
            weights = self._selection({0: [(0, 1.0)], 1: [(1, 1.0)]})
            self._epigraph_stop.reset(np.inf if start_value is None else start_value / scale)
            solution = self._epigraph(x0=np.concatenate([start_unit, np.abs(e_start) / scale]),
                                      p=np.concatenate([weights, scaling]),
                                      lbx=np.concatenate([zero, [0.0, 0.0]]),
                                      ubx=np.concatenate([one, [np.inf, np.inf]]), lbg=0.0, ubg=np.inf)
            status = "stalled" if self._epigraph_stop.stalled else self._epigraph.stats()["return_status"]
            u = np.asarray(solution["x"]).ravel()[: len(self.indices)]
        else:
            if output == "e_sum":
                signs = np.where(np.asarray(e_start) >= 0, 1.0, -1.0)
                entries = [(0, signs[0]), (1, signs[1])]
            else:
                if OUTPUT_ROWS[output] >= self.n_rows:
                    raise ValueError(f"output {output!r}: this polisher was built without the torques "
                                     f"(BoundPolisher(..., outputs=...))")
                entries = [(OUTPUT_ROWS[output], 1.0)]
            weights = self._selection({0: [(row, direction * weight) for row, weight in entries]})
            self._linear_stop.reset(np.inf if start_value is None else -direction * start_value / scale)
            solution = self._linear(x0=start_unit, p=np.concatenate([weights, scaling]), lbx=zero, ubx=one)
            status = "stalled" if self._linear_stop.stalled else self._linear.stats()["return_status"]
            u = np.asarray(solution["x"]).ravel()
        if status == "stalled":
            return None, status
        return np.clip(lbx + u * width, lbx, ubx), status

    def polish_on_side(self, output, direction, instant, box, start, scale, velocity_scale):
        """Polish a torque's bound among the plants whose joint has not reversed; return (point, status).

        A torque holds its joint's Coulomb compensation d^ tanh(v / eps), which
        jumps by 2 d^ where the joint velocity v changes sign: along the box the
        bound is a cliff there, and its supremum is the best plant on the cliff's
        favourable side (v >= 0 for a maximum, v <= 0 for a minimum; d^ > 0).
        This polish maximises ``direction * output`` at ``instant`` subject to
        ``direction * v >= 0``, so that no iterate falls off the cliff.

        It is SLSQP (scipy's active-set SQP) on the polish library's values and
        exact Jacobian, not IPOPT: the plants on the favourable side may fill a
        sliver of the box 5e-4 of a parameter's range wide (the pick-and-place
        example under computed torque, tau1 at 0.065 s), and IPOPT's interior
        iterates, pushed off the box's bounds where the incumbents sit, leave it
        and end infeasible, where SLSQP's stay on it from a start on it.

        Parameters
        ----------
        output : {"tau1", "tau2"}
        direction : {1, -1}
        instant : int
        box : ndarray (n_vars, 2)
        start : ndarray (n_vars,)
            Best on the favourable side; from a start off it SLSQP first restores the constraint.
        scale : float
            Typical size of the torque (its envelope width): SLSQP sees it divided by this.
        velocity_scale : float
            Typical size of the velocity near the reversal (the Coulomb smoothing velocity, rad/s): SLSQP sees
            the constraint divided by this.

        Returns
        -------
        (numpy.ndarray, str)
            The point (in the box) and SLSQP's message.  The point may violate the constraint where SLSQP found
            no plant on the side; it is still a plant of the box, simulated like any other.
        """
        self._check_on_side(output)
        weights = self._selection({0: [(OUTPUT_ROWS[output], float(direction))],
                                   1: [(VELOCITY_ROWS[output], direction * scale / velocity_scale)]})
        return self._slsqp(weights, box, start, scale, instant, constrained=True)

    def maximise_velocity(self, output, direction, instant, box, start, velocity_scale, held=None):
        """Maximise ``direction`` times the velocity of the torque's joint at ``instant``; return the point.

        The plants furthest on the favourable side of a reversal (``polish_on_side``)
        lie on the ridge of this velocity across the box: started next to the
        ridge, SLSQP climbs onto it and along it to a local maximum.

        Parameters
        ----------
        output : {"tau1", "tau2"}
            The torque whose joint it is.
        direction : {1, -1}
        instant : int
        box : ndarray (n_vars, 2)
        start : ndarray (n_vars,)
        velocity_scale : float
            Typical size of the velocity near the reversal (rad/s): SLSQP sees the velocity divided by it.
        held : int, optional
            An uncertain variable held at its value in ``start``.

        Returns
        -------
        numpy.ndarray
            The point, in the box.
        """
        self._check_on_side(output)
        weights = self._selection({0: [(VELOCITY_ROWS[output], float(direction))]})
        point, _ = self._slsqp(weights, box, start, velocity_scale, instant, constrained=False, held=held)
        return point

    def velocity_sensitivities(self, output, instant, box, point):
        """The derivatives (n_vars,) of the torque's joint velocity at ``instant`` along the box's unit coordinates.

        Parameters
        ----------
        output : {"tau1", "tau2"}
        instant : int
        box : ndarray (n_vars, 2)
        point : ndarray (n_vars,)

        Returns
        -------
        numpy.ndarray
            d v / d u (rad/s over the whole width of each interval); 0 along a degenerate interval.
        """
        self._check_on_side(output)
        _, ubx, _, point_unit, scaling = self._unit_problem(box, point, 1.0, instant)
        weights = self._selection({0: [(VELOCITY_ROWS[output], 1.0)]})
        jacobian = np.asarray(self._on_side[1](point_unit, np.concatenate([weights, scaling])))[0]
        return np.where(ubx > box[:, 0], jacobian, 0.0)

    def _check_on_side(self, output):
        if self._on_side is None or output not in VELOCITY_ROWS:
            raise ValueError(f"output {output!r}: a polish on one side of a reversal needs a torque "
                             f"({', '.join(VELOCITY_ROWS)}) and a polisher built for the torques "
                             f"(BoundPolisher(..., outputs=...))")

    def _slsqp(self, weights, box, start, scale, instant, constrained, held=None):
        """SLSQP on the torques' library: maximise row 0 of ``weights`` (subject to row 1 >= 0 if ``constrained``).

        Returns the point in the box (variable ``held`` at its start) and SLSQP's message.
        """
        lbx, ubx, width, start_unit, scaling = self._unit_problem(box, start, scale, instant)
        parameters = np.concatenate([weights, scaling])
        value_of, jacobian_of = self._on_side
        values = LastPoint(lambda u: np.asarray(value_of(u, parameters)).ravel())
        jacobians = LastPoint(lambda u: np.asarray(jacobian_of(u, parameters)))
        bounds = [(start_unit[i], start_unit[i]) if i == held else (0.0, 0.0) if fixed else (0.0, 1.0)
                  for i, fixed in enumerate(ubx <= lbx)]
        constraints = ([{"type": "ineq", "fun": lambda u: values(u)[1], "jac": lambda u: jacobians(u)[1]}]
                       if constrained else [])
        solution = minimize(lambda u: -values(u)[0], start_unit, jac=lambda u: -jacobians(u)[0],
                            method="SLSQP", bounds=bounds, constraints=constraints,
                            options={"maxiter": ON_SIDE_ITERATIONS, "ftol": ON_SIDE_TOLERANCE})
        return np.clip(lbx + np.clip(solution.x, 0.0, 1.0) * width, lbx, ubx), str(solution.message)
