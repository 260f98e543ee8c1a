"""The files of a design directory: design.nc, best.toml, the figure and the chosen designs' full analyses.

``design.nc`` has one row per design along ``design``: the base design first
(``origin = "base"``), then every design the optimiser asked for, in order
(``origin = "optimiser"``, with its ``batch``).  Per row: each variable (named
by its dotted key), ``objectives`` and ``constraints`` (dims ``design,
objective`` and ``design, constraint``; the criteria's names label them), ``valid``, ``feasible``,
``pareto_rank`` (0 the front, -1 infeasible, among the optimiser's designs and
the base), ``chosen``, ``reason`` (why a design is infeasible), ``case_id`` and
the analysis' ``n_simulations`` and ``wall_s``; the design file, the
optimiser's settings, the criteria and the versions in the attributes.
"""

import json

import numpy as np

from uncertainty.designs.variables import Choice
from uncertainty.model import toml_text
from uncertainty.report.files import write_file_whole
from uncertainty.report.output import interrupts_deferred

#: What a design directory may hold besides hidden staging entries.
DESIGN_ENTRIES = ("evaluations", "best", "design.nc", "best.toml", "pareto.png", "convergence.png")
BEST_DIRECTORY = "best"
DATASET = "design.nc"
BEST_SCENARIO = "best.toml"
PARETO_FIGURE = "pareto.png"
CONVERGENCE_FIGURE = "convergence.png"


def _column(item, outcome):
    values = [outcome.values(row).get(item.key) for row in range(len(outcome.rows))]
    if isinstance(item, Choice):
        return np.array([value if isinstance(value, str) else json.dumps(value) for value in values], dtype=object)
    return np.array([np.nan if value is None else float(value) for value in values], dtype=float)


def dataset(outcome):
    """``design.nc`` as an ``xarray.Dataset``; see the module's description."""
    import xarray as xr

    from uncertainty.report import xarray_io
    from uncertainty.studies.run import provenance

    design = outcome.design
    evaluations = outcome.rows
    objectives = np.array([[e.criteria[c.name] for c in design.objectives] for e in evaluations], dtype=float)
    constraints = np.array([[e.criteria[c.name] for c in design.constraints] for e in evaluations],
                           dtype=float).reshape(len(evaluations), len(design.constraints))
    data = {
        "objectives": (("design", "objective"), objectives, {"long_name": "criteria minimised"}),
        "constraints": (("design", "constraint"), constraints, {"long_name": "constrained criteria"}),
        "valid": ("design", np.array([e.valid for e in evaluations], dtype=np.int8),
                  {"long_name": "scenario read and box analysed (1) or refused (0)"}),
        "feasible": ("design", np.asarray(outcome.feasible, dtype=np.int8),
                     {"long_name": "valid and within every constraint"}),
        "pareto_rank": ("design", np.asarray(outcome.ranks, dtype=np.int64),
                        {"long_name": "non-dominated rank among the feasible designs (-1: none)"}),
        "chosen": ("design", np.array([i in outcome.chosen for i in range(len(evaluations))], dtype=np.int8),
                   {"long_name": "analysed in full in best/ (the best design first in best_design)"}),
        "reason": ("design", np.array([_reason(e, design) for e in evaluations], dtype=object)),
        "case_id": ("design", np.array([e.case_id or "" for e in evaluations], dtype=object)),
        "n_simulations": ("design", np.array([e.n_simulations for e in evaluations], dtype=np.int64)),
        "wall_s": ("design", np.array([e.wall_s for e in evaluations], dtype=float)),
        "origin": ("design", np.array(outcome.origins, dtype=object)),
        "batch": ("design", np.array(outcome.batches, dtype=np.int64),
                  {"long_name": "optimiser's batch (-1: the base)"}),
    }
    for item in design.variables:
        data[item.key] = ("design", _column(item, outcome),
                          {"long_name": f"variable, {item.describe()}"})
    coords = {"design": np.arange(len(evaluations)),
              "objective": [c.name for c in design.objectives],
              "constraint": [c.name for c in design.constraints]}
    result = xr.Dataset(data, coords=coords)
    result["best_design"] = ((), -1 if outcome.best is None else int(outcome.best))
    attrs = {"title": "fivebar design: every evaluated design",
             "design_file": design.source or "", "base_file": design.base_file or "",
             "variables": json.dumps([item.key for item in design.variables]),
             "objectives": json.dumps({c.name: c.to_dict() for c in design.objectives}),
             "constraints": json.dumps({c.name: c.to_dict() for c in design.constraints}),
             "linked": json.dumps(design.linked),
             "optimiser": json.dumps(design.optimiser.to_dict()),
             "seed": int(design.optimiser.seed),
             "base_settings": json.dumps(design.base, sort_keys=True, default=str)}
    for key, value in provenance(0, None).items():
        if key not in ("polish_budget", "executor"):
            attrs[key] = value if isinstance(value, (int, str)) else json.dumps(value, sort_keys=True)
    result.attrs.update(attrs)
    return xarray_io.with_units(result)


def _reason(evaluation, design):
    if not evaluation.valid:
        return evaluation.reason
    broken = [f"{c.name} = {evaluation.criteria[c.name]:.6g} ({c.describe()})" for c in design.constraints
              if c.violation(evaluation.criteria[c.name]) > 0]
    return "; ".join(broken)


def best_settings(outcome, index):
    """The scenario settings of a row of design.nc, as it was evaluated (its criteria's levels and outputs)."""
    values = {} if outcome.origins[index] == "base" else outcome.rows[index].values
    settings = outcome.design.scenario_settings(values)
    return _absolute_files(settings, outcome.design.base_dir)


def _absolute_files(settings, base_dir):
    """A samples file named relative to the base is named absolutely, for a scenario written elsewhere."""
    import pathlib

    trajectory = settings.get("trajectory")
    if isinstance(trajectory, dict) and isinstance(trajectory.get("file"), str) and base_dir is not None:
        path = pathlib.Path(trajectory["file"])
        if not path.is_absolute():
            trajectory["file"] = str((pathlib.Path(base_dir) / path).resolve())
    return settings


def best_toml(outcome, index):
    """The text of ``best.toml``: the chosen design as the scenario file it was evaluated as."""
    design = outcome.design
    lines = ["The chosen design of a fivebar design run: the base scenario with",
             *(f"  {key} = {json.dumps(value)}" for key, value in outcome.values(index).items()),
             "giving",
             *(f"  {c.name} = {outcome.rows[index].criteria[c.name]:.6g} ({c.describe()})" for c in design.criteria),
             "It bounds the outputs and alpha-levels the criteria read, so that `fivebar analyze` of this file",
             "reproduces them exactly; best/ holds its analysis at the base's levels and outputs."]
    return toml_text.dumps(best_settings(outcome, index), header="\n".join(lines))


def write_outputs(outcome, directory, executor=None, polish_budget=None, threads_per_case=None, full_analyses=True,
                  case_figures=True):
    """Write design.nc, best.toml, the figure and (``full_analyses``) ``best/``; see the module's description.

    Returns
    -------
    list of pathlib.Path
        What was written.
    """
    import pathlib

    from uncertainty.report import design_plots, xarray_io

    directory = pathlib.Path(directory)
    result = dataset(outcome)
    written = []
    best = -1 if outcome.best is None else outcome.best
    multi = len(outcome.design.objectives) > 1
    figure_name = PARETO_FIGURE if multi else CONVERGENCE_FIGURE
    figure = design_plots.pareto(result) if multi else design_plots.convergence(result)
    try:
        with interrupts_deferred():
            xarray_io.write_netcdf(result, directory / DATASET)
            written.append(directory / DATASET)
            write_file_whole(directory / figure_name, lambda partial: figure.savefig(partial, dpi=130, format="png"))
            written.append(directory / figure_name)
            if best >= 0:
                text = best_toml(outcome, best)
                write_file_whole(directory / BEST_SCENARIO, lambda partial: pathlib.Path(partial).write_text(text))
                written.append(directory / BEST_SCENARIO)
    finally:
        design_plots.plt.close(figure)
    if full_analyses and best >= 0:
        written.append(_full_analyses(outcome, directory / BEST_DIRECTORY, executor, polish_budget,
                                      threads_per_case, case_figures))
    return written


def _full_analyses(outcome, directory, executor, polish_budget, threads_per_case, case_figures):
    """The chosen designs at the base's alpha-levels and outputs: a study in ``DIR/best/``."""
    from uncertainty.studies import description as study_descriptions
    from uncertainty.studies.run import study

    design = outcome.design
    cases = [design.overrides(outcome.values(index)) for index in outcome.chosen]
    settings = {"base": design.base, "cases": cases}
    described = study_descriptions.from_dict(settings, base_dir=design.base_dir, source=design.source)
    study(described, executor, directory=directory, polish_budget=polish_budget, threads_per_case=threads_per_case,
          case_figures=case_figures, progress=False)
    return directory
