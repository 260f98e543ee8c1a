"""Closed-loop simulation: the plant under computed torque + PID, single and batched.

``Simulator`` fixes what all runs of a study share (trajectory, model
parameters, controller, time grid) and runs the RK4 roll-out of
``generated.fivebar`` for one plant parameter vector or a batch of them, as
the lane-vectorised native code of ``uncertainty.simulation.lanes`` (several plants per
SIMD instruction).  Every batch is checked before its runs (the physical
admissibility of each plant, ``uncertainty.model.validity.check_plants``) and after
them (no NaN or infinite number, ``uncertainty.model.validity.check_finite``).
``_native_rollout`` keeps the scalar compiled roll-out of
``generated.fivebar.rk4_rollout`` for comparisons.
"""

import collections
import dataclasses
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from generated import fivebar
from uncertainty.model import validity
from uncertainty.model.parameters import PARAMETERS, as_parameter_vector
from uncertainty.model.settings import MAX_SUBSTEPS, ControllerSettings, SimulationSettings
from uncertainty.model.trajectory import sample_reference
from uncertainty.simulation import lanes, step_control
from uncertainty.simulation.compiled import NativeFunction


@dataclass(frozen=True)
class SimulationResult:
    """One closed-loop run; arrays have one row per instant.

    Attributes
    ----------
    t : (n,) time (s); qa, dqa : (n, 2) active joints (rad, rad/s);
    qd, dqd : (n, 2) their references; e : (n, 2) e = qd - qa (rad);
    tau : (n, 2) active torques (N m); xy : (n, 2) end effector P of the plant (m);
    xy_reference : (n, 2) the reference path; plant : (n_parameters,) the plant vector;
    integration : uncertainty.simulation.step_control.IntegrationReport or None, the schedule of RK4 steps
    and the run's discretisation error (``Simulator.run``; None from ``Simulator.outputs``' raw runs).
    """

    t: np.ndarray
    qa: np.ndarray
    dqa: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    e: np.ndarray
    tau: np.ndarray
    xy: np.ndarray
    xy_reference: np.ndarray
    plant: np.ndarray
    integration: object = None

    CSV_COLUMNS = ("t", "qa1", "qa2", "dqa1", "dqa2", "qd1", "qd2", "e1", "e2", "xp", "yp", "tau1", "tau2")

    def table(self):
        """The columns of ``CSV_COLUMNS`` as an (n, 13) array."""
        return np.column_stack([self.t, self.qa, self.dqa, self.qd, self.e, self.xy, self.tau])

    def to_csv(self, path):
        """Write ``simulation.csv``-style text: a header of ``CSV_COLUMNS``, one row per instant."""
        np.savetxt(path, self.table(), delimiter=",", header=",".join(self.CSV_COLUMNS), comments="", fmt="%.17g")


@dataclass(frozen=True)
class BatchResult:
    """Many runs sharing one time grid; arrays have shape (n_samples, n_instants, 2)."""

    t: np.ndarray
    qa: np.ndarray
    dqa: np.ndarray
    e: np.ndarray
    tau: np.ndarray
    xy: np.ndarray
    qd: np.ndarray
    dqd: np.ndarray
    xy_reference: np.ndarray
    plants: np.ndarray
    integration: object = None

    def __len__(self):
        return self.plants.shape[0]

    def __getitem__(self, i):
        return SimulationResult(self.t, self.qa[i], self.dqa[i], self.qd, self.dqd, self.e[i], self.tau[i],
                                self.xy[i], self.xy_reference, self.plants[i], self.integration)


#: Closed loops of other schedules a ``Simulator`` keeps (``Simulator.with_substeps``): a run's and its
#: doubling, and the few a choice of schedule tries.
DERIVED_KEPT = 4

#: Per roll-out variant, the plant parameters its step reads from the model instead (``Simulator.variant_rows``).
_READ_FROM_MODEL = {name: np.array([parameter not in names for parameter in PARAMETERS])
                    for name, names in fivebar.VARIANTS.items()}


def schedule_of(settings, substeps=None):
    """RK4 steps per output interval (n_steps,) of int64: ``substeps`` checked, else the settings' (one for "auto").

    Raises
    ------
    ValueError
        For a schedule of another length, or a count outside 1..``MAX_SUBSTEPS``.
    """
    if substeps is None:
        fixed = settings.fixed_schedule()
        return np.ones(settings.n_steps, dtype=np.int64) if fixed is None else fixed
    schedule = np.asarray(substeps)
    # Twice the most a schedule may take: the error estimate runs every schedule once more with its counts doubled.
    if schedule.shape != (settings.n_steps,) or not np.issubdtype(schedule.dtype, np.integer) \
            or schedule.min() < 1 or schedule.max() > 2 * MAX_SUBSTEPS:
        raise ValueError(f"substeps must be {settings.n_steps} whole numbers from 1 to {2 * MAX_SUBSTEPS} (one per "
                         f"output interval), got {substeps!r}")
    return np.ascontiguousarray(schedule, dtype=np.int64)


def schedule_stage_times(dt, substeps):
    """The stage times of the RK4 steps of ``substeps`` (two per step and the end), as the kernels read them.

    Interval k's steps of dt / substeps[k] start at t_k = k dt: the steps' starts and midpoints are
    t_k + j dt / (2 substeps[k]), j = 0..2 substeps[k] - 1; with one step everywhere, k dt / 2 exactly as before.
    """
    substeps = np.asarray(substeps, dtype=np.int64)
    if np.all(substeps == 1):  # bit for bit the one-step grid
        return np.arange(2 * len(substeps) + 1) * (dt / 2)
    counts = 2 * substeps
    interval = np.repeat(np.arange(len(substeps)), counts)
    within = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    times = interval * dt + within * (dt / np.repeat(counts, counts))
    return np.append(times, len(substeps) * dt)


def output_columns(substeps):
    """The reference column (stage) of each output instant: 2 (substeps[0] + ... + substeps[k - 1])."""
    return np.concatenate([[0], 2 * np.cumsum(np.asarray(substeps, dtype=np.int64))])


@lru_cache(maxsize=8)
def _native_rollout(n_steps, variant):
    """The scalar compiled ``generated.fivebar.rk4_rollout`` of ``variant`` (one plant per call), for comparisons."""
    return NativeFunction(fivebar.rk4_rollout(n_steps, variant))


#: Environment variable that fixes the threads of every `Simulator` built without ``n_threads``
#: (e.g. 1 in each worker process of a study, whose workers already occupy the cores).
THREADS_VARIABLE = "FIVEBAR_THREADS"


def default_threads():
    """Threads for batches: ``$FIVEBAR_THREADS`` when set, else the CPUs this process may use."""
    text = os.environ.get(THREADS_VARIABLE, "").strip()
    if text:
        if not text.isdigit() or int(text) < 1:
            raise ValueError(f"{THREADS_VARIABLE}: expected a positive integer, got {text!r}")
        return int(text)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def settings_vector(controller, coulomb_smoothing, reference_start, model_parameters):
    """The settings vector s of the generated closed loops (``generated.fivebar.SETTINGS``).

    Every entry is filled whatever the kind (a law reads only its own): the PID gains, the
    acceleration feed-forward switch and eps; lambda = omega_r and k_damping = 2 xi omega_r of the
    passivity laws; k_s and phi of sliding mode; D = diag(M^(theta_d(0))) of the joint PID, the
    model's inertia at the first reference point.

    Parameters
    ----------
    controller : uncertainty.model.settings.ControllerSettings
    coulomb_smoothing : float
    reference_start : numpy.ndarray (6,)
        The reference (qd, dqd, ddqd) at t = 0.
    model_parameters : numpy.ndarray (n_parameters,)

    Returns
    -------
    numpy.ndarray (len(SETTINGS),)
    """
    k_p, k_d, k_i = controller.gains()
    mass, _ = fivebar.reduced_dynamics(reference_start[0:2], np.zeros(2), model_parameters)
    inertia = np.diag(np.asarray(mass))
    values = {"k_p": k_p, "k_d": k_d, "k_i": k_i, "feedforward": float(controller.acceleration_feedforward),
              "coulomb_smoothing": coulomb_smoothing, "lambda": controller.omega_r,
              "k_damping": 2 * controller.xi * controller.omega_r, "k_s1": controller.switching_gain[0],
              "k_s2": controller.switching_gain[1], "phi": controller.boundary_layer,
              "D1": inertia[0], "D2": inertia[1]}
    return np.array([float(values[name]) for name in fivebar.SETTINGS])


class Simulator:
    """The closed loop of one study: trajectory, model (controller) parameters, grid.

    Parameters
    ----------
    trajectory : uncertainty.model.trajectory.Trajectory
        Reference path of P.
    model_parameters : array_like (n_parameters,)
        Parameters of the controller's model (the nominal robot); they also
        give the joint references through the inverse kinematics.
    controller : ControllerSettings
    settings : SimulationSettings
    n_threads : int, optional
        Threads for batches (default: the usable CPUs).  The compiled roll-out
        runs outside Python's interpreter lock, `uncertainty.simulation.lanes.WIDTH` plants
        per call; each run is independent, so the numbers do not depend on the
        number of threads, the batch or a plant's place in it.
    substeps : array_like (n_steps,) of int, optional
        RK4 steps in each output interval (``schedule_of``).  Default: the
        settings' whole number everywhere; with ``substeps = "auto"`` one
        everywhere for ``outputs`` (raw runs), while ``run`` and ``run_batch``
        choose a schedule for their plants (``integrated``).

    Raises
    ------
    uncertainty.model.trajectory.TrajectoryError
        When any point of the reference is unreachable, leaves the working
        mode or comes within the margin of a singularity.
    """

    def __init__(self, trajectory, model_parameters, controller=None, settings=None, n_threads=None, substeps=None):
        if n_threads is not None and (isinstance(n_threads, bool) or not isinstance(n_threads, int)
                                      or n_threads < 1):
            raise ValueError(f"n_threads must be a positive integer, got {n_threads!r}")
        self.n_threads = n_threads or default_threads()
        self.trajectory = trajectory
        self.model_parameters = as_parameter_vector(model_parameters, "model parameters")
        self.controller = controller or ControllerSettings()
        self.settings = settings or SimulationSettings()
        #: RK4 steps in each output interval (n_steps,): the given schedule, else the settings' fixed count,
        #: else (``substeps = "auto"``) one, the start that ``uncertainty.simulation.step_control`` refines.
        self.substeps = schedule_of(self.settings, substeps)
        self._auto = substeps is None and self.settings.substeps == "auto"
        #: The stage times of the RK4 steps (two per step and the end), at which ``reference`` is sampled.
        self.stage_times = schedule_stage_times(self.settings.dt, self.substeps)
        #: The column of ``reference`` at each output instant.
        self.output_columns = output_columns(self.substeps)
        self.reference, self.xy_reference_stages = sample_reference(
            trajectory, self.model_parameters, self.stage_times, self.settings.singularity_margin)
        self.times = self.settings.times
        #: The control law the roll-outs run (``generated.fivebar.law_name``).
        self.law = self.controller.law
        self.control_vector = settings_vector(self.controller, self.settings.coulomb_smoothing,
                                              self.reference[:, 0], self.model_parameters)
        self.initial_state = np.concatenate([self.reference[0:4, 0], np.zeros(2)])
        # Inputs shared by every run, laid out once as the compiled code reads them.
        self._shared = [np.asfortranarray(a, dtype=float) for a in
                        (self.initial_state, self.reference, self.model_parameters, self.control_vector,
                         np.array([[self.settings.dt]]))]
        # The closed loops of other schedules built from this one (``with_substeps``), the latest few.
        self._derived = collections.OrderedDict()

    @classmethod
    def from_scenario(cls, scenario, n_threads=None, substeps=None):
        """The closed loop of a scenario: its trajectory, robot (the model), controller and simulation settings.

        Parameters
        ----------
        scenario : uncertainty.model.scenario.Scenario
        n_threads, substeps : optional
            As for ``Simulator``.

        Returns
        -------
        Simulator
        """
        return cls(scenario.trajectory, scenario.robot, scenario.controller, scenario.simulation, n_threads=n_threads,
                   substeps=substeps)

    def with_substeps(self, substeps):
        """The same closed loop with another schedule of RK4 steps per output interval (n_steps,).

        The latest ``DERIVED_KEPT`` are kept: sampling the reference at every stage time and checking
        it costs some 80 ms on the preset, many times a run, and every ``run`` asks for the doubled
        schedule of its estimate.
        """
        schedule = schedule_of(self.settings, substeps)
        key = schedule.tobytes()
        derived = self._derived.get(key)
        if derived is None:
            derived = Simulator(self.trajectory, self.model_parameters, self.controller, self.settings,
                                self.n_threads, schedule)
            self._derived[key] = derived
            while len(self._derived) > DERIVED_KEPT:
                self._derived.popitem(last=False)
        else:
            self._derived.move_to_end(key)
        return derived

    @property
    def reference_outputs(self):
        """The reference (6, n_instants) at the output instants: qd, dqd, ddqd."""
        return self.reference[:, self.output_columns]

    @property
    def xy_reference(self):
        """The reference path of P (n_instants, 2) at the output instants."""
        return self.xy_reference_stages[:, self.output_columns].T

    def truncated(self, steps):
        """The reference (Fortran order) and schedule of the first ``steps`` output intervals, for the kernels."""
        return (np.asfortranarray(self.reference[:, :self.output_columns[steps] + 1]),
                np.ascontiguousarray(self.substeps[:steps]))

    def friction_only(self, plants):
        """True when every plant equals the model but for friction (the faster, exact roll-out applies)."""
        return bool(np.all(self.friction_only_rows(plants)))

    def friction_only_rows(self, plants):
        """Per plant (row of ``plants``), whether it equals the model but for friction."""
        return self.variant_rows(plants) == fivebar.variant_name(self.law, "friction")

    def variant_rows(self, plants, indices=()):
        """Per plant, the cheapest roll-out variant (``generated.fivebar.variant_name``) that runs it exactly.

        A variant runs a plant that equals the model outside the variant's
        parameters.  With ``indices`` (parameters differentiated with respect
        to), the variant must also hold those: the others are read from the
        model, so derivatives with respect to them would be lost.

        Returns
        -------
        numpy.ndarray (n_plants,) of str
        """
        plants = np.atleast_2d(plants)
        differs = plants != self.model_parameters
        differs[:, list(indices)] = True
        result = np.full(len(plants), "general", dtype=object)
        for name in reversed(fivebar.VARIANTS):  # cheapest last: it wins
            result[~np.any(differs[:, _READ_FROM_MODEL[name]], axis=1)] = name
        if self.law != fivebar.DEFAULT_LAW:
            result = np.array([fivebar.variant_name(self.law, name) for name in result], dtype=object)
        return result.astype(str)

    @property
    def step_method(self):
        """The roll-outs' one-step method (``generated.fivebar.step_method`` of the law): "rk4" or "rosenbrock2"."""
        return fivebar.step_method(self.law)

    def uncompensated_coulomb(self, plants):
        """Per plant (n, 2), the Coulomb friction (N m) the law leaves acting at the measured joint velocities.

        |d - d_hat| where the law cancels the model's friction at the measured velocity
        (``ControllerSettings.compensates_measured_friction``), else the plant's whole |d|: the stiffness
        of tanh(v / eps) near v = 0 that ``uncertainty.simulation.step_control.stiffness_floor`` bounds.
        """
        coulomb = [PARAMETERS.index(name) for name in ("d1", "d2")]
        plants = np.atleast_2d(plants)
        compensated = self.model_parameters[coulomb] if self.controller.compensates_measured_friction else 0.0
        return np.abs(plants[:, coulomb] - compensated)

    def check_plants(self, plants):
        """Refuse the first plant that is not physically admissible (``uncertainty.model.validity.check_plants``).

        Signs of every parameter, and where a plant's geometry differs from the
        model's, the closure of its loop beyond the singularity margin at the
        reference joint angles of every RK4 stage time.

        Raises
        ------
        uncertainty.model.validity.PlantError
            Naming the plant (its row in the batch), the parameter values at
            fault and the instant.
        """
        validity.check_plants(plants, self.reference[0:2], self.stage_times, self.model_parameters,
                              self.settings.singularity_margin)

    @property
    def auto(self):
        """Whether ``run`` and ``run_batch`` choose the schedule (settings ``substeps = "auto"``, none given)."""
        return self._auto

    def integrated(self, plants):
        """The simulator whose schedule ``run`` and ``run_batch`` use for ``plants``, its report, and the runs.

        With ``substeps = "auto"`` (and no schedule given) the schedule is
        chosen on these runs (``step_control.choose``) to the settings'
        ``integration_tolerance`` of their peak |e| and |P - P_d|; otherwise
        the simulator's own, with the error estimate of one more halving.

        Returns
        -------
        (Simulator, uncertainty.simulation.step_control.IntegrationReport, (ndarray, ndarray))
            The last: the states and outputs of ``plants`` at that schedule (as ``outputs``).
        """
        measure = step_control.run_measure_with(self.xy_reference)
        tolerance = self.settings.integration_tolerance
        if self.auto:
            return step_control.choose(self, plants, measure, tolerance)
        runs = self.outputs(plants)
        finer = self.with_substeps(step_control.doubled(self.substeps))
        estimate, scales, _ = measure(runs[1], finer.outputs(plants)[1])
        met = max(estimate.values()) <= tolerance
        return self, step_control.IntegrationReport(
            "fixed", self.substeps, tolerance, estimate, scales, met,
            "" if met else "the substeps are fixed; more of them (or \"auto\") would reduce the error",
            self.step_method), runs

    def run(self, plant=None):
        """One run; ``plant`` defaults to the model parameters.

        Integrated as ``integrated`` says (with ``substeps = "auto"``, the
        schedule is chosen for this run), by the same code as a batch's
        (``outputs``); the result's ``integration`` reports the schedule and
        the discretisation error.

        Raises
        ------
        uncertainty.model.validity.PlantError
            For a plant that is not physically admissible (``check_plants``), or
            whose roll-out produced a non-finite number (``NonFiniteError``).
        """
        plant = self.model_parameters if plant is None else as_parameter_vector(plant, "plant parameters")
        simulator, report, (states, outputs) = self.integrated(plant[None])
        return dataclasses.replace(simulator._result(plant, states[0], outputs[0]), integration=report)

    def outputs(self, plants, horizons=None):
        """Raw states and outputs of a batch of runs.

        Parameters
        ----------
        plants : array_like (n_samples, n_parameters)
        horizons : ndarray (n_samples,) of int, optional
            The last instant each run is needed at: runs are grouped by them
            into blocks of `uncertainty.simulation.lanes.WIDTH` (``lanes.horizon_blocks``)
            and a block stops at its latest; states and outputs after it are
            NaN, up to it those of a whole run bit for bit.  Default: every run
            goes to the end.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            States (n_samples, n_instants, 6) of ``generated.fivebar.STATE`` and
            outputs (n_samples, n_instants, 6) of ``generated.fivebar.OUTPUTS``.
            Each run is independent of the others in its batch: each plant
            runs the cheapest roll-out variant that takes it (``variant_rows``:
            friction-only, payload and friction, or general), in blocks of
            `uncertainty.simulation.lanes.WIDTH` spread over ``n_threads`` threads.

        Raises
        ------
        uncertainty.model.validity.PlantError
            Before any run, for the first plant that is not physically
            admissible (``check_plants``).
        uncertainty.model.validity.NonFiniteError
            After the runs, for the first plant whose states or outputs hold a
            NaN or an infinite number, naming it and the first such instant.
        """
        plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
        if plants.ndim != 2 or plants.shape[1] != len(PARAMETERS):
            raise ValueError(f"plants must have shape (n_samples, {len(PARAMETERS)}), got {plants.shape}")
        self.check_plants(plants)
        n_samples, n_instants = plants.shape[0], self.settings.n_steps + 1
        # The kernels write each time series contiguously; the arrays returned are views of them.
        states = np.empty((n_samples, 6, n_instants))
        outputs = np.empty((n_samples, 6, n_instants))
        variants = self.variant_rows(plants)
        x0, r, p_model, s, dt = self._shared
        if horizons is not None:
            horizons = np.minimum(np.asarray(horizons, dtype=np.int64), n_instants - 1)
            if horizons.shape != (n_samples,) or np.any(horizons < 0):
                raise ValueError(f"horizons must be {n_samples} non-negative instants, got {horizons!r}")
        calls, partial = [], []
        for variant, rows in lanes.variant_groups(variants):
            kernel = lanes.rollout_kernel(variant)  # loaded (or built) before the threads start
            if horizons is None:
                calls += kernel.blocks(rows, x0, r, plants, p_model, s, dt, None, states, outputs,
                                       substeps=self.substeps)
                continue
            for block, steps in lanes.horizon_blocks(rows, horizons):
                arrays = (np.ascontiguousarray(plants[block]), np.empty((len(block), 6, steps + 1)),
                          np.empty((len(block), 6, steps + 1)))
                r_block, substeps = self.truncated(steps)
                calls += kernel.blocks(np.arange(len(block)), x0, r_block, arrays[0],
                                       p_model, s, dt, None, arrays[1], arrays[2], substeps=substeps)
                partial.append((block, steps, arrays))
        lanes.run_blocks(calls, self.n_threads)
        for block, steps, (_, block_states, block_outputs) in partial:
            states[block, :, :steps + 1], outputs[block, :, :steps + 1] = block_states, block_outputs
            states[block, :, steps + 1:] = outputs[block, :, steps + 1:] = np.nan
        if horizons is None:
            validity.check_finite(plants, self.times, self.model_parameters,
                                  ((fivebar.STATE, states), (fivebar.OUTPUTS, outputs)),
                                  joint_angles=lambda i: states[i, 0:2], margin=self.settings.singularity_margin)
        for block, steps, (_, block_states, block_outputs) in partial:
            validity.check_finite_rows(plants, block, self.times[:steps + 1], self.model_parameters,
                                       ((fivebar.STATE, block_states), (fivebar.OUTPUTS, block_outputs)),
                                       joint_angles=lambda i, x=block_states: x[i, 0:2],
                                       margin=self.settings.singularity_margin)
        return states.transpose(0, 2, 1), outputs.transpose(0, 2, 1)

    def run_batch(self, plants):
        """Runs for every row of ``plants`` (n_samples x n_parameters), integrated as ``integrated`` says for
        all of them (one schedule); checked as in ``outputs``."""
        plants = np.atleast_2d(np.asarray(plants, dtype=float))
        simulator, report, (states, outputs) = self.integrated(plants)
        reference = simulator.reference_outputs
        return BatchResult(self.times, states[:, :, 0:2], states[:, :, 2:4], outputs[:, :, 0:2],
                           outputs[:, :, 4:6], outputs[:, :, 2:4], reference[0:2].T,
                           reference[2:4].T, simulator.xy_reference, plants.copy(), report)

    def _result(self, plant, x, y):
        reference = self.reference_outputs
        return SimulationResult(self.times, x[:, 0:2], x[:, 2:4], reference[0:2].T,
                                reference[2:4].T, y[:, 0:2], y[:, 4:6], y[:, 2:4],
                                self.xy_reference, plant.copy())
