"""Exact gradients of outputs at one instant per run, by the adjoint (reverse-mode) sweep.

Forward sensitivities (``uncertainty.simulation.sensitivity``) give every output's
derivatives at every instant, at a cost that grows with the number of
parameters: one pass of ``DIRECTIONS_PER_PASS`` directions after another.
Many stages need far less: per run, the gradients of a few outputs (e1, e2
and the bound's own) at one instant.  The discrete adjoint of the RK4
roll-out gives those for every plant parameter at once, at a cost that does
not depend on their number: with the states x_0..x_k of a plain roll-out,

    lam_k = (dy_k/dx_k)^T w,      g = (dy_k/dp)^T w,
    g += (dx_{j+1}/dp)^T lam_{j+1},  lam_j = (dx_{j+1}/dx_j)^T lam_{j+1}   (j = k-1, ..., 0),

gives g = d(w^T y_k)/dp for a few weight vectors w at once (at most ``N_SEEDS``).  Both
vector-Jacobian products are SX functions of ``generated.fivebar`` (reverse
mode of the very RK4 step the roll-outs run), printed as lane kernels
(``uncertainty.simulation.lane_source.lane_kernel``) and swept back by ``adjoint_driver.c``.
The gradients equal the forward sensitivities' up to rounding (the same
derivative of the same discrete map, summed in another order).
"""

import ctypes
import functools
import pathlib

import casadi as ca
import numpy as np

from generated import fivebar
from uncertainty.model import validity
from uncertainty.model.settings import MAX_SUBSTEPS
from uncertainty.simulation import lane_source, lanes
from uncertainty.simulation.sensitivity import DIRECTIONS_PER_PASS

#: Weight vectors (seeds) per run: e1 and e2, whose Jacobian the steps towards e = 0 and the
#: bounds of e_sum take; a bound of e1, e2, x_P or y_P takes a kernel of its output's seed alone.
N_SEEDS = 2
#: The seed counts of the kernels an analysis runs (``uncertainty.search.kernel_warmup``).
SEED_COUNTS = (N_SEEDS, 1)
#: The driver, appended to the generated kernels.
DRIVER = pathlib.Path(__file__).with_name("adjoint_driver.c")


def preferred(indices):
    """Whether gradients at one instant per run are cheaper by the adjoint than by forward sensitivities.

    Forward sensitivities with respect to ``indices`` take one pass of the
    friction-only or the payload kernel when they are at most
    ``DIRECTIONS_PER_PASS`` friction and payload parameters, which costs about
    one adjoint sweep (over the 1.5 s of the pick-and-place example, its five
    parameters' two passes of the payload kernel took 1.9 ms, a sweep 0.85 ms);
    anything else takes the general kernel (about twice that per pass) or
    several passes.
    """
    indices = set(indices)
    return len(indices) > DIRECTIONS_PER_PASS or not indices <= set(fivebar.PAYLOAD_INDICES)


def adjoint_functions(n_seeds=N_SEEDS, variant="general"):
    """The vector-Jacobian products of the RK4 step of ``variant`` and of the outputs.

    With a variant other than "general" the step reads only the variant's
    plant parameters (``generated.fivebar.variant_parameters``): the gradient with
    respect to the others is zero, not the plant's.

    Returns
    -------
    (casadi.Function, casadi.Function)
        ``(x, r3, p_plant, p_model, s, dt, lam) -> (lam_prev, g)``, with
        lam_prev = (dx_next/dx)^T lam and g = (dx_next/dp)^T lam, and
        ``(x, r, p_plant, p_model, s, w) -> (lam, g)``, with lam = (dy/dx)^T w
        and g = (dy/dp)^T w; lam and w are 6 x n_seeds, g n_parameters x n_seeds.
    """
    x, r3, r, p, p_model, s, dt, _ = lane_source.kernel_symbols(0)
    lam, w = ca.SX.sym("lam", 6, n_seeds), ca.SX.sym("w", 6, n_seeds)
    both = ca.vertcat(x, p)
    law, _ = fivebar.split_variant(variant)
    back = ca.jtimes(fivebar.LAW_STEPS[variant](x, r3, p, p_model, s, dt), both, lam, True)
    out = ca.jtimes(fivebar.LAW_OUTPUTS[law](x, r, p, p_model, s), both, w, True)
    options = {"cse": True}
    return (ca.Function("lanes_step_adjoint", [x, r3, p, p_model, s, dt, lam],
                        [ca.densify(back[0:6, :]), ca.densify(back[6:, :])], options),
            ca.Function("lanes_output_adjoint", [x, r, p, p_model, s, w],
                        [ca.densify(out[0:6, :]), ca.densify(out[6:, :])], options))


def kernel_source(n_seeds=N_SEEDS, variant="general"):
    """The whole C file of the adjoint sweep: header, both kernels, driver."""
    step, output = adjoint_functions(n_seeds, variant)
    forward, _ = lane_source.rollout_functions(variant)
    kernels = [lane_source.lane_kernel(forward, "lanes_step", (True, False, True, False, False, False, False)),
               lane_source.lane_kernel(step, "lanes_step_adjoint", (True, False, True, False, False, False, True)),
               lane_source.lane_kernel(output, "lanes_output_adjoint", (True, False, True, False, False, True))]
    return lane_source.library_source(kernels, f"{step.name()}, {output.name()}", DRIVER.read_text(),
                                      {"nx": 6, "nx0": 6, "ny": 6, "ny1": 6},
                                      f"#define NS {int(n_seeds)}\n#define MAX_SUBSTEPS {MAX_SUBSTEPS}\n")


@functools.lru_cache(maxsize=8)
def adjoint_source(n_seeds=N_SEEDS, variant="general"):
    """Library name and C of the adjoint sweep, generated once (``lane_source.stored_source``)."""
    name = f"lanes_adjoint{lane_source.variant_suffix(variant)}_{int(n_seeds)}"
    return name, lane_source.stored_source(name, lambda: kernel_source(n_seeds, variant))


class AdjointKernel:
    """The compiled adjoint sweep of one roll-out variant, through ctypes (which releases the interpreter lock)."""

    def __init__(self, n_seeds=N_SEEDS, variant="general"):
        self.n_seeds = int(n_seeds)
        self.variant = variant
        self.name, source = adjoint_source(self.n_seeds, variant)
        self.library, self.vectorised = lanes.build_kernel(self.name, source)
        self._dll = ctypes.CDLL(str(self.library))
        if self._dll.fivebar_lanes_width() != lanes.WIDTH:
            raise RuntimeError(f"{self.library} has {self._dll.fivebar_lanes_width()} lanes, not {lanes.WIDTH}")
        self._entry = self._dll.fivebar_lanes_adjoint
        self._entry.restype = ctypes.c_int
        self._entry.argtypes = [ctypes.c_longlong, ctypes.c_longlong] + [ctypes.c_void_p] * 11

    def blocks(self, targets, states, r, plants, p_model, s, dt, seeds, out_grad, substeps=None):
        """Calls that sweep every run back from its target instant, one per block of `WIDTH` runs.

        Parameters
        ----------
        targets : ndarray (n_runs,) of int64
            The instant of each run's outputs (0 <= target < n_instants).
        states : ndarray (n_runs, 6, n_instants), C order
            The runs' states, each quantity's time series contiguous (as ``Simulator.outputs`` has them).
        r : ndarray (6, 2 F + 1), Fortran order
            The reference at the stage times of the F = sum(substeps) RK4 steps.
        plants : ndarray (n_runs, n_parameters), C order
        p_model, s, dt : as for ``uncertainty.simulation.lanes.LaneKernel.blocks``
        seeds : ndarray (n_runs, n_seeds, 6), C order
            Per run, the output weights of each seed.
        out_grad : ndarray (n_runs, n_seeds, n_parameters), C order
            Receives d(seed^T y(t_target))/d(plant).
        substeps : ndarray (n_instants - 1,) of int64, optional
            RK4 steps in each output interval, at most ``MAX_SUBSTEPS`` (default one).

        Returns
        -------
        list of callable
            Independent calls without arguments, for ``uncertainty.simulation.lanes.run_blocks``.
        """
        n_runs, n_instants, n_parameters = len(plants), states.shape[2], fivebar.N_PARAMETERS
        substeps = np.ones(n_instants - 1, dtype=np.int64) if substeps is None else \
            np.ascontiguousarray(substeps, dtype=np.int64)
        if substeps.shape != (n_instants - 1,) or (substeps.size and not 1 <= substeps.min() <= substeps.max()
                                                    <= MAX_SUBSTEPS):
            raise ValueError(f"{self.name}: substeps must be {n_instants - 1} whole numbers from 1 to {MAX_SUBSTEPS}")
        for name, array, shape, order, dtype in (
                ("targets", targets, (n_runs,), "C", np.int64), ("states", states, (n_runs, 6, n_instants), "C", None),
                ("r", r, (6, 2 * int(substeps.sum()) + 1), "F", None),
                ("plants", plants, (n_runs, n_parameters), "C", None),
                ("p_model", p_model, (n_parameters,), "F", None), ("s", s, (fivebar.N_SETTINGS,), "F", None),
                ("dt", dt, (1,), "F", None), ("seeds", seeds, (n_runs, self.n_seeds, 6), "C", None),
                ("out_grad", out_grad, (n_runs, self.n_seeds, n_parameters), "C", None)):
            good = isinstance(array, np.ndarray) and array.dtype == (dtype or np.float64) \
                and array.flags[f"{order}_CONTIGUOUS"] \
                and (array.size == shape[0] if len(shape) == 1 else array.shape == shape)
            if not good:
                raise ValueError(f"{self.name}: {name} must be a {order}-ordered array of shape {shape}")
        if n_runs and (targets.min() < 0 or targets.max() >= n_instants):
            raise ValueError(f"{self.name}: targets must lie in [0, {n_instants - 1}]")
        arrays = (targets, states, r, plants, p_model, s, dt, seeds, out_grad, substeps)
        return [functools.partial(self._run_block, n_instants, np.arange(i, min(i + lanes.WIDTH, n_runs)), arrays)
                for i in range(0, n_runs, lanes.WIDTH)]

    def _run_block(self, n_instants, rows, arrays):
        status = self._entry(n_instants, len(rows), rows.ctypes.data, *[array.ctypes.data for array in arrays])
        if status != 0:
            raise RuntimeError(f"{self.name} returned {status}")


@functools.lru_cache(maxsize=8)
def adjoint_kernel(n_seeds=N_SEEDS, variant="general"):
    """The adjoint sweep of ``n_seeds`` seeds through the step of ``variant`` (built the first time, cached)."""
    return AdjointKernel(n_seeds, variant)


def instant_gradients(simulator, plants, instants, seeds, indices=None):
    """Outputs at one instant per plant and the gradients of weighted sums of them, by the adjoint.

    Each plant's roll-out runs only as far as needed: plants are grouped (by
    the cheapest roll-out variant that holds ``indices`` and the parameters in
    which the plant differs from the model, ``Simulator.variant_rows``) into
    blocks of ``uncertainty.simulation.lanes.WIDTH`` in the order of their instants, and a
    block runs to its latest; its states then feed the sweep of that variant
    back from each plant's instant.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    plants : ndarray (n, n_parameters)
    instants : ndarray (n,) of int
        The instant of each plant's outputs.
    seeds : ndarray (n, n_seeds, 6)
        Per plant, weights of the six outputs (``generated.fivebar.OUTPUTS``) for each seed.
    indices : sequence of int, optional
        The parameters the gradients are taken with respect to (default all of them).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        The runs' outputs (n, n_instants, 6), NaN after the instant their block
        ran to (up to there, those of a whole run, bit for bit); y at each
        plant's instant (n, 6); and d(seed^T y)/d(plant[indices]) (n, n_seeds, len(indices)).

    Raises
    ------
    uncertainty.model.validity.PlantError
        Before any run, for a plant that is not physically admissible
        (``Simulator.check_plants``); after the runs, as ``NonFiniteError``,
        for one whose outputs or states (as ``Simulator.outputs`` says) or
        gradient are not finite.
    """
    plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
    instants = np.ascontiguousarray(instants, dtype=np.int64)
    seeds = np.ascontiguousarray(seeds, dtype=float)
    n_instants = simulator.settings.n_steps + 1
    if instants.shape != (len(plants),) or (instants.size and (instants.min() < 0 or instants.max() >= n_instants)):
        raise ValueError(f"instants must be {len(plants)} instants in [0, {n_instants - 1}], got {instants!r}")
    if seeds.ndim != 3 or seeds.shape[0] != len(plants) or seeds.shape[2] != 6:
        raise ValueError(f"seeds must have shape ({len(plants)}, n_seeds, 6), got {seeds.shape}")
    indices = list(range(fivebar.N_PARAMETERS)) if indices is None else list(indices)
    simulator.check_plants(plants)
    x0, r, p_model, s, dt = simulator._shared
    variants = simulator.variant_rows(plants, indices)
    tasks, blocks = [], []
    for variant, rows in lanes.variant_groups(variants):
        rollout = lanes.rollout_kernel(variant)  # both loaded (or built) before the threads start
        sweep = adjoint_kernel(seeds.shape[1], variant)
        for block, steps in lanes.horizon_blocks(rows, instants):
            r_block, substeps = simulator.truncated(steps)
            arrays = {"r": r_block, "substeps": substeps, "plants": np.ascontiguousarray(plants[block]),
                      "states": np.empty((len(block), 6, steps + 1)), "y": np.empty((len(block), 6, steps + 1)),
                      "targets": np.ascontiguousarray(instants[block]), "seeds": np.ascontiguousarray(seeds[block]),
                      "grad": np.empty((len(block), seeds.shape[1], fivebar.N_PARAMETERS))}
            calls = rollout.blocks(np.arange(len(block)), x0, arrays["r"], arrays["plants"], p_model, s, dt, None,
                                   arrays["states"], arrays["y"], substeps=substeps)
            calls += sweep.blocks(arrays["targets"], arrays["states"], arrays["r"], arrays["plants"], p_model, s, dt,
                                  arrays["seeds"], arrays["grad"], substeps=substeps)
            tasks.append(functools.partial(_in_order, calls))
            blocks.append((block, steps, arrays))
    lanes.run_blocks(tasks, simulator.n_threads)
    outputs = np.full((len(plants), 6, n_instants), np.nan)
    gradients = np.empty((len(plants), seeds.shape[1], len(indices)))
    for block, steps, arrays in blocks:
        validity.check_finite_rows(plants, block, simulator.times[:steps + 1], simulator.model_parameters,
                                   ((fivebar.STATE, arrays["states"]), (fivebar.OUTPUTS, arrays["y"])),
                                   joint_angles=lambda i, states=arrays["states"]: states[i, 0:2],
                                   margin=simulator.settings.singularity_margin)
        outputs[block, :, :steps + 1] = arrays["y"]
        gradients[block] = arrays["grad"][:, :, indices]
    _check_gradients(simulator, plants, instants, gradients)
    outputs = outputs.transpose(0, 2, 1)
    return outputs, outputs[np.arange(len(plants)), instants], gradients


def gradients_from_runs(simulator, plants, states, outputs, instants, seeds, indices):
    """``instant_gradients`` of plants whose whole roll-outs are at hand: the sweeps alone, no roll-out again.

    Parameters
    ----------
    simulator : uncertainty.simulation.simulate.Simulator
    plants : ndarray (n, n_parameters)
    states, outputs : ndarray (n, n_instants, 6)
        The plants' whole roll-outs, as ``Simulator.outputs`` gave them.
    instants, seeds, indices
        As for ``instant_gradients``.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        y at each plant's instant (n, 6) and d(seed^T y)/d(plant[indices])
        (n, n_seeds, len(indices)): those of ``instant_gradients`` bit for bit.

    Raises
    ------
    ValueError
        When a plant's roll-out variant (``Simulator.variant_rows``) is not the
        one its sweep differentiates (which must hold ``indices``): the sweep
        would linearise about another roll-out's states.
    uncertainty.model.validity.NonFiniteError
        For a gradient that is not finite.
    """
    plants = np.ascontiguousarray(np.atleast_2d(np.asarray(plants, dtype=float)))
    instants = np.ascontiguousarray(instants, dtype=np.int64)
    seeds = np.ascontiguousarray(seeds, dtype=float)
    indices = list(indices)
    variants, ran = simulator.variant_rows(plants, indices), simulator.variant_rows(plants)
    if np.any(variants != ran):
        row = int(np.flatnonzero(variants != ran)[0])
        raise ValueError(f"plant {row}: its roll-out ran the {ran[row]} variant, "
                         f"its sweep differentiates the {variants[row]} one")
    _, r, p_model, s, dt = simulator._shared
    tasks, blocks = [], []
    for variant, rows in lanes.variant_groups(variants):
        sweep = adjoint_kernel(seeds.shape[1], variant)
        arrays = {"states": np.ascontiguousarray(np.asarray(states)[rows].transpose(0, 2, 1)),
                  "plants": np.ascontiguousarray(plants[rows]), "targets": np.ascontiguousarray(instants[rows]),
                  "seeds": np.ascontiguousarray(seeds[rows]),
                  "grad": np.empty((len(rows), seeds.shape[1], fivebar.N_PARAMETERS))}
        tasks += sweep.blocks(arrays["targets"], arrays["states"], r, arrays["plants"], p_model, s, dt,
                              arrays["seeds"], arrays["grad"], substeps=simulator.substeps)
        blocks.append((rows, arrays))
    lanes.run_blocks(tasks, simulator.n_threads)
    gradients = np.empty((len(plants), seeds.shape[1], len(indices)))
    for rows, arrays in blocks:
        gradients[rows] = arrays["grad"][:, :, indices]
    _check_gradients(simulator, plants, instants, gradients)
    return np.asarray(outputs)[np.arange(len(plants)), instants], gradients


def _check_gradients(simulator, plants, instants, gradients):
    """``NonFiniteError`` naming the first plant whose gradient is not finite."""
    bad = ~np.all(np.isfinite(gradients), axis=(1, 2))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        label = "the plant" if len(plants) == 1 else f"plant {i} of {len(plants)}"
        raise validity.NonFiniteError(
            f"{label}: the adjoint sweep from t = {simulator.times[instants[i]]:.6g} s produced "
            "a non-finite gradient", i, {}, float(simulator.times[instants[i]]))


def _in_order(calls):
    """Run the calls one after the other (a block's roll-out, then its sweep)."""
    for call in calls:
        call()
