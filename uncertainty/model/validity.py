"""Physical admissibility of the plants that will be simulated, one by one or a whole box at once.

A plant vector (order of ``PARAMETERS``) is admissible when

1. its signs are physical (``SIGN_CONDITIONS``): lengths, masses and inertias
   positive; distances to the centres of mass and friction not negative; a
   parameter that has no entry there (gravity, say) may take any finite value;
2. where its geometry (``GEOMETRY``) differs from the model's, its loop closes
   at the reference joint angles of every RK4 stage time, in the model's
   assembly mode (the one ``generated.fivebar.forward_kinematics`` computes)
   and working mode, with every singularity measure
   (``generated.fivebar.singularity_measures``, named in
   ``uncertainty.model.workspace.MEASURES``) positive and at least the margin.
   A plant with the model's geometry shares the model's configurations, which
   ``uncertainty.model.trajectory.check_reachable`` has already checked.

``check_plants`` decides this for a batch of plant vectors (vectorised over
plants and instants), ``check_box`` for every plant of a box of uncertain
parameters, as a worst case over the box, and ``check_finite`` refuses the
non-finite numbers of a roll-out, naming the plant and the instant.

The loop's closure at points and over boxes (by interval arithmetic) is
``uncertainty.model.loop_geometry``'s.

CasADi and SciPy are imported inside the functions that use them, so that reading a scenario
(and refusing a bad one) does not load them.
"""

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from uncertainty.model.loop_geometry import (
    NO_CLOSURE,
    OUT_OF_MODE,
    configuration_measures,
    fails,
    point_verdicts,
    prove_geometry,
    trig,
)
from uncertainty.model.parameters import INDEX, PARAMETERS
from uncertainty.model.workspace import MEASURES

#: The parameters that set the configuration of the loop at given active angles.
GEOMETRY = ("l1_1", "l1_2", "l2_1", "l2_2", "xa_1", "xa_2")
GEOMETRY_INDICES = tuple(INDEX[name] for name in GEOMETRY)

# (names, must be positive (else: not negative), what they are); names absent from PARAMETERS are skipped.
_SIGN_TABLE = (
    (("l1_1", "l1_2", "l2_1", "l2_2"), True, "a link length"),
    (("m1_1", "m1_2", "m2_1", "m2_2"), True, "a mass"),
    (("I1_1", "I1_2", "I2_1", "I2_2"), True, "an inertia"),
    (("r1_1", "r1_2", "r2_1", "r2_2"), False, "a distance from a joint to a centre of mass"),
    (("v1", "v2"), False, "a viscous friction coefficient"),
    (("d1", "d2"), False, "a Coulomb friction torque"),
    (("m_payload",), False, "a payload mass"),
)
#: name -> (strictly positive?, what it is), for the names of ``PARAMETERS`` that have a sign.
SIGN_CONDITIONS = MappingProxyType({name: (positive, what) for names, positive, what in _SIGN_TABLE
                                    for name in names if name in INDEX})
_SIGNED = np.array([INDEX[name] for name in SIGN_CONDITIONS], dtype=int)
_STRICT = np.array([SIGN_CONDITIONS[name][0] for name in SIGN_CONDITIONS], dtype=bool)

#: Enclosures (sub-box x instant) that ``check_box`` may compute before it gives up.
MAX_BOX_EVALUATIONS = 2_000_000



class PlantError(ValueError):
    """A plant that is not physically admissible, or whose roll-out is not finite.

    Attributes
    ----------
    index : int
        The plant's row in its batch.
    parameters : dict
        The parameter values (name -> value) the message names.
    time : float or None
        The instant at fault (s), when there is one.
    """

    def __init__(self, message, index, parameters, time=None):
        super().__init__(message)
        self.index = index
        self.parameters = dict(parameters)
        self.time = time


class NonFiniteError(PlantError):
    """A roll-out that produced a NaN or an infinite number."""


class BoxError(ValueError):
    """A box of uncertain parameters holding plants that are not admissible.

    The message starts with the dotted key of the parameter at fault
    (``fuzzy.dispersion.NAME`` by default).

    Attributes
    ----------
    name : str
        That parameter.
    parameters : dict
        The values (name -> value, the others nominal) of a plant of the box
        that fails; empty when the box was refused as not provable.
    time : float or None
        The first instant at which that plant fails its geometry (s).
    """

    def __init__(self, message, name, parameters=None, time=None):
        super().__init__(message)
        self.name = name
        self.parameters = dict(parameters or {})
        self.time = time


@dataclass(frozen=True)
class BoxProof:
    """How ``check_box`` proved a box admissible.

    Attributes
    ----------
    geometric : tuple of str
        The uncertain geometric parameters (none: only signs were checked).
    sub_boxes : int
        Sub-boxes of the branch and bound, summed over instants (the number of
        instants when no bisection was needed).
    evaluations : int
        Interval enclosures computed (one per sub-box and instant).
    """

    geometric: tuple
    sub_boxes: int
    evaluations: int


# ---------------------------------------------------------------------------------------------------------------------
# Messages

def _value(name, value):
    from generated import fivebar
    unit = fivebar.UNITS.get(name, "")
    return f"{name} = {value:.6g}" + (f" {unit}" if unit else "")


def _label(index, n_plants, labels):
    if labels is not None:
        return labels[index]
    return "the plant" if n_plants == 1 else f"plant {index} of {n_plants}"


def _sign_text(positive, what):
    return f"{what} must be {'positive' if positive else 'zero or positive'}"


# ---------------------------------------------------------------------------------------------------------------------
# Exact point test


def _failure_text(geometry, k, kind, which, value, trig, times, margin):
    """What goes wrong at instant k of the configuration of ``geometry`` (one point)."""
    t = f"t = {times[k]:.6g} s"
    if kind == NO_CLOSURE:
        l21, l22 = geometry[2], geometry[3]
        _, _, rho = configuration_measures(geometry, *(c[k] for c in trig))
        return (f"the loop cannot close at {t} (B1 and B2 are {float(rho):.4g} m apart, the distal links reach "
                f"from |l2_1 - l2_2| = {abs(l21 - l22):.4g} m to l2_1 + l2_2 = {l21 + l22:.4g} m)")
    if kind == OUT_OF_MODE:
        return f"the configuration at {t} leaves the working mode ({MEASURES[which]} measure {value:.3g} <= 0)"
    return (f"the configuration at {t} comes within the singularity margin ({MEASURES[which]} measure "
            f"{value:.3g} < margin {margin:g})")


def _reduce_witness(point, nominal, trig, margin, lower=None, upper=None):
    """The entries of a failing geometry that make it fail, and the point that shows it.

    With ``lower`` and ``upper`` (the box), each off-nominal entry first moves
    to the end of its interval on its side of nominal where the point still
    fails there.  Then an entry that fails alone (the others nominal) is the
    culprit; else entries are reset to nominal, one at a time and pass after
    pass, as long as the point still fails, so that each remaining one is
    needed: with any of them reset, the point passes.

    Returns
    -------
    (numpy.ndarray, list of int)
        The reduced point and its culprits (indices into ``GEOMETRY``; empty
        when the nominal geometry itself fails).
    """
    reduced = point.copy()
    off = [j for j in range(6) if point[j] != nominal[j]]
    if lower is not None:
        for j in off:
            trial = reduced.copy()
            trial[j] = lower[j] if reduced[j] < nominal[j] else upper[j]
            if fails(trial, trig, margin)[0]:
                reduced = trial
    alone = np.tile(nominal, (len(off), 1))
    alone[np.arange(len(off)), off] = reduced[off]
    failing_alone = [j for j, fails in zip(off, fails(alone, trig, margin)) if fails]
    if failing_alone:
        j = failing_alone[0]
        point = nominal.copy()
        point[j] = reduced[j]
        return point, [j]
    culprits = list(off)
    changed = True
    while changed:
        changed = False
        for j in list(culprits):
            trial = reduced.copy()
            trial[j] = nominal[j]
            if fails(trial, trig, margin)[0]:
                reduced, changed = trial, True
                culprits.remove(j)
    return reduced, culprits


# ---------------------------------------------------------------------------------------------------------------------
# Interval arithmetic


# ---------------------------------------------------------------------------------------------------------------------
# Public checks

def _as_plants(plants):
    plants = np.atleast_2d(np.asarray(plants, dtype=float))
    if plants.ndim != 2 or plants.shape[1] != len(PARAMETERS):
        raise ValueError(f"plants must have shape (n_samples, {len(PARAMETERS)}), got {plants.shape}")
    return plants


def _reference(reference_angles, times):
    qa = np.asarray(reference_angles, dtype=float)
    times = np.asarray(times, dtype=float)
    if qa.ndim != 2 or qa.shape[0] != 2 or times.shape != (qa.shape[1],):
        raise ValueError(f"reference_angles must have shape (2, n) and times (n,), got {qa.shape} and "
                         f"{times.shape}")
    return qa, trig(qa), times


def check_plants(plants, reference_angles, times, model_parameters, margin, labels=None):
    """Refuse the first plant of a batch that is not physically admissible.

    Parameters
    ----------
    plants : array_like (n_plants, n_parameters)
    reference_angles : array_like (2, n)
        The reference active angles at the RK4 stage times.
    times : array_like (n,)
        Those stage times (s), for the messages.
    model_parameters : array_like (n_parameters,)
        The model (controller) parameters; a plant with their geometry is not
        checked geometrically (its configurations are the model's).
    margin : float
        Least admissible singularity measure.
    labels : sequence of str, optional
        How the messages call each plant (default ``"plant i of n"``, or
        ``"the plant"`` for a batch of one).

    Raises
    ------
    PlantError
        Naming the plant, the parameter(s) at fault with their values and,
        for the geometry, the first instant at fault.
    """
    plants = _as_plants(plants)
    model = np.asarray(model_parameters, dtype=float)
    n = len(plants)
    finite = np.isfinite(plants)
    if not finite.all():
        i, j = np.argwhere(~finite)[0]
        raise PlantError(f"{_label(i, n, labels)}: {PARAMETERS[j]} = {plants[i, j]}, but every parameter must be "
                         f"finite", i, {PARAMETERS[j]: plants[i, j]})
    signed = plants[:, _SIGNED]
    bad = np.where(_STRICT, signed <= 0, signed < 0)
    if bad.any():
        i, column = np.argwhere(bad)[0]
        name = PARAMETERS[_SIGNED[column]]
        raise PlantError(f"{_label(i, n, labels)}: {_value(name, signed[i, column])}, but "
                         f"{_sign_text(*SIGN_CONDITIONS[name])}", i, {name: signed[i, column]})
    geometry = plants[:, GEOMETRY_INDICES]
    nominal = model[list(GEOMETRY_INDICES)]
    rows = np.flatnonzero(np.any(geometry != nominal, axis=1))
    if not rows.size:
        return
    qa, trig, times = _reference(reference_angles, times)
    unique, inverse = np.unique(geometry[rows], axis=0, return_inverse=True)
    inverse = inverse.ravel()
    if len(unique) > 1:
        # Often the batch's bounding box is proven at once, cheaper than every plant at every instant.
        budget = len(unique) * len(times) // 4
        verdict, *_ = prove_geometry(unique.min(axis=0), unique.max(axis=0), nominal, trig, qa, margin, budget,
                                      search=False)
        if verdict == "proven":
            return
    first, kind, which, value = point_verdicts(unique, trig, margin)
    failing = first[inverse] >= 0
    if not failing.any():
        return
    i = int(rows[np.argmax(failing)])
    u = inverse[np.argmax(failing)]
    f, kind, which, value = first[u], kind[u], which[u], value[u]
    # Name the values that make the plant fail; the failure described is the plant's own.
    _, culprits = _reduce_witness(geometry[i], nominal, trig, margin)
    culprits = culprits or [j for j in range(6) if geometry[i, j] != nominal[j]]
    names = {GEOMETRY[j]: float(geometry[i, j]) for j in culprits}
    assignments = ", ".join(_value(name, v) for name, v in names.items())
    raise PlantError(f"{_label(i, n, labels)}: with {assignments}, "
                     f"{_failure_text(geometry[i], f, kind, which, value, trig, times, margin)}", i, names,
                     float(times[f]))


def check_box(names, lower, upper, robot, reference_angles, times, margin, key="fuzzy.dispersion", robot_key="robot",
              max_evaluations=MAX_BOX_EVALUATIONS):
    """Prove every plant of a box of uncertain parameters admissible, or refuse the box.

    The signs are monotone: checked at the lower end of each interval (and at
    the robot's value for the parameters that are not uncertain).  The
    geometry, where a geometric parameter is uncertain, is proven by interval
    arithmetic and bisection at every instant (see the module's docstring);
    no sample of the box stands in for the box.

    Parameters
    ----------
    names : sequence of str
        The uncertain parameters.
    lower, upper : array_like (len(names),)
        Their intervals.
    robot : array_like (n_parameters,)
        The nominal robot (the model), which gives every other parameter.
    reference_angles : array_like (2, n)
        The reference active angles at the RK4 stage times.
    times : array_like (n,)
        Those stage times (s).
    margin : float
        Least admissible singularity measure.
    key : str or Mapping
        Dotted key the messages of an uncertain parameter start with:
        ``key.NAME``, or ``key[NAME]`` when a mapping (each parameter's own table).
    robot_key : str
        Dotted key of the others: ``robot_key.NAME``.
    max_evaluations : int
        Interval enclosures (sub-box x instant) allowed before the box is
        refused as not provable.

    Returns
    -------
    BoxProof

    Raises
    ------
    BoxError
        Naming the parameter at fault, the end of its interval (its value) and,
        for the geometry, the instant and what fails there.
    """
    names = tuple(names)
    lower, upper = (np.asarray(a, dtype=float).ravel() for a in (lower, upper))
    robot = np.asarray(robot, dtype=float)
    keys = dict(key) if isinstance(key, Mapping) else {name: f"{key}.{name}" for name in names}
    unknown = [name for name in names if name not in INDEX]
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; valid names: {', '.join(PARAMETERS)}")
    if lower.shape != (len(names),) or upper.shape != (len(names),):
        raise ValueError(f"lower and upper must have one entry per name ({len(names)}), got {lower.shape} and "
                         f"{upper.shape}")
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower <= upper)):
        raise ValueError(f"the box must have finite intervals with lower <= upper, got {lower} and {upper}")
    position = {name: i for i, name in enumerate(names)}
    for name, (positive, what) in SIGN_CONDITIONS.items():
        value = lower[position[name]] if name in position else robot[INDEX[name]]
        if (value <= 0) if positive else (value < 0):
            where = f"{keys[name]}: at the lower end of its interval, " if name in position else f"{robot_key}.{name}: "
            raise BoxError(f"{where}{_value(name, value)}, but {_sign_text(positive, what)}", name, {name: value})

    low, high = robot.copy(), robot.copy()
    for i, name in enumerate(names):
        low[INDEX[name]], high[INDEX[name]] = lower[i], upper[i]
    columns = list(GEOMETRY_INDICES)
    g_low, g_high, nominal = low[columns], high[columns], robot[columns]
    geometric = tuple(name for j, name in enumerate(GEOMETRY) if g_low[j] != nominal[j] or g_high[j] != nominal[j])
    if not geometric:
        return BoxProof((), 0, 0)
    qa, trig, times = _reference(reference_angles, times)
    verdict, witness, sub_boxes, evaluations = prove_geometry(g_low, g_high, nominal, trig, qa, margin,
                                                               max_evaluations)
    if verdict == "proven":
        return BoxProof(geometric, sub_boxes, evaluations)
    if verdict == "undecided":
        widest = GEOMETRY[int(np.argmax(g_high - g_low))]
        key_of_widest = keys.get(widest, f"{robot_key}.{widest}")
        raise BoxError(f"{key_of_widest}: cannot prove within {max_evaluations} interval evaluations that the loop "
                       f"of every plant of the box closes beyond the singularity margin {margin:g} at every instant "
                       f"(the box reaches the limit within rounding); narrow the interval of {widest} or of "
                       f"{', '.join(n for n in geometric if n != widest) or 'the other lengths'}", widest)
    point, culprits = _reduce_witness(witness, nominal, trig, margin, g_low, g_high)
    f, kind, which, value = (a[0] for a in point_verdicts(point, trig, margin))
    failure = _failure_text(point, f, kind, which, value, trig, times, margin)
    values, time = {GEOMETRY[j]: float(point[j]) for j in culprits}, float(times[f])
    if not culprits:
        raise BoxError(f"{robot_key}: the nominal robot: {failure}", GEOMETRY[0], values, time)

    def where(j):
        return ("at the lower end of its interval" if point[j] == g_low[j] else
                "at the upper end of its interval" if point[j] == g_high[j] else
                f"inside its interval [{g_low[j]:.6g}, {g_high[j]:.6g}]")

    first = GEOMETRY[culprits[0]]
    first_key = keys.get(first, f"{robot_key}.{first}")
    if len(culprits) == 1:
        message = f"{first_key}: {where(culprits[0])}, {_value(first, point[culprits[0]])}, {failure}"
    else:
        parts = [f"{_value(GEOMETRY[j], point[j])} ({where(j)})" for j in culprits]
        message = f"{first_key}: with {', '.join(parts[:-1])} and {parts[-1]}, {failure}"
    raise BoxError(message, first, values, time)


def _non_default(plant, model):
    """The plant's values that differ from the model's, as text and as a dict."""
    values = {name: float(plant[j]) for j, name in enumerate(PARAMETERS) if plant[j] != model[j]}
    text = ", ".join(_value(name, v) for name, v in values.items()) or "the model's parameters"
    return text, values


def _closure_diagnosis(plant, model, qa, k, margin, times, label):
    """Why a roll-out turned non-finite at instant k, from its joint angles qa (2, n_instants), or None."""
    if k < 1:
        return None
    last = qa[:, k - 1]
    predicted = 2 * last - qa[:, k - 2] if k >= 2 else last  # where the motion was heading
    if not (np.all(np.isfinite(last)) and np.all(np.isfinite(predicted))):
        return None
    columns = list(GEOMETRY_INDICES)
    for geometry, whose in ((plant[columns], label),
                            (model[columns], f"the controller's model (the nominal geometry) at the joint angles of "
                                             f"{label}")):
        closes_last, measures, _ = configuration_measures(geometry, *trig(last[:, None]))
        closes_next, _, _ = configuration_measures(geometry, *trig(predicted[:, None]))
        least = float(measures[:, 0].min()) if closes_last[0] else -np.inf
        if not closes_next[0] or least < margin:
            j = int(measures[:, 0].argmin())
            if not closes_last[0]:
                state = "its loop did not close"
            else:
                state = f"its {MEASURES[j]} measure was {least:.3g}"
                if not closes_next[0]:
                    state += ", and the joint angles were heading where it cannot close"
            return (f"the loop closure of {whose} fails at t = {times[k]:.6g} s: the tracking error took the "
                    f"configuration out of the closable region (at t = {times[k - 1]:.6g} s, the last finite "
                    f"instant, qa = ({last[0]:.4g}, {last[1]:.4g}) rad, {state})")
    return None


def check_finite_rows(plants, rows, times, model_parameters, arrays, joint_angles=None, margin=0.0):
    """``check_finite`` on the runs of ``plants[rows]`` alone, naming each by its row in ``plants``.

    For runs made apart from their batch (a block of lanes that stopped at its
    horizon): ``arrays`` and ``joint_angles`` hold only those runs, in the
    order of ``rows``; the error's message and index are those of the whole batch.
    """
    rows = np.asarray(rows)
    n_plants = len(plants)
    labels = [_label(int(i), n_plants, None) for i in rows]
    try:
        check_finite(plants[rows], times, model_parameters, arrays, joint_angles, margin, labels)
    except NonFiniteError as error:
        raise NonFiniteError(str(error), int(rows[error.index]), error.parameters, error.time) from None


def check_finite(plants, times, model_parameters, arrays, joint_angles=None, margin=0.0, labels=None):
    """Refuse a roll-out holding a NaN or an infinite number, naming the first plant and instant.

    Parameters
    ----------
    plants : ndarray (n_plants, n_parameters)
    times : ndarray (n_instants,)
    model_parameters : ndarray (n_parameters,)
    arrays : sequence of (sequence of str, ndarray (n_plants, n_quantities, n_instants))
        The roll-out's arrays with the names of their quantities; the time
        series of each quantity contiguous (as the lane kernels write them).
    joint_angles : callable, optional
        ``joint_angles(i)``: the active angles (2, n_instants) of run i, to
        tell whether its loop closure failed.
    margin : float
        The singularity margin, for that diagnosis.
    labels : sequence of str, optional
        As in ``check_plants``.

    Raises
    ------
    NonFiniteError
        Naming the plant (its row and its values that differ from the model's),
        the first non-finite quantity and instant and, when its configuration
        left the closable region there, saying so.
    """
    first = None
    for quantities, array in arrays:
        # A sum is non-finite whenever one term is (an overflow only sends us to the exact test).
        with np.errstate(over="ignore", invalid="ignore"):
            sums = array.sum(axis=2)
        if np.all(np.isfinite(sums)):
            continue
        for i in np.flatnonzero(~np.all(np.isfinite(sums), axis=1)):
            bad = ~np.isfinite(array[i])
            if not bad.any():
                continue
            instants = np.where(bad.any(axis=1), bad.argmax(axis=1), array.shape[2])
            q = int(instants.argmin())
            candidate = (int(i), int(instants[q]), quantities[q], float(array[i, q, instants[q]]))
            if first is None or candidate[:2] < first[:2]:
                first = candidate
            break  # rows come in order: the first bad row of this array is its candidate
    if first is None:
        return
    plants, model = np.atleast_2d(plants), np.asarray(model_parameters, dtype=float)
    i, k, quantity, value = first
    text, values = _non_default(plants[i], model)
    label = f"{_label(i, len(plants), labels)} ({text})"
    produced = f"the roll-out produced {quantity} = {value} at t = {times[k]:.6g} s"
    diagnosis = None
    if joint_angles is not None:
        diagnosis = _closure_diagnosis(plants[i], model, np.asarray(joint_angles(i)), k, margin, times, label)
    message = f"{diagnosis}; {produced}" if diagnosis else f"{label}: {produced}"
    raise NonFiniteError(message, i, values, float(times[k]))
