"""Labelled datasets (xarray) of analyses and studies, and their netCDF files.

One analysis (``FuzzyResult.to_xarray``, ``envelope.nc``): ``bounds`` with
dimensions ``output, alpha, t, bound`` (``bound`` = lower, upper), the nominal
run's outputs, ``n_simulations`` and ``wall_s``.  A study (``study.nc``): the
same with a leading ``case`` dimension, the swept dotted keys as coordinates
along ``case`` (e.g. ``controller.omega_r``), each case's id, seed and
settings, and the provenance in the attributes.  Files are written through
the netCDF4 engine (the format's reference library), into a hidden partial
file renamed into place whole.
"""

import datetime
import json
from importlib import metadata

import numpy as np

from uncertainty.report.files import write_file_whole
from uncertainty.report.units import DIMENSIONLESS, OUTPUT_UNITS, setting_unit

#: Units of each output.
UNITS = OUTPUT_UNITS
#: The CF ``units`` of the variables and coordinates of one unit; ``bounds`` and ``nominal`` hold
#: outputs of different units, named per output by the coordinate ``unit`` (``PER_OUTPUT``).
VARIABLE_UNITS = {"t": "s", "alpha": DIMENSIONLESS, "wall_s": "s", "n_simulations": DIMENSIONLESS,
                  "discretisation_error": DIMENSIONLESS, "substeps": DIMENSIONLESS}
PER_OUTPUT = ("bounds", "nominal")
ENGINE = "netcdf4"
#: Packages named in a study's provenance.
PROVENANCE_PACKAGES = ("fivebar-fuzzy", "casadi", "sympy", "numpy", "scipy", "xarray", "netCDF4", "dask",
                       "distributed")


def _json(value):
    return json.dumps(value, sort_keys=True, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))


def with_units(dataset):
    """Set the CF ``units`` of every variable and coordinate of one unit, and say where the outputs' are.

    ``VARIABLE_UNITS`` for time, alpha-level, wall time and counts; for a swept key
    (a coordinate along ``case``) its unit where known (``uncertainty.report.units.setting_unit``).
    ``bounds`` and ``nominal`` get no ``units`` (an output's unit is its entry of the
    coordinate ``unit``) but a ``comment`` saying so.  In place; returns the dataset.
    """
    for name, unit in VARIABLE_UNITS.items():
        if name in dataset.variables:
            dataset[name].attrs["units"] = unit
    for name in PER_OUTPUT:
        if name in dataset.variables:
            dataset[name].attrs.pop("units", None)
            dataset[name].attrs["comment"] = "no single unit: the unit of each output is unit(output)"
    if "unit" in dataset.coords:
        dataset["unit"].attrs["long_name"] = "unit of each output (UDUNITS)"
    for name in dataset.coords:
        unit = setting_unit(str(name)) if "." in str(name) else None
        if unit is not None:
            dataset[name].attrs["units"] = unit
    return dataset


def result_dataset(result):
    """The dataset of one analysis (``FuzzyResult.to_xarray``).

    Parameters
    ----------
    result : uncertainty.report.result.FuzzyResult

    Returns
    -------
    xarray.Dataset
        ``bounds`` (output, alpha, t, bound), ``nominal`` (output, t),
        ``n_simulations`` and ``wall_s`` (scalars); coordinates ``output``,
        ``alpha``, ``t`` (s), ``bound`` and ``unit`` (per output); CF ``units``
        where a variable has one (``with_units``); attributes
        ``seed``, ``uncertain`` and the JSON of ``settings``, ``counts`` and ``versions``.
    """
    import xarray as xr

    outputs = list(result.outputs)
    return with_units(xr.Dataset(
        data_vars={
            "bounds": (("output", "alpha", "t", "bound"), np.asarray(result.bounds, dtype=float),
                       {"long_name": "lower and upper bound of each output over the alpha-cut box"}),
            "nominal": (("output", "t"), np.asarray(result.nominal, dtype=float),
                        {"long_name": "outputs of the nominal plant (the robot's values)"}),
            "n_simulations": ((), np.int64(result.n_simulations), {"long_name": "trajectories simulated"}),
            "wall_s": ((), float(result.wall_s), {"long_name": "wall time of the analysis", "units": "s"}),
            **_integration_variables(result),
        },
        coords={
            "output": ("output", outputs),
            "alpha": ("alpha", np.asarray(result.alpha_levels, dtype=float), {"long_name": "alpha-level"}),
            "t": ("t", np.asarray(result.t, dtype=float), {"units": "s", "long_name": "time"}),
            "bound": ("bound", ["lower", "upper"]),
            "unit": ("output", [UNITS.get(name, "") for name in outputs]),
        },
        attrs={"title": "fuzzy dynamic analysis of a five-bar robot (fivebar analyze)",
               "seed": int(result.seed), "uncertain": " ".join(result.uncertain),
               "settings": _json(result.settings), "counts": _json(result.counts),
               "versions": _json(result.versions)},
    ))


def _integration_variables(result):
    """``discretisation_error`` (output) and ``substeps`` (interval) of a result that has them."""
    variables = {}
    if result.integration:
        estimate = result.integration["error_estimate"]
        variables["discretisation_error"] = (
            ("output",), np.array([estimate.get(name, np.nan) for name in result.outputs], dtype=float),
            {"long_name": "largest change of a bound under one more halving of every RK4 step, as a fraction of "
                          "the output's peak width", "tolerance": float(result.integration["tolerance"]),
             "met": int(bool(result.integration["met"]))})
    if result.substeps is not None:
        variables["substeps"] = (("interval",), np.asarray(result.substeps, dtype=np.int64),
                                 {"long_name": "RK4 steps in each output interval [t_k, t_k+1]"})
    return variables


def coordinate_values(values):
    """One coordinate's values as an array: bool, int64, float64 or str; other values (lists) as JSON text."""
    if all(isinstance(v, (bool, np.bool_)) for v in values):
        return np.array(values, dtype=bool)
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in values):
        return np.array(values, dtype=np.int64)
    if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
           for v in values):
        return np.array(values, dtype=float)
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=str)
    return np.array([json.dumps(v) for v in values], dtype=str)


def package_versions():
    """Versions of ``PROVENANCE_PACKAGES`` (None for one that is not installed) and of Python."""
    import platform

    found = {"python": platform.python_version()}
    for package in PROVENANCE_PACKAGES:
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = None
    return found


def study_dataset(study, case_datasets, case_ids, provenance):
    """Stack the datasets of a study's cases along ``case``.

    Parameters
    ----------
    study : uncertainty.studies.description.Study
    case_datasets : sequence of xarray.Dataset
        ``result_dataset`` of every case, in the order of ``study.cases``.
    case_ids : sequence of str
        The id (directory name) of every case.
    provenance : dict
        Plain values for the attributes (JSON-encoded where not text or numbers).

    Returns
    -------
    xarray.Dataset
        Dimensions ``case, output, alpha, t, bound``; along ``case`` the
        coordinates ``case`` (0, 1, ...), ``case_id`` and every key of
        ``study.keys`` by its dotted name, and the data variables
        ``n_simulations``, ``wall_s``, ``seed`` and ``settings`` (JSON).
    """
    import xarray as xr

    seeds = [int(dataset.attrs["seed"]) for dataset in case_datasets]
    settings = [dataset.attrs["settings"] for dataset in case_datasets]
    stripped = []
    for dataset in case_datasets:
        dataset = dataset.copy()
        dataset.attrs = {}  # per case: seed and settings become variables along case
        stripped.append(dataset)
    stacked = xr.concat(stripped, dim="case", data_vars="all", coords="minimal", compat="equals", join="exact",
                        combine_attrs="override")
    coordinates = {"case": ("case", np.arange(len(case_datasets), dtype=np.int64)),
                   "case_id": ("case", np.array(case_ids, dtype=str))}
    for key in study.keys:
        values = coordinate_values([case.coordinates[key] for case in study.cases])
        attributes = {"long_name": f"scenario setting {key}"}
        followers = [linked for linked, source in study.linked.items() if source == key]
        if followers:
            attributes["also_sets"] = ", ".join(followers)
        coordinates[key] = ("case", values, attributes)
    stacked = stacked.assign_coords(coordinates)
    stacked["seed"] = ("case", np.array(seeds, dtype=np.int64), {"long_name": "seed of the global search"})
    stacked["settings"] = ("case", np.array(settings, dtype=str), {"long_name": "scenario settings (JSON)"})
    attributes = {"title": "fuzzy dynamic analysis of a five-bar robot: a study (fivebar study)",
                  "swept_keys": _json(list(study.keys)), "layout": study.layout, "linked": _json(study.linked),
                  "base": _json(study.base), "created": datetime.datetime.now(datetime.timezone.utc).isoformat(
                      timespec="seconds")}
    if study.source:
        attributes["study_file"] = study.source
    if study.base_file:
        attributes["base_file"] = study.base_file
    for name, value in provenance.items():
        attributes[name] = value if isinstance(value, (str, int, float)) and not isinstance(value, bool) \
            else _json(value)
    stacked.attrs.update(attributes)
    return with_units(stacked)  # also for cases read from envelope.nc files written without units


def write_netcdf(dataset, path):
    """Write a dataset as netCDF (netCDF4 engine), whole or not at all.

    Parameters
    ----------
    dataset : xarray.Dataset
    path : pathlib.Path
    """
    encoding = {name: {"zlib": True, "complevel": 4} for name in ("bounds", "nominal") if name in dataset}
    write_file_whole(path, lambda partial: dataset.to_netcdf(partial, engine=ENGINE, encoding=encoding))


def read_netcdf(path):
    """A netCDF file read whole into memory (the file is closed again).

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    with xr.open_dataset(path, engine=ENGINE) as dataset:
        return dataset.load()
