"""The state of one analysis, the hub every stage of the search returns to.

``AnalysisState`` runs the simulations, forward sensitivities and adjoint
sweeps the stages ask for, counts them, and registers every run's outputs in
the analysis' ``Envelope``, so that every trajectory simulated in any stage
updates every bound it betters.
"""

import numpy as np

from uncertainty.search.envelope import output_values
from uncertainty.search.pipeline import ahead
from uncertainty.simulation import adjoint
from uncertainty.simulation.adjoint import gradients_from_runs, instant_gradients
from uncertainty.simulation.sensitivity import output_sensitivities, points_per_batch

#: Simulations per batch in the stages that run thousands (memory: about 0.3 MB each).
CHUNK = 256


class AnalysisState:
    """The simulations of one analysis, with their count and the envelope they build."""

    def __init__(self, scenario, simulator, envelope, indices):
        self.scenario = scenario
        self.simulator = simulator
        self.envelope = envelope
        self.indices = list(indices)
        self.outputs = scenario.analysis.outputs
        self.n_simulations = 0
        #: Runs with sensitivities (forward, or an adjoint sweep); all of them simulations too, but the
        #: sweeps from kept runs (``hold_runs``), which reuse a simulation's states.
        self.n_sensitivity_runs = 0
        #: Gradients at one instant per run by the adjoint sweep (``uncertainty.simulation.adjoint``), where cheaper.
        self.adjoint = adjoint.preferred(self.indices)
        #: Whole runs kept for adjoint sweeps from their states (``hold_runs``): point bytes -> (states, raw).
        self._kept = {}
        #: Points (bytes) run whole by a simulation whose roll-out variant is cheaper than their sensitivity
        #: runs' (``_register_differentiated``): the nominal point, say.
        self._cheaper_runs = set()

    def plants(self, points):
        plants = np.tile(self.scenario.robot, (len(points), 1))
        plants[:, self.indices] = points
        return plants

    def _run(self, points):
        """Raw outputs (n, n_t, 6) of points (n, n_vars); touches nothing shared (runs one batch ahead)."""
        return self.simulator.outputs(self.plants(np.atleast_2d(points)))[1]

    def _run_with_states(self, points):
        """States and raw outputs, each (n, n_t, 6), of points (n, n_vars); like ``_run``."""
        return self.simulator.outputs(self.plants(np.atleast_2d(points)))

    def _register(self, points, raw):
        """Count simulated points and update the envelope; returns their outputs (n, n_outputs, n_t)."""
        points = np.atleast_2d(points)
        self.n_simulations += len(points)
        values = output_values(raw, self.outputs)
        self.envelope.update(points, values)
        whole = ~np.isnan(values).any(axis=(1, 2))
        for point in points[self._cheaper_variant(points) & whole]:
            self._cheaper_runs.add(np.asarray(point, dtype=float).tobytes())
        return values

    def _cheaper_variant(self, points):
        """Per point (n, n_vars): does a simulation run it by a cheaper roll-out variant than a sensitivity run?"""
        plants = self.plants(np.atleast_2d(points))
        return self.simulator.variant_rows(plants) != self.simulator.variant_rows(plants, self.indices)

    def _register_differentiated(self, points, raw):
        """``_register`` for sensitivity runs (forward or adjoint), whose variant holds every uncertain parameter.

        A point that a simulation runs by a cheaper roll-out variant (``Simulator.variant_rows``: the nominal
        point, which equals the model) has outputs from a sensitivity run that agree with its simulation's only
        to rounding.  The envelope takes the simulation's values, those of every other stage and of
        ``FuzzyResult.nominal``: from the simulation registered before, or from one run here.  Registering both
        would part the bounds of the alpha = 1 box, that point alone, by rounding.
        """
        points = np.atleast_2d(points)
        cheaper = self._cheaper_variant(points)
        if not cheaper.any():
            return self._register(points, raw)
        self.n_simulations += len(points)
        values = output_values(raw, self.outputs)
        self.envelope.update(points[~cheaper], values[~cheaper])
        unseen = [i for i in np.flatnonzero(cheaper)
                  if np.asarray(points[i], dtype=float).tobytes() not in self._cheaper_runs]
        if unseen:
            self.simulate(points[unseen])
        return values

    def simulate(self, points):
        """Simulate points (n, n_vars) and update the envelope.

        Returns their outputs (n, n_outputs, n_t) and raw roll-out outputs (n, n_t, 6).
        """
        raw = self._run(points)
        return self._register(points, raw), raw

    def simulate_batches(self, batches):
        """Simulate batches of points in order, each while the caller works on the one before.

        Yields
        ------
        (points, values, raw) per batch, as ``simulate`` returns them; the
        envelope is updated batch by batch, in order.
        """
        for points, raw in ahead(self._run, batches):
            yield points, self._register(points, raw), raw

    def simulate_batches_with_states(self, batches):
        """``simulate_batches`` that also yields each batch's states (n, n_t, 6): (points, values, raw, states)."""
        for points, (states, raw) in ahead(self._run_with_states, batches):
            yield points, self._register(points, raw), raw, states

    def hold_runs(self, incumbents, points, states, raw):
        """Keep the runs of ``incumbents`` (m, n_vars) for adjoint sweeps: those among a batch's, and no others.

        Of the batch's points (n, n_vars), with their states and raw outputs
        (n, n_t, 6), the runs of those among ``incumbents`` are kept, and the
        runs kept before of points no longer among them are dropped.  Sweeps at
        a kept point (``instant_sensitivities``) start from its states instead
        of running it again, where its roll-out variant is the one its sweep
        differentiates (``uncertainty.simulation.adjoint.gradients_from_runs``).  Held
        until ``forget_runs``: about 0.15 MB per point of a 1.5 s run.  A analysis
        whose gradients come from forward runs (``adjoint`` False) keeps none.
        """
        if not self.adjoint:
            return
        held = {np.asarray(point, dtype=float).tobytes() for point in np.atleast_2d(incumbents)}
        self._kept = {key: run for key, run in self._kept.items() if key in held}
        for point, state, output in zip(np.atleast_2d(np.asarray(points, dtype=float)), states, raw):
            if point.tobytes() in held:
                self._kept[point.tobytes()] = (state.copy(), output.copy())

    def forget_runs(self):
        """Drop every kept run (``hold_runs``)."""
        self._kept = {}

    def sensitivity_batches(self, batches, horizons=None):
        """Like ``simulate_batches``, for forward-sensitivity runs: yields (points, y, dy).

        The runs' outputs update the envelope like simulations (``_register_differentiated``)
        and count as such.  ``horizons``, an iterable beside ``batches``,
        gives per batch the last instant each point is needed at (its run may
        stop there: ``uncertainty.simulation.sensitivity.output_sensitivities``).
        """
        def run(batch):
            points, horizon = batch
            return output_sensitivities(self.simulator, self.plants(np.atleast_2d(points)), self.indices,
                                        horizons=horizon)

        batches = ((points, None) for points in batches) if horizons is None else zip(batches, horizons)
        for (points, _), (y, dy) in ahead(run, batches):
            self._register_differentiated(points, y)
            self.n_sensitivity_runs += len(y)
            yield points, y, dy

    def error_sensitivities(self, points, instants):
        """e1, e2 of point i at instant ``instants[i]`` and their Jacobian, from exact sensitivities.

        The runs' outputs update the envelope like simulations
        (``_register_differentiated``) and count as such.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            Errors (n, 2) and Jacobians (n, 2, n_vars).
        """
        points = np.atleast_2d(points)
        if self.adjoint:
            y, gradients = self.instant_sensitivities(points, instants)
            return y[:, 0:2], gradients
        errors = np.empty((len(points), 2))
        jacobians = np.empty((len(points), 2, len(self.indices)))
        chunk = points_per_batch(len(self.indices), self.envelope.bounds.shape[2])
        starts = range(0, len(points), chunk)
        batches = self.sensitivity_batches((points[s:s + chunk] for s in starts),
                                           horizons=(instants[s:s + chunk] for s in starts))
        for start, (_, y, dy) in zip(starts, batches):
            part = slice(start, start + len(y))
            rows = np.arange(len(y))
            errors[part], jacobians[part] = y[rows, instants[part], 0:2], dy[rows, instants[part], 0:2, :]
        return errors, jacobians

    def instant_sensitivities(self, points, instants, rows=None):
        """Raw outputs of point i at instant ``instants[i]``; gradients of e1, e2 there, or of raw row ``rows[i]``.

        By the adjoint sweep (``uncertainty.simulation.adjoint.instant_gradients``), in
        chunks, each run while the caller's thread registers the one before:
        of two seeds (e1, e2), or with ``rows`` of one (a sweep of one seed
        costs about four fifths of one of two).  The runs update the envelope
        (as far as they ran) and count as simulations and sensitivity runs.
        A point whose whole run is kept (``hold_runs``) is swept from its
        states, about half the cost: a sensitivity run, not a simulation.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            Raw outputs (n, 6) and gradients (n, 2, n_vars) of e1, e2, or with
            ``rows`` (n, 1, n_vars) of raw output ``rows[i]``.
        """
        points = np.atleast_2d(points)
        instants = np.asarray(instants, dtype=np.int64)
        seeds = np.zeros((len(points), 2 if rows is None else 1, 6))
        if rows is None:
            seeds[:, 0, 0] = seeds[:, 1, 1] = 1.0
        else:
            seeds[np.arange(len(points)), 0, np.asarray(rows, dtype=np.int64)] = 1.0
        y = np.empty((len(points), 6))
        gradients = np.empty((len(points), seeds.shape[1], len(self.indices)))
        plants = self.plants(points)
        kept = np.zeros(len(points), dtype=bool)
        if self._kept:
            kept = np.array([point.tobytes() in self._kept for point in np.asarray(points, dtype=float)], dtype=bool)
            kept &= self.simulator.variant_rows(plants) == self.simulator.variant_rows(plants, self.indices)
        if np.any(kept):
            runs = [self._kept[point.tobytes()] for point in np.asarray(points, dtype=float)[kept]]
            y[kept], gradients[kept] = gradients_from_runs(
                self.simulator, plants[kept], np.stack([state for state, _ in runs]),
                np.stack([output for _, output in runs]), instants[kept], seeds[kept], self.indices)
            self.n_sensitivity_runs += int(kept.sum())
        fresh = np.flatnonzero(~kept)

        def run(part):
            rows = fresh[part]
            return instant_gradients(self.simulator, plants[rows], instants[rows], seeds[rows], self.indices)

        parts = (slice(s, s + CHUNK) for s in range(0, len(fresh), CHUNK))
        for part, (raw, y_at, gradient) in ahead(run, parts):
            rows = fresh[part]
            self._register_differentiated(points[rows], raw)
            self.n_sensitivity_runs += len(raw)
            y[rows], gradients[rows] = y_at, gradient
        return y, gradients

    def raw_at(self, points, instants):
        """Simulate point i (of points (n, n_vars)) as far as instant ``instants[i]``, in chunks, updating the envelope.

        The runs stop at the last instant of their block of lanes
        (``Simulator.outputs`` with horizons): a candidate for one instant
        costs the part of the run it needs.  They update the envelope as far
        as they ran and count as simulations.

        Returns the raw outputs (n, 6) of point i at instant ``instants[i]``.
        """
        points = np.atleast_2d(points)
        instants = np.asarray(instants, dtype=np.int64)
        result = np.empty((len(points), 6))

        def run(part):
            return self.simulator.outputs(self.plants(points[part]), horizons=instants[part])[1]

        parts = (slice(s, s + CHUNK) for s in range(0, len(points), CHUNK))
        for part, raw in ahead(run, parts):
            self._register(points[part], raw)
            result[part] = raw[np.arange(len(raw)), instants[part]]
        return result
