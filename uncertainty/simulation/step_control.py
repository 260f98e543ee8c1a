"""Step control: the RK4 substeps of each output interval, chosen from the measured discretisation error.

The roll-outs integrate every output interval dt with ``substeps[k]`` RK4 steps
(``lanes_driver.c``).  With ``substeps = "auto"`` the schedule of single runs
(``Simulator.run``, ``run_batch``) is chosen on those runs by ``choose``, in two
nested loops:

- **local**: a probe (``lanes_driver.c``) integrates each interval once more
  with twice the steps from the same state, which measures the interval's
  local error; every interval whose error exceeds the local target gets more
  steps (a power of two, from RK4's fifth order in the step, at most
  ``MAX_SUBSTEPS``), until none does.  Fine steps go where the joint
  velocities cross or sit near zero (where the Coulomb compensation
  tanh(v / eps) is stiff), one step stays where they do not;
- **global**: the plants are run with the schedule and with every count
  doubled (one more halving everywhere); the largest change of each output, as
  a fraction of its scale, is the schedule's error estimate.  When it exceeds
  the tolerance, the local target is lowered in proportion and the local loop
  goes on.

The estimate is what is reported (``IntegrationReport``).  An analysis' schedule
is chosen otherwise (``uncertainty.search.integration_check.plan``): from the
stiffness of the Coulomb compensation (``stiffness_floor``) and the local rule
alone (``refine_locally``), its estimate measured on the bounds' witnesses.
Everything here is deterministic: the same plants give the same schedule.
"""

import dataclasses

import numpy as np

from uncertainty.model.settings import MAX_SUBSTEPS, STEP_METHODS
from uncertainty.simulation import lanes

#: The local target starts at this fraction of the tolerance (in units of the angle scale): the global
#: error gathers the local errors of the few intervals a disturbance lasts (the loop's time constant).
LOCAL_SHARE = 0.25
#: Global rounds (a lower local target each) before the schedule is reported as not meeting the tolerance.
MAX_ROUNDS = 6
#: Local refinements per round.
MAX_REFINEMENTS = 8
#: Intervals on either side of a refined one that get as many steps.
SPREAD = 2
#: The least scale (rad for e, m for P) a single run's error is measured against: a run that tracks to
#: within a nanoradian (feed-forward on the exact model, where the exact |e| is 0 and what is left is
#: the integrator's) is exact for any purpose, and its error relative to its own peak would never fall.
RUN_SCALE_FLOOR = 1e-9
#: The least local error (rad, weighted as ``state_weights``) an interval is refined for: below it the
#: probe's difference is its own rounding (angles of order 1 rad carry 2e-16 of it a step), and a target
#: under it would refine every interval to ``MAX_SUBSTEPS`` for nothing.
LOCAL_ERROR_FLOOR = 1e-14


@dataclasses.dataclass(frozen=True)
class IntegrationReport:
    """How a result was integrated, and its discretisation error.

    Attributes
    ----------
    mode : str
        ``"auto"`` or ``"fixed"`` (``SimulationSettings.substeps`` a whole number).
    substeps : numpy.ndarray (n_steps,) of int
        RK4 steps in each output interval.
    tolerance : float
        The largest discretisation error asked for, as a fraction of each output's scale.
    estimate : dict
        Per output, the largest change of a reported value under one more halving of every step, as a
        fraction of the output's scale (its peak width; for one run, its peak |e| or |P - P_d|).
    scales : dict
        Per output, that scale (in the output's unit).
    met : bool
        Whether every estimate is within the tolerance.
    note : str
        Why the tolerance is not met (empty when it is).
    method : str
        The one-step method (a key of ``uncertainty.model.settings.STEP_METHODS``; ``generated.fivebar.step_method``).
    """

    mode: str
    substeps: np.ndarray
    tolerance: float
    estimate: dict
    scales: dict
    met: bool
    note: str = ""
    method: str = "rk4"

    @property
    def largest(self):
        """The largest estimate over the outputs."""
        return max(self.estimate.values()) if self.estimate else 0.0

    def summary(self):
        """One line: the schedule and the error estimate, for the command line."""
        counts = np.asarray(self.substeps)
        text = (f"integration: {STEP_METHODS[self.method]}, {counts.min()} to {counts.max()} substeps per interval "
                f"(mean {counts.mean():.2f}, {self.mode}); discretisation error <= {self.largest:.2e} of the "
                f"peak (tolerance {self.tolerance:g})")
        return text if self.met else f"{text}: NOT MET, {self.note}"

    def to_dict(self):
        """The report as JSON-ready values (meta.json's ``integration``)."""
        counts = np.asarray(self.substeps)
        return {"mode": self.mode, "method": self.method, "tolerance": self.tolerance, "met": self.met,
                "note": self.note,
                "error_estimate": {name: float(value) for name, value in self.estimate.items()},
                "scales": {name: float(value) for name, value in self.scales.items()},
                "substeps_mean": float(counts.mean()), "substeps_max": int(counts.max()),
                "substeps": run_lengths(counts)}


def run_lengths(counts):
    """``[[substeps, intervals], ...]``: the schedule as runs of equal counts (compact in meta.json).

    >>> run_lengths(np.array([1, 1, 4, 4, 4, 1]))
    [[1, 2], [4, 3], [1, 1]]
    """
    counts = np.asarray(counts)
    if counts.size == 0:
        return []
    starts = np.flatnonzero(np.diff(counts)) + 1
    edges = np.concatenate([[0], starts, [counts.size]])
    return [[int(counts[a]), int(b - a)] for a, b in zip(edges[:-1], edges[1:])]


def doubled(substeps):
    """Every interval's count doubled: one more halving of every step."""
    return 2 * np.asarray(substeps, dtype=np.int64)


def local_errors(simulator, plants):
    """Per plant, state and output interval, the change of the interval's end state under one more halving.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
        Its schedule (``substeps``) is probed.
    plants : ndarray (n, n_parameters)

    Returns
    -------
    numpy.ndarray (n, 6, n_steps)
        For each interval, from the run's own state at its start: the state after twice the steps minus
        the state after the schedule's.
    """
    plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
    simulator.check_plants(plants)
    finer = simulator.with_substeps(doubled(simulator.substeps))
    x0, r, p_model, s, dt = simulator._shared
    r_half = np.asfortranarray(finer.reference)
    local = np.empty((len(plants), 6, simulator.settings.n_steps))
    calls = []
    for variant, rows in lanes.variant_groups(simulator.variant_rows(plants)):
        kernel = lanes.rollout_kernel(variant)
        calls += kernel.blocks(rows, x0, r, plants, p_model, s, dt, None, None,
                               np.empty((len(plants), 6, simulator.settings.n_steps + 1)),
                               substeps=simulator.substeps, r_half=r_half, out_local=local)
    lanes.run_blocks(calls, simulator.n_threads)
    if not np.all(np.isfinite(local)):
        raise FloatingPointError("the local error probe produced a non-finite number")
    return local


def state_weights(simulator, angle_scale):
    """Per state (qa, dqa, z), the weight that makes a local error comparable with ``angle_scale`` (rad).

    A velocity error becomes an angle error over the loop's time constant 1 / omega_r, an error of the
    integral of e acts through K_I / K_P ~ omega_r.
    """
    omega = simulator.controller.omega_r
    return np.array([1.0, 1.0, 1.0 / omega, 1.0 / omega, omega, omega]) / angle_scale


def refine(substeps, excess):
    """More steps where the local error exceeds its target by ``excess`` (> 1): RK4's local error ~ h^5 per
    interval of steps h ~ 1 / n^4 in all, so n times excess^(1/4), rounded up to a power-of-two factor
    (2 to 8 per refinement), at most ``MAX_SUBSTEPS``."""
    substeps = np.asarray(substeps, dtype=np.int64).copy()
    over = excess > 1.0
    factor = 2 ** np.clip(np.ceil(np.log2(np.maximum(excess[over], 1.0) ** 0.25)), 1, 3).astype(np.int64)
    substeps[over] = np.minimum(substeps[over] * factor, MAX_SUBSTEPS)
    # Each refined interval's neighbours get as many steps: a plant between the ones measured reverses a
    # joint a little earlier or later, in the interval next door.
    padded = np.pad(np.where(over, substeps, 0), SPREAD)
    spread = np.max([padded[j:j + len(substeps)] for j in range(2 * SPREAD + 1)], axis=0)
    return np.maximum(substeps, spread)


def stiffness_floor(simulator, states, mismatch, lambda_h):
    """The least substeps per interval that keep lambda h of the Coulomb compensation's mismatch at most
    ``lambda_h``.

    Where the plant's Coulomb friction differs from the model's, tanh(v / eps) adds
    |d - d_hat| / (eps M) to the loop's rates near v = 0 (2.8e3 to 3.0e3 1/s on the
    paper preset, beyond the stability of one RK4 step of 1 ms, lambda h < 2.8).

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    states : ndarray (n, n_instants, 6)
        Runs of plants around those to be simulated (the joint velocities are read).
    mismatch : ndarray (2,)
        The largest |d_j - d_hat_j| (N m) of the plants to be simulated.
    lambda_h : float
        The largest lambda h allowed.

    Returns
    -------
    numpy.ndarray (n_steps,) of int
        One where no joint velocity comes near zero; elsewhere the rate lambda of
        M_t^-1 diag(|d - d_hat| sech^2(v / eps) / eps) at the reference, at the
        least |v| of the runs' velocity range in the interval widened by its own
        width on both sides (the plants between and beyond the runs).
    """
    from generated import fivebar

    n_steps, eps = simulator.settings.n_steps, simulator.settings.coulomb_smoothing
    mismatch = np.asarray(mismatch, dtype=float)
    if eps == 0 or not np.any(mismatch > 0):
        return np.ones(n_steps, dtype=np.int64)
    velocity = np.asarray(states)[:, :, 2:4]
    low = np.minimum(velocity[:, :-1], velocity[:, 1:]).min(axis=0)  # (n_steps, 2)
    high = np.maximum(velocity[:, :-1], velocity[:, 1:]).max(axis=0)
    low, high = low - (high - low), high + (high - low)
    nearest = np.where((low <= 0) & (high >= 0), 0.0, np.minimum(np.abs(low), np.abs(high)))
    weight = mismatch[None, :] / np.cosh(np.minimum(nearest / eps, 350.0)) ** 2 / eps  # (n_steps, 2)
    reference = simulator.reference_outputs
    n_instants = reference.shape[1]
    mass = np.asarray(fivebar.reduced_dynamics.map(n_instants)(reference[0:2], reference[2:4],
                                                               simulator.model_parameters)[0])
    inverse = np.linalg.inv(mass.reshape(2, n_instants, 2).transpose(1, 0, 2))  # (n_instants, 2, 2)
    rates = np.zeros(n_steps)
    for end in (0, 1):
        scaled = inverse[end:n_steps + end] * weight[:, None, :]
        rates = np.maximum(rates, np.max(np.abs(np.linalg.eigvals(scaled)), axis=1))
    counts = np.ceil(rates * simulator.settings.dt / lambda_h)
    floor = 2 ** np.ceil(np.log2(np.maximum(counts, 1.0)))
    return np.minimum(floor, MAX_SUBSTEPS).astype(np.int64)


def refine_locally(simulator, plants, start, target, angle_scale, frozen=None):
    """``start`` with more steps wherever an interval's local error on ``plants`` exceeds ``target``.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    plants : ndarray (n, n_parameters)
    start : ndarray (n_steps,) of int
    target : float
        The largest local error (rad, the states weighted by ``state_weights``); at least
        ``LOCAL_ERROR_FLOOR``.
    angle_scale : float
        The angle (rad) the weights refer to.
    frozen : ndarray (n_steps,) of bool, optional
        Intervals left as they are.

    Returns
    -------
    numpy.ndarray (n_steps,) of int
    """
    substeps = np.asarray(start, dtype=np.int64).copy()
    weights = state_weights(simulator, angle_scale)[None, :, None] * angle_scale
    frozen = np.zeros(len(substeps), dtype=bool) if frozen is None else np.asarray(frozen, dtype=bool)
    target = max(target, LOCAL_ERROR_FLOOR)
    for _ in range(MAX_REFINEMENTS):
        excess = np.max(np.abs(local_errors(simulator.with_substeps(substeps), plants)) * weights, axis=(0, 1)) / target
        excess[frozen | (substeps >= MAX_SUBSTEPS)] = 0.0
        if np.all(excess <= 1.0):
            break
        substeps = np.maximum(substeps, refine(substeps, excess))
    return substeps


def choose(simulator, plants, measure, tolerance):
    """The schedule whose error, by ``measure``, is within ``tolerance`` on ``plants``, and their runs at it.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
        Its schedule is the one refined.
    plants : ndarray (n, n_parameters)
    measure : callable
        ``measure(outputs, outputs_finer) -> (estimate dict, scales dict, angle scale)``: the error of
        each output as a fraction of its scale, given the outputs (n, n_instants, 6) of a schedule and
        of its doubling, and the angle (rad) that the local errors are compared with.
    tolerance : float

    Returns
    -------
    (Simulator, IntegrationReport, (ndarray, ndarray))
        The simulator of the schedule, its report (mode "auto"), and the states and outputs of
        ``plants`` at it (``Simulator.outputs``'), which measuring it ran.
    """
    plants = np.atleast_2d(np.asarray(plants, dtype=float))
    substeps = np.asarray(simulator.substeps, dtype=np.int64).copy()
    target = LOCAL_SHARE * tolerance
    note = f"{MAX_ROUNDS} rounds of refinement did not reach it"
    for round_ in range(MAX_ROUNDS + 1):
        current = simulator.with_substeps(substeps)
        runs = current.outputs(plants)
        estimate, scales, angle_scale = measure(runs[1], current.with_substeps(doubled(substeps)).outputs(plants)[1])
        largest = max(estimate.values())
        if largest <= tolerance or round_ == MAX_ROUNDS:
            break
        if np.all(substeps >= MAX_SUBSTEPS):
            note = f"every interval has the most substeps ({MAX_SUBSTEPS})"
            break
        target *= min(0.5, tolerance / largest)
        substeps = refine_locally(simulator, plants, substeps, target * angle_scale, angle_scale)
    met = largest <= tolerance
    return current, IntegrationReport("auto", current.substeps, tolerance, estimate, scales, met,
                                      "" if met else note, simulator.step_method), runs


def run_measure_with(xy_reference):
    """``measure`` for ``choose`` of single runs: e against the peak |e|, P against the peak |P - P_d|.

    Each scale is at least ``RUN_SCALE_FLOOR``.

    Parameters
    ----------
    xy_reference : ndarray (n_instants, 2)
        The reference path at the output instants.
    """
    xy_reference = np.asarray(xy_reference)

    def measure(outputs, finer):
        e, e_finer = outputs[:, :, 0:2], finer[:, :, 0:2]
        peak_e = max(float(np.max(np.abs(e))), RUN_SCALE_FLOOR)
        peak_p = max(float(np.max(np.hypot(*(outputs[:, :, 2:4] - xy_reference[None]).transpose(2, 0, 1)))),
                     RUN_SCALE_FLOOR)
        change_e = float(np.max(np.abs(e_finer - e)))
        change_p = float(np.max(np.hypot(*(finer[:, :, 2:4] - outputs[:, :, 2:4]).transpose(2, 0, 1))))
        scales = {"e": peak_e, "P": peak_p}
        return {"e": change_e / peak_e, "P": change_p / peak_p}, scales, peak_e

    return measure
