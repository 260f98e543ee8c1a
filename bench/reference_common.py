"""What the reference builds of ``bench.reference`` and ``bench.reference_many`` share.

Both bound an analysis' envelope from outside, by searches that share nothing with
``uncertainty.analyze`` but the simulator and the alpha-cut boxes (``bench.reference_many``
also its envelope bookkeeping): `BoxSearch` holds those and runs points of the boxes
in chunks; the unit-box coordinates of the local searches (`unit`, `from_unit`); the
step of the kink search for the minima of e_sum = |e1| + |e2| (`forward_steps`,
`kink_step`); segments and the bisection of their jumps (`segment_points`,
`jump_is_left`); how far the sources of a build disagree (`spread`) and lie from its
result (`relative_errors`); the reading of a cache file (`read_npz`), the check of its
fingerprint (`fingerprint_offset`) and the progress lines of a build (`stage_printer`).
What each build searches, its cache key and its fingerprint are its own.
"""

import json
import pathlib
import time
import warnings

import numpy as np
from scipy.optimize import linprog

from uncertainty.model.fuzzy import alpha_cut_box
from uncertainty.model.parameters import INDEX
from uncertainty.report.versions import versions  # noqa: F401 (the builds record them)
from uncertainty.simulation.simulate import Simulator

#: Simulations per call of the roll-out (about 50 MB of outputs).
CHUNK = 512
#: Bisections of each jump: 2^-44 of the segment, a few ulps of the parameters.
JUMP_BISECTIONS = 44
#: The kink search: trust region (unit box) at the start and at the least, and forward-difference step.
KINK_INITIAL_RADIUS = 0.05
KINK_MIN_RADIUS = 1e-10
FD_STEP = 1e-6
#: A minimum of e_sum below this fraction of the peak width is taken for zero.
KINK_THRESHOLD = 1e-9


class BoxSearch:
    """The simulator, the alpha-cut boxes and the count of a build's simulations.

    Parameters
    ----------
    scenario : uncertainty.model.scenario.Scenario

    Attributes
    ----------
    boxes : numpy.ndarray (n_alpha, n_vars, 2)
        One alpha-cut box per level of ``scenario.alpha_levels``.
    levels : list of int
        The levels whose box is not a point.
    indices : list of int
        The uncertain parameters' places in a plant vector.
    nominal : numpy.ndarray (n_vars,)
        The robot's values of the uncertain parameters.
    """

    def __init__(self, scenario):
        self.scenario = scenario
        self.simulator = Simulator.from_scenario(scenario)
        self.alpha_levels = np.asarray(scenario.alpha_levels, dtype=float)
        numbers = list(scenario.fuzzy_numbers().values())
        self.boxes = np.array([alpha_cut_box(numbers, level) for level in self.alpha_levels])
        self.levels = [a for a in range(len(self.boxes)) if np.any(self.boxes[a][:, 1] > self.boxes[a][:, 0])]
        self.indices = [INDEX[name] for name in scenario.uncertain]
        self.nominal = np.asarray(scenario.robot, dtype=float)[self.indices]
        self.n_instants = scenario.simulation.n_steps + 1
        self.n_simulations = 0

    def runs(self, points):
        """Simulate points (n, n_vars) `CHUNK` at a time, counting them.

        Yields
        ------
        (slice, numpy.ndarray)
            The rows of ``points`` of one chunk and their raw outputs (m, n_instants, 6).
        """
        points = np.atleast_2d(points)
        for start in range(0, len(points), CHUNK):
            chunk = points[start:start + CHUNK]
            plants = np.tile(self.scenario.robot, (len(chunk), 1))
            plants[:, self.indices] = chunk
            raw = self.simulator.outputs(plants)[1]
            self.n_simulations += len(chunk)
            yield slice(start, start + len(chunk)), raw


def unit(box, points):
    """Points in the unit box of ``box`` (degenerate sides map to 0)."""
    width = np.where(box[:, 1] > box[:, 0], box[:, 1] - box[:, 0], 1.0)
    return (points - box[:, 0]) / width


def from_unit(box, u):
    """Points of the box from unit coordinates (clipped to [0, 1])."""
    return box[:, 0] + np.clip(u, 0.0, 1.0) * (box[:, 1] - box[:, 0])


def forward_steps(u):
    """The forward-difference step of each unit coordinate: `FD_STEP`, backwards where it would leave the box."""
    return np.where(u + FD_STEP <= 1.0, FD_STEP, -FD_STEP)


def kink_step(jacobian, e, u, radius):
    """The step du of min |e1 + J1 du| + |e2 + J2 du| within a trust region of the unit box.

    A linear program (``scipy.optimize.linprog``, HiGHS) in du and two slacks,
    which handles the kinks of |.| exactly.

    Parameters
    ----------
    jacobian : ndarray (2, n)
        d(e1, e2)/du at u.
    e : ndarray (2,)
        (e1, e2) at u.
    u : ndarray (n,)
        The point, in unit coordinates.
    radius : float
        Half the side of the trust region; du also keeps u + du in the unit box.

    Returns
    -------
    numpy.ndarray (n,) or None
        None where the program has no solution.
    """
    n = len(u)
    lower, upper = np.maximum(-radius, -u), np.minimum(radius, 1.0 - u)
    inequalities = np.block([[jacobian, -np.eye(2)], [-jacobian, -np.eye(2)]])
    found = linprog(np.r_[np.zeros(n), 1.0, 1.0], A_ub=inequalities, b_ub=np.concatenate([-e, e]),
                    bounds=[*zip(lower, upper), (0, None), (0, None)], method="highs")
    return found.x[:n] if found.success else None


def segment_points(starts, ends, n_points):
    """``n_points`` evenly spaced points (ends included) of each segment: (m, n_points, n_vars)."""
    fractions = np.linspace(0.0, 1.0, n_points)
    return starts[:, None, :] + fractions[None, :, None] * (ends - starts)[:, None, :]


def jump_is_left(middle_values, a_values, b_values, peaks):
    """Does a jump between a and b lie between a and their middle?

    True when the outputs differ more, relative to the peak widths ``peaks``
    (one per output, the first axis of the values), from a to the middle than
    from the middle to b.
    """
    scale = np.asarray(peaks)[:, None]
    return np.max(np.abs(middle_values - a_values) / scale) >= np.max(np.abs(b_values - middle_values) / scale)


def spread(stacked):
    """How far sources' bounds (n_sources, ...) disagree: max - min over them, non-finite ones left out (0 if none)."""
    finite = np.where(np.isfinite(stacked), stacked, np.nan)
    with warnings.catch_warnings():  # where no source has a bound yet: NaN, then 0
        warnings.filterwarnings("ignore", "All-NaN slice encountered", RuntimeWarning)
        return np.nan_to_num(np.nanmax(finite, axis=0) - np.nanmin(finite, axis=0))


def relative_errors(source_bounds, bounds, peaks):
    """How far a source's bounds lie from the reference's, relative to the peak widths (inf where not finite).

    ``source_bounds`` and ``bounds`` (n_outputs, n_levels, n_instants, 2); ``peaks`` (n_outputs, n_levels).
    """
    error = np.abs(source_bounds - bounds) / peaks[:, :, None, None]
    return np.where(np.isfinite(error), error, np.inf)


def fingerprint_offset(current, stored, scale):
    """The largest difference of two fingerprints relative to ``scale`` (broadcast against them)."""
    return float(np.max(np.abs(current - stored) / scale))


def read_npz(path, missing):
    """A cached reference as a dict: ``settings`` decoded from JSON, ``outputs`` and ``uncertain`` as tuples of str.

    Parameters
    ----------
    path : str or pathlib.Path
    missing : str
        The message of the ``FileNotFoundError`` raised when there is no such file (the command that builds it).
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(missing)
    with np.load(path, allow_pickle=False) as stored:
        data = {key: stored[key] for key in stored.files}
    data["settings"] = json.loads(str(data["settings"]))
    data["outputs"] = tuple(str(name) for name in data["outputs"])
    data["uncertain"] = tuple(str(name) for name in data["uncertain"])
    return data


def stage_printer(verbose, prefix=""):
    """A function that prints a message after the seconds since its creation (nothing unless ``verbose``)."""
    started = time.perf_counter()

    def say(message):
        if verbose:
            print(f"[{time.perf_counter() - started:7.1f} s] {prefix}{message}", flush=True)

    return say
