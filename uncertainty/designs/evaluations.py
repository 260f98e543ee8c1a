"""The evaluation of designs: each an exact fuzzy analysis, kept by content so that a rerun reuses it.

An evaluation's id is that of a study case (``uncertainty.studies.cases.key_digest``:
the scenario exactly, the polish budget, the toolkit's numeric sources and the
computing packages' versions).  ``DIR/evaluations/<id>/`` holds
``evaluation.json`` (the record and, for a design whose analysis refused its
box, why) and the analysis' ``envelope.nc``; it is written whole, so a killed
run leaves no half evaluation.  The criteria are read off ``envelope.nc`` when
a design run is assembled, so a second run with other criteria of the same
alpha-levels and outputs reuses the analyses too.
"""

import dataclasses
import json
import pathlib
import tempfile

import numpy as np

from uncertainty.model import scenario_file
from uncertainty.model.validity import BoxError, PlantError
from uncertainty.studies import cases as study_cases
from uncertainty.studies.description import Case, format_value
from uncertainty.studies.run import simulation_threads

RECORD = "evaluation.json"
ENVELOPE = "envelope.nc"


@dataclasses.dataclass(frozen=True)
class Prepared:
    """A design made ready to evaluate: its scenario and id, or why it has none."""

    values: dict
    settings: dict
    scenario: object = None
    digest: str = None
    reason: str = ""

    @property
    def case_id(self):
        """The directory name of its evaluation (None for a design without a valid scenario)."""
        return None if self.digest is None else study_cases.case_id(self.digest)


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The outcome of one design.

    Attributes
    ----------
    values : dict
        Variable key -> value.
    case_id : str or None
    valid : bool
        Its scenario was read and its analysis ran (False: out of reach, or a
        box holding plants that are not admissible; ``reason`` says which).
    reason : str
    criteria : dict
        Criterion name -> value (NaN for an invalid design).
    wall_s : float
        Its analysis' time (s), 0 for one refused when read.
    n_simulations : int
    status : {"computed", "reused", "repeat", "refused"}
        Analysed in this run, taken from an earlier run's directory, asked again
        in this run (analysed once), or refused before any analysis.
    """

    values: dict
    case_id: str
    valid: bool
    reason: str
    criteria: dict
    wall_s: float
    n_simulations: int
    status: str


def prepare(design, values, polish_budget):
    """The scenario and id of a design, or the reason its scenario is refused."""
    settings = design.scenario_settings(values)
    try:
        scenario = scenario_file.from_dict(settings, base_dir=design.base_dir)
    except ValueError as error:
        return Prepared(values, settings, reason=str(error))
    digest = study_cases.key_digest(Case(0, {}, {}, settings, scenario), polish_budget)
    return Prepared(values, settings, scenario, digest)


def evaluate(scenario, polish_budget, record, n_threads=None):
    """The files of one evaluation's directory (runs in whatever process the executor chose).

    A box that holds plants that are not admissible (``BoxError``, ``PlantError``)
    makes the design invalid: the record says why and there is no envelope.

    Returns
    -------
    dict
        File name -> bytes.
    """
    from uncertainty.report import xarray_io
    from uncertainty.search.analysis import analyze

    record = dict(record)
    files = {}
    try:
        with simulation_threads(n_threads):
            result = analyze(scenario, progress=False, polish_budget=polish_budget)
    except (BoxError, PlantError) as error:
        record.update(valid=False, reason=str(error), wall_s=0.0, n_simulations=0)
    else:
        record.update(valid=True, reason="", wall_s=float(result.wall_s), n_simulations=int(result.n_simulations))
        with tempfile.TemporaryDirectory(prefix="fivebar-design-") as tmp:
            path = pathlib.Path(tmp) / ENVELOPE
            xarray_io.write_netcdf(result.to_xarray(), path)
            files[ENVELOPE] = path.read_bytes()
    files[RECORD] = (json.dumps(record, indent=2, default=format_value) + "\n").encode()
    return files


def record_of(prepared, polish_budget):
    """What ``evaluation.json`` records of a design before its analysis."""
    return {"case_id": prepared.case_id, "key_sha256": prepared.digest, "values": prepared.values,
            "settings": prepared.settings, "polish_budget": polish_budget,
            "source_sha256": study_cases.source_fingerprint(), "versions": study_cases.computing_versions()}


def read(directory, prepared, criteria, status):
    """The ``Evaluation`` of a design from its directory.

    Raises
    ------
    ValueError
        A record of a valid design without its envelope (the directory is unusable).
    """
    from uncertainty.report import xarray_io

    record = json.loads((directory / RECORD).read_text())
    if not record.get("valid"):
        return Evaluation(prepared.values, prepared.case_id, False, record.get("reason", ""),
                          {item.name: float("nan") for item in criteria}, 0.0, 0, status)
    if not (directory / ENVELOPE).is_file():
        raise ValueError(f"{directory} lacks {ENVELOPE}")
    dataset = xarray_io.read_netcdf(directory / ENVELOPE)
    values = {item.name: item.value(dataset["bounds"]) for item in criteria}
    return Evaluation(prepared.values, prepared.case_id, True, "", values, float(record["wall_s"]),
                      int(record["n_simulations"]), status)


def refused(prepared, criteria):
    """The ``Evaluation`` of a design whose scenario was refused when read (out of reach, ...)."""
    return Evaluation(prepared.values, None, False, prepared.reason, {item.name: float("nan") for item in criteria},
                      0.0, 0, "refused")


def objectives_and_constraints(evaluations, design):
    """The optimiser's view of a batch: objectives (inf when invalid) and constraints (<= 0 when met).

    The last constraint column is the design's validity (1 when its scenario or
    box was refused).
    """
    objectives = np.array([[item.criteria[c.name] if item.valid else np.inf for c in design.objectives]
                           for item in evaluations], dtype=float)
    constraints = np.array([[c.violation(item.criteria[c.name]) if item.valid else 1.0 for c in design.constraints]
                            + [0.0 if item.valid else 1.0] for item in evaluations], dtype=float)
    return objectives, constraints
