"""The fuzzy response: bounds per output, alpha-level and instant, saved as plain files.

Files (no pickles): ``envelope.csv`` (the contract: ``output,alpha,t,lower,upper``),
``meta.json`` (settings, counts, versions, seed, wall time) and ``arrays.npz``
(bounds, the parameter vectors attaining them, boxes, reference).
"""

import json
import pathlib
from dataclasses import dataclass, field

import numpy as np

from uncertainty.report import contribution_plots, contribution_table, plots
from uncertainty.report.versions import versions

ARRAYS = ("t", "bounds", "arguments", "boxes", "nominal", "xy_reference", "qd", "robot")
#: Arrays saved when present (results of older versions lack them).
OPTIONAL_ARRAYS = ("width_contributions", "substeps")


def motion_end(trajectory):
    """Time the reference comes to rest (s), when a trajectory's settings say so, else None.

    Parameters
    ----------
    trajectory : dict
        The trajectory's settings (``Trajectory.describe()``, or those saved in meta.json).

    Returns
    -------
    float or None
    """
    if isinstance(trajectory.get("motion_time"), (int, float)):
        return float(trajectory["motion_time"])
    if trajectory.get("kind") == "via_points" and trajectory.get("times"):
        return float(max(trajectory["times"]))
    return None


@dataclass(frozen=True)
class FuzzyResult:
    """Result of ``uncertainty.analyze``.

    Attributes
    ----------
    t : (n_instants,) time (s).
    outputs : names of the outputs (first axis of ``bounds``).
    alpha_levels : the alpha-levels (second axis).
    bounds : (n_outputs, n_alpha, n_instants, 2) lower and upper bounds.
    arguments : (n_outputs, n_alpha, n_instants, 2, n_uncertain) parameter vectors attaining them.
    uncertain : names of the uncertain parameters (last axis of ``arguments``).
    boxes : (n_alpha, n_uncertain, 2) alpha-cut boxes.
    nominal : (n_outputs, n_instants) outputs of the nominal simulation.
    xy_reference, qd : (n_instants, 2) reference path and joint references.
    robot : nominal parameter vector.
    n_simulations : trajectories simulated.
    counts : bounds certified, polished, improved by the polish, ...
    settings : the scenario as plain settings.
    seed : the seed of the global search.
    wall_s : wall time of the analysis (s).
    width_contributions : (n_outputs, n_alpha, n_instants, n_uncertain) each parameter's first-order
        contribution to the envelope's width (``uncertainty.search.contributions``), or None.
    integration : how the runs were integrated and the bounds' discretisation error (meta.json's
        ``integration``: ``error_estimate`` per output as a fraction of its peak width, ``tolerance``,
        ``met``, the schedule as runs of equal ``substeps``), or None (a result from before it was kept).
    substeps : (n_instants - 1,) RK4 steps in each output interval, or None.
    """

    t: np.ndarray
    outputs: tuple
    alpha_levels: tuple
    bounds: np.ndarray
    arguments: np.ndarray
    uncertain: tuple
    boxes: np.ndarray
    nominal: np.ndarray
    xy_reference: np.ndarray
    qd: np.ndarray
    robot: np.ndarray
    n_simulations: int
    counts: dict
    settings: dict
    seed: int
    wall_s: float
    versions: dict = field(default_factory=versions)
    width_contributions: np.ndarray = None
    integration: dict = None
    substeps: np.ndarray = None

    def bound(self, output, alpha_level):
        """(n_instants, 2) bounds of one output at one alpha-level."""
        if output not in self.outputs:
            raise KeyError(f"output {output!r} not in this result; available: {', '.join(self.outputs)}")
        matches = [i for i, a in enumerate(self.alpha_levels) if abs(a - alpha_level) < 1e-12]
        if not matches:
            raise KeyError(f"alpha-level {alpha_level!r} not in this result; available: {self.alpha_levels}")
        return self.bounds[self.outputs.index(output), matches[0]]

    def contributions(self, output, alpha_level):
        """Each fuzzy parameter's share of the envelope width of one output at one level.

        Returns
        -------
        numpy.ndarray (n_instants, n_uncertain)
            Rows sum to 1 where the width is positive and are 0 where it is 0;
            columns in the order of ``uncertain``.  The definition and its limits
            at switching surfaces: ``uncertainty.search.contributions``.
        """
        if self.width_contributions is None:
            raise ValueError("this result has no contributions (it was saved by an older version)")
        self.bound(output, alpha_level)  # names the output or level when unknown
        level = [i for i, a in enumerate(self.alpha_levels) if abs(a - alpha_level) < 1e-12][0]
        return contribution_table.shares(self.width_contributions[self.outputs.index(output), level])

    def contribution_table(self, top=None):
        """Text table ranking the fuzzy parameters by their largest share of the width (``ranking_table``)."""
        if self.width_contributions is None:
            raise ValueError("this result has no contributions (it was saved by an older version)")
        shares = contribution_table.shares(self.width_contributions)
        return contribution_table.ranking_table(self.t, shares, self.bounds, self.outputs, self.alpha_levels,
                                                self.uncertain, top=top)

    def plot_contributions(self, alpha_level=None, axes=None, top=contribution_plots.DEFAULT_TOP):
        """Each fuzzy parameter's share of the width over time, stacked, one panel per output.

        Parameters
        ----------
        alpha_level : float, optional
            Default: the widest level (the smallest alpha).
        axes : sequence of matplotlib.axes.Axes, optional
            One per output.
        top : int
            Parameters drawn by name (largest share first); the others are summed as "others".
        """
        level = min(self.alpha_levels) if alpha_level is None else alpha_level
        return contribution_plots.contribution_shares(
            self.t, {output: self.contributions(output, level) for output in self.outputs}, self.uncertain, level,
            axes=axes, top=top, motion_end=self._motion_end())

    def peak_envelope(self):
        """{output: {alpha: max over t of (upper - lower)}}."""
        return {o: {a: float(np.max(self.bounds[i, k, :, 1] - self.bounds[i, k, :, 0]))
                    for k, a in enumerate(self.alpha_levels)} for i, o in enumerate(self.outputs)}

    def meta(self):
        """The content of ``meta.json``."""
        return {"wall_s": self.wall_s, "n_simulations": self.n_simulations, "settings": self.settings,
                "versions": self.versions, "seed": self.seed, "counts": self.counts,
                "outputs": list(self.outputs), "alpha_levels": list(self.alpha_levels),
                "uncertain": list(self.uncertain), "peak_envelope": self.peak_envelope(),
                "integration": self.integration}

    def envelope_rows(self):
        """Rows (output, alpha, t, lower, upper) of ``envelope.csv``."""
        for i, output in enumerate(self.outputs):
            for k, alpha_level in enumerate(self.alpha_levels):
                for n, t in enumerate(self.t):
                    yield output, alpha_level, t, self.bounds[i, k, n, 0], self.bounds[i, k, n, 1]

    def to_csv(self, path):
        """Write ``envelope.csv``: header ``output,alpha,t,lower,upper``, one row per output, level, instant."""
        with open(path, "w") as handle:
            handle.write("output,alpha,t,lower,upper\n")
            for output, alpha_level, t, lower, upper in self.envelope_rows():
                handle.write(f"{output},{alpha_level:.17g},{t:.17g},{lower:.17g},{upper:.17g}\n")

    def to_xarray(self):
        """The bounds as a labelled dataset (``envelope.nc``; see ``uncertainty.report.xarray_io.result_dataset``).

        Returns
        -------
        xarray.Dataset
            ``bounds`` with dimensions ``output, alpha, t, bound`` (``bound`` = lower,
            upper), ``nominal`` (output, t), ``n_simulations`` and ``wall_s``.
        """
        from uncertainty.report import xarray_io

        return xarray_io.result_dataset(self)

    def save(self, directory):
        """Write envelope.csv, meta.json and arrays.npz into ``directory``."""
        directory = pathlib.Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.to_csv(directory / "envelope.csv")
        arrays = {name: getattr(self, name) for name in ARRAYS + OPTIONAL_ARRAYS if getattr(self, name) is not None}
        np.savez_compressed(directory / "arrays.npz", **arrays)
        (directory / "meta.json").write_text(json.dumps(self.meta(), indent=2) + "\n")

    @classmethod
    def load(cls, directory):
        """Read a result written by ``save``."""
        directory = pathlib.Path(directory)
        meta = json.loads((directory / "meta.json").read_text())
        with np.load(directory / "arrays.npz") as arrays:
            data = {name: arrays[name] for name in ARRAYS}
            data.update({name: arrays[name] for name in OPTIONAL_ARRAYS if name in arrays.files})
        return cls(outputs=tuple(meta["outputs"]), alpha_levels=tuple(meta["alpha_levels"]),
                   uncertain=tuple(meta["uncertain"]), n_simulations=meta["n_simulations"], counts=meta["counts"],
                   settings=meta["settings"], seed=meta["seed"], wall_s=meta["wall_s"], versions=meta["versions"],
                   integration=meta.get("integration"), **data)

    def _bounds_of(self, output):
        if output not in self.outputs:
            raise KeyError(f"output {output!r} not in this result; available: {', '.join(self.outputs)}")
        return self.bounds[self.outputs.index(output)]

    def _trajectory_settings(self):
        trajectory = self.settings.get("trajectory") if isinstance(self.settings, dict) else None
        return trajectory if isinstance(trajectory, dict) else {}

    def _motion_end(self):
        """Time the reference comes to rest (s), when the trajectory's settings say so."""
        return motion_end(self._trajectory_settings())

    def _fuzzy_context(self):
        """Keyword arguments that let a figure say what was fuzzy and when the motion ends."""
        fuzzy = self.settings.get("fuzzy") if isinstance(self.settings, dict) else None
        return {"uncertain": tuple(self.uncertain), "fuzzy": fuzzy, "motion_end": self._motion_end()}

    def _nominal_of(self, output):
        return self.nominal[self.outputs.index(output)]

    def plot_workspace(self, ax=None, via_points=None):
        """Fig. 6: the reference path (its kind in the title), its start and end, the robot at t = 0.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
        via_points : array_like (m, 2), optional
            Points to mark on the path (m); by default those of a ``via_points`` trajectory.
        """
        trajectory = self._trajectory_settings()
        via_times = None
        if via_points is None and trajectory.get("kind") == "via_points" and trajectory.get("points"):
            via_points, via_times = trajectory["points"], trajectory.get("times")
        return plots.workspace(self.xy_reference, self.robot, self.qd[0], ax=ax, kind=trajectory.get("kind"),
                               via_points=via_points, via_times=via_times)

    def plot_joint_reference(self, ax=None):
        """Fig. 7."""
        return plots.joint_reference(self.t, self.qd, ax=ax, motion_end=self._motion_end())

    def plot_joint_error(self, axes=None, cmap=plots.DEFAULT_COLORMAP):
        """Fig. 8 (needs outputs e1 and e2); the title names the fuzzy parameters."""
        return plots.joint_error(self.t, {o: self._bounds_of(o) for o in ("e1", "e2")}, self.alpha_levels, axes,
                                 nominal={o: self._nominal_of(o) for o in ("e1", "e2")}, cmap=cmap,
                                 **self._fuzzy_context())

    def plot_torques(self, axes=None, cmap=plots.DEFAULT_COLORMAP):
        """The joint torques' envelopes per alpha-level (needs output tau1 or tau2; one panel each)."""
        names = [o for o in ("tau1", "tau2") if o in self.outputs]
        if not names:
            raise KeyError(f"outputs 'tau1', 'tau2' not in this result (outputs: {', '.join(self.outputs)})")
        return plots.joint_torques(self.t, {o: self._bounds_of(o) for o in names}, self.alpha_levels, axes,
                                   nominal={o: self._nominal_of(o) for o in names}, cmap=cmap,
                                   **self._fuzzy_context())

    def plot_error_sum(self, ax=None, cmap=plots.DEFAULT_COLORMAP):
        """The envelope of e_sum = |e1| + |e2| (Eq. 24) per alpha-level (needs output e_sum)."""
        return plots.error_sum(self.t, self._bounds_of("e_sum"), self.alpha_levels, ax=ax,
                               nominal=self._nominal_of("e_sum"), cmap=cmap, **self._fuzzy_context())

    def plot_end_effector(self, axes=None, magnification=plots.DEFAULT_MAGNIFICATION, cmap=plots.DEFAULT_COLORMAP):
        """Fig. 9 (needs outputs xp and yp): the plane (deviation magnified ``magnification`` times) and
        the deviations in time."""
        return plots.end_effector(self.t, self.xy_reference, self._bounds_of("xp"), self._bounds_of("yp"),
                                  self.alpha_levels, axes=axes, magnification=magnification,
                                  nominal={o: self._nominal_of(o) for o in ("xp", "yp")}, cmap=cmap,
                                  **self._fuzzy_context())
