"""Many small SLSQP problems solved in lockstep, each round's evaluations in one batch.

One SLSQP solve of a bound asks for a dozen or so values and gradients, each a
roll-out up to its instant; alone, through a compiled function of one plant,
each costs milliseconds (pick-and-place under PID at 1.1 s: 1.5 ms a value,
14.9 ms a Jacobian).  The simulator's lanes run many plants at once for a
fraction of that each (0.8 ms a plant and its gradient by the adjoint).  So
every problem's SLSQP runs in a thread of its own that hands its point to a
coordinator and waits; once every live problem is waiting, the coordinator
evaluates all their points in one call, in the order of the problems, and
wakes them.  Each problem follows exactly the iterates it would alone (SLSQP is
deterministic and sees only its own values), and each batch holds the requests
of every live problem of its group, so the batches, and with them the order in
which points reach the envelope, are the same in every run.
"""

import threading

import numpy as np
from scipy.optimize import minimize

#: Problems run at once (threads): each round's batch holds at most this many points.
GROUP = 256


class LastPoint:
    """``function(u)``, evaluated once per point: SLSQP asks for the objective and its gradient (or a constraint) at
    the same point in turn."""

    def __init__(self, function):
        self._function, self._point, self._value = function, None, None

    def __call__(self, u):
        if self._point is None or not np.array_equal(self._point, u):
            self._point, self._value = np.array(u, dtype=float), self._function(u)
        return self._value


class _Abort(Exception):
    """Raised in the problems' threads once the coordinator's evaluation has failed."""


def maximise_in_lockstep(starts, bounds, evaluate, options):
    """Maximise many objectives by SLSQP from their starts, evaluating them together.

    Parameters
    ----------
    starts : sequence of ndarray (n_vars,)
        Each problem's start.
    bounds : sequence of sequence of (float, float)
        Each problem's box, as ``scipy.optimize.minimize`` takes it.
    evaluate : callable
        ``evaluate(problems, points)`` with the problems' indices (m,) and their points (m, n_vars) returns the
        objectives (m,) and their gradients (m, n_vars) there.
    options : dict
        SLSQP's options (``maxiter``, ``ftol``).

    Returns
    -------
    list of ndarray
        Each problem's final point, clipped to its box.
    """
    finals = [None] * len(starts)
    for first in range(0, len(starts), GROUP):
        group = range(first, min(len(starts), first + GROUP))
        _solve_group(group, starts, bounds, evaluate, options, finals)
    return finals


def _solve_group(group, starts, bounds, evaluate, options, finals):
    """Run the problems ``group`` in threads until each has ended; their final points go to ``finals``.

    A problem's thread posts its point and waits on an event of its own (no thread is woken for
    another's result); the coordinator is woken once every live problem has posted or ended.
    """
    all_posted = threading.Condition()
    pending, errors = {}, []
    results = {i: None for i in group}
    answered = {i: threading.Event() for i in group}
    live = {"count": len(group)}

    def request(i, point):
        answered[i].clear()
        with all_posted:
            pending[i] = point
            if len(pending) == live["count"]:
                all_posted.notify()
        answered[i].wait()
        if results[i] is None:
            raise _Abort
        return results[i]

    def solve(i):
        value_and_gradient = LastPoint(lambda u: request(i, np.array(u, dtype=float)))
        try:
            solution = minimize(lambda u: -value_and_gradient(u)[0], starts[i], jac=lambda u: -value_and_gradient(u)[1],
                                method="SLSQP", bounds=bounds[i], options=options)
            lower, upper = np.array(bounds[i], dtype=float).T
            finals[i] = np.clip(solution.x, lower, upper)
        except _Abort:
            pass
        except Exception as error:  # noqa: BLE001 -- handed to the coordinator, raised there
            with all_posted:
                errors.append(error)
        finally:
            with all_posted:
                live["count"] -= 1
                if len(pending) == live["count"]:
                    all_posted.notify()

    threads = [threading.Thread(target=solve, args=(i,), daemon=True) for i in group]
    for thread in threads:
        thread.start()
    failure = None
    while True:
        with all_posted:
            all_posted.wait_for(lambda: len(pending) == live["count"])
            if live["count"] == 0:
                break
            batch = sorted(pending)
            points = np.stack([pending.pop(i) for i in batch])
            failed = failure is not None or bool(errors)
        if not failed:
            try:
                values, gradients = evaluate(np.array(batch), points)
            except Exception as error:  # noqa: BLE001 -- raised once every thread has ended
                failure = error
        for j, i in enumerate(batch):
            results[i] = None if failed or failure is not None else (float(values[j]), np.asarray(gradients[j]))
            answered[i].set()
    for thread in threads:
        thread.join()
    if failure is not None:
        raise failure
    if errors:
        raise errors[0]
