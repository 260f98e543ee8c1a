"""Benchmark of the closed-loop simulation (paper preset: circle, 2 s, RK4 with dt = 1 ms).

Compares, on the same plant vectors (friction v1 v2 d1 d2 within +-5 %):

- ours: ``Simulator.outputs`` (the lane-vectorised native roll-out of
  ``uncertainty.simulation.lanes``, 8 plants per SIMD instruction, called through ctypes,
  which releases the GIL, on a thread pool), with the default threads and
  with 1; it picks the friction-only roll-out, exact here since the plants
  differ from the model in friction only;
- the same batch through the general lane roll-out (plant and model may differ
  in any parameter), forced, on 2 threads and 1;
- the scalar compiled roll-out that ``Simulator`` ran before the lanes
  (``_native_rollout``: ``generated.fivebar.rk4_rollout`` through
  ``uncertainty.simulation.compiled.NativeFunction``, one plant per call), friction-only
  and general, 2 threads and 1;
- a Python loop of ``Simulator.run``;
- the compiled friction-only roll-out loaded by ``casadi.external`` and called
  through CasADi's own ``Function`` call with numpy inputs, per plant (the cost
  of CasADi's DM conversions);
- the generated friction-only roll-out in CasADi's virtual machine (no native code);
- the obvious Python approach: ``scipy.integrate.solve_ivp`` on a closed loop
  written here in numpy, independently of derive/ and generated/ (circle
  intersection, Eq. 7 M and C, constraint Jacobian and bias), at rtol 1e-8 and
  at rtol 1e-6 (pyfuzzy-toolbox's default).  Being adaptive and tight it is also
  a check of ours: its tracking error must agree.

Every method runs on all the plants (nothing is extrapolated).  The notes add
the cost of a forward-sensitivity run (``output_sensitivities``) per plant,
lanes against the scalar ``sensitivity_function``, and the difference from
solve_ivp of our RK4 at half the step (its convergence).
"""

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.integrate import solve_ivp

from bench import Table, best_of
from generated import fivebar
from uncertainty.model.parameters import INDEX, paper_vector
from uncertainty.model.settings import SimulationSettings
from uncertainty.model.trajectory import Circle, reference_function
from uncertainty.simulation import lanes
from uncertainty.simulation.compiled import compile_function
from uncertainty.simulation.sensitivity import output_sensitivities, sensitivity_function
from uncertainty.simulation.simulate import Simulator, _native_rollout

N_TRAJECTORIES = 64
REPEATS = 10
SEED = 20261213
DISPERSION = 0.05
FRICTION = ("v1", "v2", "d1", "d2")
TARGET_MS = 1.0
COULOMB_SMOOTHING = 0.01
OMEGA_R, XI = 70.0, 1.0
GENERAL_THREADS = 2
#: Directions of the sensitivity rows: the paper's friction (friction-only roll-out), and the README's
#: example (a mass and two frictions: the general roll-out).
SENSITIVITY_CASES = (("friction-only", ("v1", "v2", "d1", "d2")), ("general", ("m2_1", "v1", "d1")))
N_SENSITIVITY = 16
IVP_OPTIONS = {"method": "RK45", "rtol": 1e-8, "atol": 1e-10, "dense_output": False}
#: The defaults of pyfuzzy-toolbox's ``FuzzyODESolver`` (RK45, rtol 1e-6, atol 1e-9).
PYFUZZY_IVP_OPTIONS = {"method": "RK45", "rtol": 1e-6, "atol": 1e-9, "dense_output": False}
#: RK4 step of the convergence check (half the preset's).
HALF_STEP = 5e-4


def plant_vectors(n, seed=SEED, dispersion=DISPERSION):
    """Paper parameter vectors whose friction is drawn uniformly within +-``dispersion``.

    Parameters
    ----------
    n : int
        Number of vectors.
    seed : int
        Seed of ``numpy.random.default_rng``.
    dispersion : float
        Relative half-width of the uniform draw (0.05 for +-5 %).

    Returns
    -------
    numpy.ndarray, shape (n, n_parameters)
    """
    rng = np.random.default_rng(seed)
    plants = np.tile(paper_vector(), (n, 1))
    columns = [INDEX[name] for name in FRICTION]
    plants[:, columns] *= rng.uniform(1 - dispersion, 1 + dispersion, (n, len(columns)))
    return plants


def pid_gains(omega_r=OMEGA_R, xi=XI):
    """k_P, k_D, k_I of Eq. 17 (poles of (s + w)(s^2 + 2 xi w s + w^2)).

    Parameters
    ----------
    omega_r, xi : float
        Closed-loop pole (rad/s) and damping.

    Returns
    -------
    tuple of float
        (14700, 210, 343000) for the paper preset.
    """
    return (1 + 2 * xi) * omega_r ** 2, (1 + 2 * xi) * omega_r, omega_r ** 3


class NumpyFiveBar:
    """Reduced dynamics of the five-bar in plain numpy, written from the paper (Eqs. 6-14).

    Joint order q = (qa1, qa2, qp1, qp2), passive angles absolute; P lies below
    the line B1B2 (the preset's working mode).

    Parameters
    ----------
    p : array_like, shape (n_parameters,)
        Parameter vector in the order of ``generated.fivebar.PARAMETERS``.
    """

    def __init__(self, p):
        value = {name: float(p[i]) for name, i in INDEX.items()}
        chains = (1, 2)
        self.proximal = np.array([value[f"l1_{c}"] for c in chains])
        self.distal = np.array([value[f"l2_{c}"] for c in chains])
        self.base = np.array([[value[f"xa_{c}"], 0.0] for c in chains])
        mass_a, mass_b = (np.array([value[f"{k}_{c}"] for c in chains]) for k in ("m1", "m2"))
        com_a, com_b = (np.array([value[f"{k}_{c}"] for c in chains]) for k in ("r1", "r2"))
        self.inertia_a = np.array([value[f"I1_{c}"] for c in chains]) + mass_a * com_a ** 2 \
            + mass_b * self.proximal ** 2
        self.inertia_b = np.array([value[f"I2_{c}"] for c in chains]) + mass_b * com_b ** 2
        self.coupling = mass_b * self.proximal * com_b
        self.viscous = np.array([value["v1"], value["v2"]])
        self.coulomb = np.array([value["d1"], value["d2"]])
        self.lengths = np.concatenate([self.proximal, self.distal])
        self.signs = np.array([1.0, -1.0, 1.0, -1.0])

    def passive_angles(self, qa):
        """Absolute passive angles from the intersection of the distal circles about B1 and B2.

        Parameters
        ----------
        qa : numpy.ndarray, shape (2,)

        Returns
        -------
        numpy.ndarray, shape (2,)
        """
        elbows = self.base + self.proximal[:, None] * np.column_stack([np.cos(qa), np.sin(qa)])
        chord = elbows[1] - elbows[0]
        distance = np.hypot(*chord)
        unit = chord / distance
        along = (self.distal[0] ** 2 - self.distal[1] ** 2 + distance ** 2) / (2 * distance)
        height = np.sqrt(self.distal[0] ** 2 - along ** 2)
        point = elbows[0] + along * unit + height * np.array([unit[1], -unit[0]])
        to_point = point - elbows
        return np.arctan2(to_point[:, 1], to_point[:, 0])

    def mass_matrix(self, q):
        """M of Eq. 7 (4x4)."""
        m = np.diag(np.concatenate([self.inertia_a, self.inertia_b]))
        m[[0, 1], [2, 3]] = m[[2, 3], [0, 1]] = self.coupling * np.cos(q[0:2] - q[2:4])
        return m

    def coriolis_matrix(self, q, dq):
        """C of Eq. 7 (4x4)."""
        c = np.zeros((4, 4))
        s = self.coupling * np.sin(q[0:2] - q[2:4])
        c[[0, 1], [2, 3]] = s * dq[2:4]
        c[[2, 3], [0, 1]] = -s * dq[0:2]
        return c

    def constraint_jacobian(self, q):
        """dh/dq (2x4) of the loop closure h = B1 + l21 u(qp1) - B2 - l22 u(qp2)."""
        return np.vstack([-self.signs * self.lengths * np.sin(q), self.signs * self.lengths * np.cos(q)])

    def constraint_bias(self, q, dq):
        """(d/dt dh/dq) q' (2,)."""
        weighted = self.signs * self.lengths * dq ** 2
        return -np.array([weighted @ np.cos(q), weighted @ np.sin(q)])

    def reduced_terms(self, qa, dqa):
        """M_t = Psi^T M Psi and C_t qa' = Psi^T (M [0; gamma] + C q') of Eq. 14.

        Parameters
        ----------
        qa, dqa : numpy.ndarray, shape (2,)
            Active angles and rates.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            M_t (2x2) and C_t qa' (2,).
        """
        q = np.concatenate([qa, self.passive_angles(qa)])
        jacobian = self.constraint_jacobian(q)
        passive, active = jacobian[:, 2:4], jacobian[:, 0:2]
        j = -np.linalg.solve(passive, active)
        dq = np.concatenate([dqa, j @ dqa])
        gamma = -np.linalg.solve(passive, self.constraint_bias(q, dq))
        psi = np.vstack([np.eye(2), j])
        m = self.mass_matrix(q)
        velocity_terms = psi.T @ (m @ np.concatenate([np.zeros(2), gamma]) + self.coriolis_matrix(q, dq) @ dq)
        return psi.T @ m @ psi, velocity_terms

    def friction(self, dqa, eps=COULOMB_SMOOTHING):
        """f_a = v qa' + d tanh(qa' / eps) (2,)."""
        return self.viscous * dqa + self.coulomb * np.tanh(dqa / eps)


class NumpyClosedLoop:
    """Right-hand side of the closed loop for ``solve_ivp``: plant under computed torque + PID.

    State x = (qa, qa', z) with z the integral of e = qd - qa; no acceleration
    feed-forward (Eq. 17 as printed).

    Parameters
    ----------
    plant, model : array_like, shape (n_parameters,)
        Parameters of the simulated robot and of the controller's model.
    trajectory : uncertainty.model.trajectory.Trajectory
        Path of P; the joint reference comes from its CasADi reference function,
        called once per evaluation.
    """

    def __init__(self, plant, model, trajectory):
        self.plant, self.model = NumpyFiveBar(plant), NumpyFiveBar(model)
        self.reference = reference_function(trajectory, np.asarray(model, dtype=float))
        self.gains = pid_gains()

    def joint_reference(self, t):
        """(qd, qd') at time t (each of shape (2,))."""
        r = np.asarray(self.reference(t)[0]).ravel()
        return r[0:2], r[2:4]

    def __call__(self, t, x):
        qa, dqa, integral = x[0:2], x[2:4], x[4:6]
        qd, dqd = self.joint_reference(t)
        e, de = qd - qa, dqd - dqa
        k_p, k_d, k_i = self.gains
        mass_model, velocity_model = self.model.reduced_terms(qa, dqa)
        tau = mass_model @ (k_p * e + k_d * de + k_i * integral) + velocity_model + self.model.friction(dqa)
        mass_plant, velocity_plant = self.plant.reduced_terms(qa, dqa)
        ddqa = np.linalg.solve(mass_plant, tau - velocity_plant - self.plant.friction(dqa))
        return np.concatenate([dqa, ddqa, e])

    def tracking_error(self, x, times):
        """e = qd - qa at every column of ``x`` (states at ``times``), shape (n, 2)."""
        return np.array([self.joint_reference(t)[0] - state[0:2] for t, state in zip(times, x.T, strict=True)])


def solve_ivp_errors(simulator, plant, options=None):
    """Tracking error of one plant by ``solve_ivp`` on `NumpyClosedLoop`, at the simulator's instants.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
        Gives the trajectory, the model parameters, the initial state and the instants.
    plant : numpy.ndarray, shape (n_parameters,)
    options : dict, optional
        Keywords of ``solve_ivp`` (default `IVP_OPTIONS`).

    Returns
    -------
    (numpy.ndarray, int)
        e of shape (n_instants, 2) and the number of right-hand-side evaluations.
    """
    loop = NumpyClosedLoop(plant, simulator.model_parameters, simulator.trajectory)
    times = simulator.times
    solution = solve_ivp(loop, (times[0], times[-1]), simulator.initial_state, t_eval=times,
                         **(IVP_OPTIONS if options is None else options))
    if not solution.success:
        raise RuntimeError(f"solve_ivp failed: {solution.message}")
    return loop.tracking_error(solution.y, solution.t), solution.nfev


def worst_instant(errors, reference_errors, times):
    """The instant (s) of the largest |difference| between two error histories of shape (n, n_instants, 2)."""
    difference = np.abs(errors - reference_errors).max(axis=(0, 2))
    return float(times[int(np.argmax(difference))])


def _rollout_arguments(simulator, plant):
    """Numpy inputs of a CasADi roll-out call for one plant vector (CasADi converts them to DM)."""
    return (simulator.initial_state, simulator.reference, plant, simulator.model_parameters,
            simulator.control_vector, simulator.settings.dt)


def time_outputs(simulator, plants):
    """Warm up once, then the best of `REPEATS` calls of ``simulator.outputs(plants)``.

    Returns
    -------
    (float, float, numpy.ndarray)
        Warm-up time (s), best time (s) and e of shape (n, n_instants, 2).
    """
    start = time.perf_counter()
    simulator.outputs(plants[:1])
    warm_up = time.perf_counter() - start
    seconds, (_, outputs) = best_of(lambda: simulator.outputs(plants), REPEATS)
    return warm_up, seconds, outputs[:, :, 0:2]


def time_run_loop(simulator, plants):
    """Best of `REPEATS` Python loops of ``simulator.run(plant)``; returns (seconds, e)."""
    seconds, results = best_of(lambda: [simulator.run(plant) for plant in plants], REPEATS)
    return seconds, np.stack([result.e for result in results])


def scalar_outputs(simulator, plants, variant, n_threads=GENERAL_THREADS):
    """Outputs of a batch through the scalar compiled roll-out (one plant per call), as ``Simulator`` ran it
    before the lanes.

    Calls ``_native_rollout(n_steps, variant)`` on the simulator's shared inputs per plant on a
    thread pool.

    Returns
    -------
    numpy.ndarray
        Outputs of shape (n, n_instants, 6).
    """
    rollout = _native_rollout(simulator.settings.n_steps, variant)
    x0, r, p_model, s, dt = simulator._shared
    n_instants = simulator.settings.n_steps + 1
    states = np.empty((len(plants), n_instants, 6))
    outputs = np.empty((len(plants), n_instants, 6))

    def work(i):
        x, y = rollout(x0, r, np.ascontiguousarray(plants[i]), p_model, s, dt)
        states[i], outputs[i] = x.T, y.T

    with ThreadPoolExecutor(n_threads) as pool:
        list(pool.map(work, range(len(plants))))
    return outputs


def lane_outputs(simulator, plants, variant, n_threads=GENERAL_THREADS):
    """Outputs of a batch through one lane roll-out, forced (``Simulator`` picks it per plant).

    Returns
    -------
    numpy.ndarray
        Outputs of shape (n, n_instants, 6).
    """
    plants = np.ascontiguousarray(plants)
    n_instants = simulator.settings.n_steps + 1
    states = np.empty((len(plants), 6, n_instants))  # the kernels' layout: time series contiguous
    outputs = np.empty((len(plants), 6, n_instants))
    x0, r, p_model, s, dt = simulator._shared
    kernel = lanes.rollout_kernel(variant)
    lanes.run_blocks(kernel.blocks(range(len(plants)), x0, r, plants, p_model, s, dt, None, states, outputs),
                     n_threads)
    return outputs.transpose(0, 2, 1)


def time_forced(batch, simulator, plants, variant, n_threads=GENERAL_THREADS):
    """Warm up once, then the best of `REPEATS` calls of ``batch`` (`scalar_outputs` or `lane_outputs`).

    Returns
    -------
    (float, float, numpy.ndarray)
        Warm-up time (s), best time (s) and e of shape (n, n_instants, 2).
    """
    start = time.perf_counter()
    batch(simulator, plants[:1], variant, 1)
    warm_up = time.perf_counter() - start
    seconds, outputs = best_of(lambda: batch(simulator, plants, variant, n_threads), REPEATS)
    return warm_up, seconds, outputs[:, :, 0:2]


def time_sensitivities(simulator, plants, names):
    """ms per plant of a forward-sensitivity run: lanes (``output_sensitivities``) and the scalar function.

    Both on ``simulator.n_threads`` threads, warm-up call first, then the best of `REPEATS`.

    Returns
    -------
    (float, float, float)
        Lanes ms, scalar ms per plant, and the largest |dy| difference relative to the peak |dy|.
    """
    indices = [INDEX[name] for name in names]
    n, m = simulator.settings.n_steps, len(indices)
    variant = "friction" if simulator.friction_only(plants) and set(names) <= set(FRICTION) else "general"
    directions = np.zeros((fivebar.N_PARAMETERS, m), order="F")
    directions[indices, range(m)] = 1.0
    function = sensitivity_function(n, m, variant)
    x0, r, p_model, s, dt = simulator._shared
    dy_scalar = np.empty((len(plants), n + 1, 6, m))

    def scalar():
        def work(i):
            _, dy = function(x0, r, np.ascontiguousarray(plants[i]), p_model, s, dt, directions)
            dy_scalar[i] = dy.reshape(m, 6, n + 1).transpose(2, 1, 0)

        with ThreadPoolExecutor(simulator.n_threads) as pool:
            list(pool.map(work, range(len(plants))))

    output_sensitivities(simulator, plants[:1], indices)
    scalar_s, _ = best_of(scalar, REPEATS)
    lanes_s, (_, dy_lanes) = best_of(lambda: output_sensitivities(simulator, plants, indices), REPEATS)
    difference = np.abs(dy_lanes - dy_scalar).max() / np.abs(dy_scalar).max()
    return 1e3 * lanes_s / len(plants), 1e3 * scalar_s / len(plants), difference


def time_casadi_external(simulator, plants):
    """The compiled friction-only roll-out called through CasADi (``casadi.external``), once per plant.

    Inputs are numpy arrays, so each call converts them to DM and the outputs
    back.  Warm-up call first, then the best of `REPEATS`; returns (seconds, e).
    """
    rollout = compile_function(fivebar.rk4_rollout(simulator.settings.n_steps, "friction"))

    def batch():
        return [np.asarray(rollout(*_rollout_arguments(simulator, plant))[1]).T[:, 0:2]
                for plant in plants]

    rollout(*_rollout_arguments(simulator, plants[0]))
    seconds, errors = best_of(batch, REPEATS)
    return seconds, np.stack(errors)


def time_casadi_vm(simulator, plants):
    """The generated friction-only roll-out in CasADi's virtual machine, once per plant; returns (seconds, e)."""
    rollout = fivebar.rk4_rollout(simulator.settings.n_steps, "friction")
    start = time.perf_counter()
    errors = [np.asarray(rollout(*_rollout_arguments(simulator, plant))[1]).T[:, 0:2] for plant in plants]
    return time.perf_counter() - start, np.stack(errors)


def time_solve_ivp(simulator, plants, options=None):
    """``solve_ivp`` (``options``, default `IVP_OPTIONS`) on the numpy closed loop, once per plant.

    Returns (seconds, e, mean right-hand-side evaluations).
    """
    start = time.perf_counter()
    runs = [solve_ivp_errors(simulator, plant, options) for plant in plants]
    seconds = time.perf_counter() - start
    return seconds, np.stack([e for e, _ in runs]), float(np.mean([n for _, n in runs]))


class _Rows:
    """Collects the measured rows and formats them against the baseline (ours batched)."""

    def __init__(self, table, reference_errors, n_total):
        self.table, self.reference_errors, self.n_total = table, reference_errors, n_total
        self.baseline_ms = None

    def add(self, method, seconds, n_measured, errors, indices):
        """Append one row; the first row added is the baseline.  Returns ms per trajectory."""
        ms = 1e3 * seconds / n_measured
        is_baseline = self.baseline_ms is None
        if is_baseline:
            self.baseline_ms = ms
        mark = "*" if n_measured != self.n_total else ""
        trajectories = f"{n_measured} -> {self.n_total}{mark}" if mark else f"{n_measured}"
        difference = np.abs(errors - self.reference_errors[indices]).max()
        self.table.add_row(method, trajectories, f"{ms * self.n_total / 1e3:.3f}{mark}", f"{ms:.3f}",
                           f"{ms / self.baseline_ms:.2f}", "(reference)" if is_baseline else f"{difference:.1e}")
        return ms


def run():
    """Measure every method in this process and return the table.

    Returns
    -------
    bench.Table
    """
    started = time.perf_counter()
    plants = plant_vectors(N_TRAJECTORIES)
    all_rows = np.arange(N_TRAJECTORIES)
    one_step = SimulationSettings(substeps=1)  # the roll-outs compared are one RK4 step of 1 ms
    simulator = Simulator(Circle(), paper_vector(), settings=one_step)
    single = Simulator(Circle(), paper_vector(), settings=one_step, n_threads=1)
    if not simulator.friction_only(plants):
        raise RuntimeError("the benchmark plants should differ from the model in friction only")

    warm_up, batched_s, reference_errors = time_outputs(simulator, plants)
    _, single_thread_s, single_thread_errors = time_outputs(single, plants)
    general_warm_up, general_s, general_errors = time_forced(lane_outputs, simulator, plants, "general")
    _, general_1_s, general_1_errors = time_forced(lane_outputs, simulator, plants, "general", 1)
    scalar_warm_up, scalar_s, scalar_errors = time_forced(scalar_outputs, simulator, plants, "friction")
    _, scalar_1_s, scalar_1_errors = time_forced(scalar_outputs, simulator, plants, "friction", 1)
    _, scalar_general_s, scalar_general_errors = time_forced(scalar_outputs, simulator, plants, "general")
    _, scalar_general_1_s, scalar_general_1_errors = time_forced(scalar_outputs, simulator, plants, "general", 1)
    loop_s, loop_errors = time_run_loop(simulator, plants)
    external_s, external_errors = time_casadi_external(simulator, plants)
    vm_s, vm_errors = time_casadi_vm(simulator, plants)
    ivp_s, ivp_errors, ivp_evaluations = time_solve_ivp(simulator, plants)
    loose_s, loose_errors, loose_evaluations = time_solve_ivp(simulator, plants, PYFUZZY_IVP_OPTIONS)
    half_step = Simulator(Circle(), paper_vector(), settings=SimulationSettings(dt=HALF_STEP, substeps=1))
    half_step_errors = half_step.outputs(plants)[1][:, ::round(simulator.settings.dt / HALF_STEP), 0:2]
    sensitivities = [(label, names, time_sensitivities(simulator, plants[:N_SENSITIVITY], names))
                     for label, names in SENSITIVITY_CASES]

    table = Table(f"closed-loop simulation: {N_TRAJECTORIES} plants (friction +-{100 * DISPERSION:g} %, seed {SEED}), "
                  f"2-s circle, RK4 dt = {1e3 * simulator.settings.dt:g} ms, {simulator.settings.n_steps + 1} instants",
                  ("method", "trajectories", "wall s", "ms / trajectory", "ratio to ours batched",
                   "max |e| diff vs ours (rad)"))
    rows = _Rows(table, reference_errors, N_TRAJECTORIES)
    n_threads = simulator.n_threads
    ours_ms = rows.add(f"ours batched: Simulator.outputs (lanes), {n_threads} threads (friction-only)", batched_s,
                       N_TRAJECTORIES, reference_errors, all_rows)
    ours_1_ms = rows.add("ours batched: Simulator.outputs (lanes), 1 thread (friction-only)", single_thread_s,
                         N_TRAJECTORIES, single_thread_errors, all_rows)
    general_ms = rows.add(f"ours batched: general lane roll-out forced, {GENERAL_THREADS} threads", general_s,
                          N_TRAJECTORIES, general_errors, all_rows)
    general_1_ms = rows.add("ours batched: general lane roll-out forced, 1 thread", general_1_s, N_TRAJECTORIES,
                            general_1_errors, all_rows)
    scalar_ms = rows.add(f"before lanes: scalar roll-out per plant, {GENERAL_THREADS} threads (friction-only)",
                         scalar_s, N_TRAJECTORIES, scalar_errors, all_rows)
    scalar_1_ms = rows.add("before lanes: scalar roll-out per plant, 1 thread (friction-only)", scalar_1_s,
                           N_TRAJECTORIES, scalar_1_errors, all_rows)
    scalar_general_ms = rows.add(f"before lanes: scalar general roll-out forced, {GENERAL_THREADS} threads",
                                 scalar_general_s, N_TRAJECTORIES, scalar_general_errors, all_rows)
    scalar_general_1_ms = rows.add("before lanes: scalar general roll-out forced, 1 thread", scalar_general_1_s,
                                   N_TRAJECTORIES, scalar_general_1_errors, all_rows)
    rows.add("ours unbatched: loop of Simulator.run", loop_s, N_TRAJECTORIES, loop_errors, all_rows)
    rows.add("casadi.external roll-out, CasADi call, numpy in", external_s, N_TRAJECTORIES, external_errors, all_rows)
    rows.add("CasADi VM: generated rk4_rollout, not compiled", vm_s, N_TRAJECTORIES, vm_errors, all_rows)
    rows.add(f"scipy solve_ivp RK45 (rtol {IVP_OPTIONS['rtol']:g}) + numpy RHS", ivp_s, N_TRAJECTORIES, ivp_errors,
             all_rows)
    rows.add(f"scipy solve_ivp RK45 (rtol {PYFUZZY_IVP_OPTIONS['rtol']:g}, pyfuzzy-toolbox's default) + numpy RHS",
             loose_s, N_TRAJECTORIES, loose_errors, all_rows)
    kernel = lanes.rollout_kernel("friction")
    full_step_difference = np.abs(reference_errors - ivp_errors).max()
    half_step_difference = np.abs(half_step_errors - ivp_errors).max()

    table.notes.extend([
        f"every row measured on all {N_TRAJECTORIES} plants. Ours, before lanes and casadi.external: warm-up call "
        f"first, then best of {REPEATS}; the VM and solve_ivp: one pass.",
        "friction-only rows: Simulator picks rk4_rollout(n, 'friction') itself (every plant equals the "
        "model but for v1 v2 d1 d2); casadi.external and the VM run that roll-out too.",
        f"lanes: {lanes.WIDTH} plants per block, {'vectorised (libmvec)' if kernel.vectorised else 'PORTABLE scalar'}"
        f" build {kernel.library.name}.",
        f"lanes speed-up over the scalar roll-out: friction-only {scalar_1_ms / ours_1_ms:.2f}x on 1 thread, "
        f"{scalar_ms / ours_ms:.2f}x on {n_threads}; general {scalar_general_1_ms / general_1_ms:.2f}x on 1 thread, "
        f"{scalar_general_ms / general_ms:.2f}x on {GENERAL_THREADS}.",
        f"first call (load or compile native code): lanes friction-only {warm_up:.2f} s, lanes general "
        f"{general_warm_up:.2f} s, scalar friction-only {scalar_warm_up:.2f} s, not in the table.",
        f"target (issue): ours batched <= {TARGET_MS:g} ms per trajectory: {ours_ms:.3f} ms, "
        f"{'met' if ours_ms <= TARGET_MS else 'NOT met'}.",
        f"thread speed-up of Simulator.outputs, 1 -> {n_threads} threads: "
        f"{single_thread_s / batched_s:.2f}x.",
        *(f"sensitivities ({label}, d/d {' '.join(names)}), {N_SENSITIVITY} plants, {n_threads} threads: "
          f"lanes {lanes_ms:.2f} ms per plant, scalar {scalar_sens_ms:.2f} ms ({scalar_sens_ms / lanes_ms:.2f}x); "
          f"max |dy| difference {difference:.1e} of the peak."
          for label, names, (lanes_ms, scalar_sens_ms, difference) in sensitivities),
        f"solve_ivp rtol {IVP_OPTIONS['rtol']:g} (atol {IVP_OPTIONS['atol']:g}): {ivp_evaluations:.0f} "
        f"right-hand-side evaluations per trajectory on average, largest |e| difference from ours at "
        f"t = {worst_instant(ivp_errors, reference_errors, simulator.times):.3f} s; rtol "
        f"{PYFUZZY_IVP_OPTIONS['rtol']:g} (atol {PYFUZZY_IVP_OPTIONS['atol']:g}): {loose_evaluations:.0f} "
        f"evaluations, {np.abs(loose_errors - ivp_errors).max():.1e} rad from rtol {IVP_OPTIONS['rtol']:g} "
        f"(peak |e| of ours: {np.abs(reference_errors).max():.2e} rad).",
        f"convergence of our RK4: at dt = {1e3 * HALF_STEP:g} ms its |e| is {half_step_difference:.1e} rad from "
        f"solve_ivp rtol {IVP_OPTIONS['rtol']:g} ({full_step_difference:.1e} rad at dt = "
        f"{1e3 * simulator.settings.dt:g} ms; ratio {full_step_difference / half_step_difference:.1f}, "
        f"16 for fourth order).",
        f"whole benchmark: {time.perf_counter() - started:.1f} s.",
    ])
    return table
