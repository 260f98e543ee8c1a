"""Units: every variable and coordinate of envelope.nc and study.nc that has one unit carries CF ``units``.

A short analysis (0.1 s of the circle, one DE generation, alpha = 0 and 1, two fuzzy
friction parameters) is written by ``fivebar analyze``; a two-case study of the same
base, whose cases set ``controller.omega_r`` (rad/s), ``controller.xi`` (dimensionless)
and ``robot.m_payload`` (kg), writes ``study.nc``.  Both files are read back.  The
variables holding outputs of different units (``bounds``, ``nominal``) carry none; their
outputs' units are the coordinate ``unit``.  Variables that are not quantities (names,
ids, a seed, the settings' text, the case index) carry none either; any other variable
added without ``units`` fails the test.
"""

import numpy as np
import pytest
import xarray as xr

import uncertainty
from generated import fivebar
from uncertainty.cli import parser as cli
from uncertainty.report import study_plots, xarray_io
from uncertainty.report.plots import plt

SHORT_TOML = """\
[trajectory]
duration = 0.1
[fuzzy]
alpha_levels = [0, 1]
[fuzzy.dispersion]
v1 = 5
d1 = 5
[analysis]
generations = 1
"""
CASES = [{"controller.omega_r": 50.0, "controller.xi": 1.0, "robot.m_payload": 0.0},
         {"controller.omega_r": 70.0, "controller.xi": 0.9, "robot.m_payload": 0.1}]
#: Variables and coordinates that are not a quantity: no unit.
NOT_QUANTITIES = {"output", "bound", "unit", "case", "case_id", "seed", "settings"}
#: Those whose values are outputs of different units, named by the coordinate ``unit``.
PER_OUTPUT = {"bounds", "nominal"}
EXPECTED = {"t": "s", "alpha": "1", "wall_s": "s", "n_simulations": "1", "discretisation_error": "1", "substeps": "1",
            "controller.omega_r": "rad/s",
            "controller.xi": "1", "robot.m_payload": fivebar.UNITS["m_payload"]}
OUTPUT_UNITS = {"e1": "rad", "e2": "rad", "e_sum": "rad", "xp": "m", "yp": "m"}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """(envelope.nc, study.nc) as read back from the files."""
    folder = tmp_path_factory.mktemp("units")
    (folder / "short.toml").write_text(SHORT_TOML)
    assert cli.main(["analyze", str(folder / "short.toml"), "--out", str(folder / "alone"), "--no-progress"]) == 0
    base = {"trajectory": {"duration": 0.1}, "fuzzy": {"alpha_levels": [0, 1], "dispersion": {"v1": 5, "d1": 5}},
            "analysis": {"generations": 1}}
    uncertainty.study({"base": base, "cases": CASES}, directory=folder / "study", case_figures=False, progress=False)
    return (xarray_io.read_netcdf(folder / "alone" / "envelope.nc"),
            xarray_io.read_netcdf(folder / "study" / "study.nc"))


def every_name(dataset):
    return [str(name) for name in dataset.variables]


@pytest.mark.parametrize("which", ["envelope.nc", "study.nc"])
def test_every_variable_of_one_unit_carries_units(written, which):
    dataset = written[["envelope.nc", "study.nc"].index(which)]
    for name in every_name(dataset):
        attributes = dataset[name].attrs
        if name in NOT_QUANTITIES:
            assert "units" not in attributes, name
        elif name in PER_OUTPUT:
            assert "units" not in attributes, name
            assert "unit(output)" in attributes["comment"], name
        else:
            assert attributes.get("units") == EXPECTED[name], name


@pytest.mark.parametrize("which", ["envelope.nc", "study.nc"])
def test_each_output_has_its_unit_on_the_output_coordinate(written, which):
    dataset = written[["envelope.nc", "study.nc"].index(which)]
    units = dict(zip(dataset.output.values.tolist(), dataset.unit.values.tolist()))
    assert units == OUTPUT_UNITS
    assert dataset.unit.dims == ("output",)


def test_the_study_covers_the_swept_keys_and_what_every_file_holds(written):
    envelope, study = written
    assert {"bounds", "nominal", "n_simulations", "wall_s", "t", "alpha"} <= set(every_name(envelope))
    assert set(CASES[0]) <= set(every_name(study))
    np.testing.assert_array_equal(study["controller.omega_r"].values, [50.0, 70.0])


def test_the_summary_of_the_written_study_names_every_unit(written):
    _, study = written
    figure = study_plots.summary(study)
    rows = np.asarray(figure.axes).reshape(len(OUTPUT_UNITS), len(CASES[0]))
    for ax in rows[-1]:
        assert ax.get_xlabel().split("\n")[0] in {"controller.omega_r (rad/s)", "controller.xi (dimensionless)",
                                                  "robot.m_payload (kg)"}
    for row, output in zip(rows, OUTPUT_UNITS):
        for ax in row:
            assert ax.get_ylabel() == f"{output} peak width ({'mrad' if OUTPUT_UNITS[output] == 'rad' else 'mm'})"
    plt.close(figure)


def test_a_study_of_case_files_without_units_gets_them(written, tmp_path):
    """Cases written before units were set (envelope.nc without them) still make a study.nc with units."""
    envelope, _ = written
    bare = envelope.copy(deep=True)
    for name in bare.variables:
        bare[name].attrs.pop("units", None)
    restored = xarray_io.with_units(bare)
    for name in every_name(restored):
        if name not in NOT_QUANTITIES | PER_OUTPUT:
            assert restored[name].attrs["units"] == EXPECTED[name], name
    xarray_io.write_netcdf(restored, tmp_path / "again.nc")
    xr.testing.assert_identical(xarray_io.read_netcdf(tmp_path / "again.nc"), envelope)


def test_units_of_swept_keys_come_from_one_table():
    from uncertainty.report.units import setting_unit

    for name, unit in fivebar.UNITS.items():
        assert setting_unit(f"robot.{name}") == unit
        assert setting_unit(f"fuzzy.dispersion.{name}") == "%"
    assert setting_unit("friction.v") == fivebar.UNITS["v1"] and setting_unit("friction.d") == fivebar.UNITS["d1"]
    assert setting_unit("controller.omega_r") == "rad/s" and setting_unit("controller.xi") == "1"
    assert setting_unit("trajectory.kind") is None and setting_unit("analysis.seed") is None
    assert setting_unit("trajectory.radius") == "m" and setting_unit("trajectory.times") == "s"
