"""Studies: many analyses on local processes or Dask, checkpointed, stacked in one labelled dataset.

The cases are short (0.1 s of the circle, one DE generation, alpha = 0 and 1,
two fuzzy friction parameters), so that the numbers, not the time, are the
point: every executor must give the serial run's numbers exactly (each case's
analysis is deterministic given its scenario), ``study.nc`` must hold exactly
what each case directory's ``envelope.csv`` holds, and a killed run resumed
must equal an uninterrupted one without computing a finished case again.
"""

import json
import multiprocessing
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
import xarray as xr

import uncertainty
from uncertainty.cli import parser as cli
from uncertainty.model import scenario_file
from uncertainty.report import xarray_io
from uncertainty.simulation import lanes
from uncertainty.studies import cases as study_cases
from uncertainty.studies import description as descriptions
from uncertainty.studies import run as study_run
from uncertainty.studies.progress import StudyProgress

ROOT = pathlib.Path(__file__).resolve().parent.parent

SHORT_BASE = {"trajectory": {"duration": 0.1}, "fuzzy": {"alpha_levels": [0, 1], "dispersion": {"v1": 5, "d1": 5}},
              "analysis": {"generations": 1}}
SHORT_BASE_TOML = """\
[base.trajectory]
duration = 0.1
[base.fuzzy]
alpha_levels = [0, 1]
[base.fuzzy.dispersion]
v1 = 5
d1 = 5
[base.analysis]
generations = 1
"""
#: Six cases: omega_r slowest.
SWEEP = {"controller.omega_r": [40, 70, 100], "fuzzy.dispersion.v1": [2, 5]}


def six_cases():
    return {"base": SHORT_BASE, "sweep": SWEEP}


def write_study(folder, body, base=SHORT_BASE_TOML, name="study.toml"):
    path = pathlib.Path(folder) / name
    path.write_text(base + textwrap.dedent(body))
    return path


def hand_built_scenario(omega_r, v1_percent):
    """The scenario a case of ``six_cases`` must be, written out without the study's overrides."""
    return scenario_file.from_dict({"trajectory": {"duration": 0.1}, "controller": {"omega_r": omega_r},
                                "fuzzy": {"alpha_levels": [0, 1], "dispersion": {"v1": v1_percent, "d1": 5}},
                                "analysis": {"generations": 1}})


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The six-case study run serially in this process into a directory: (dataset, directory)."""
    directory = tmp_path_factory.mktemp("serial") / "study"
    dataset = uncertainty.study(six_cases(), directory=directory, case_figures=False, progress=False)
    return dataset, directory


def assert_same_numbers(one, other):
    for name in ("bounds", "nominal", "n_simulations", "seed"):
        np.testing.assert_array_equal(one[name].values, other[name].values, err_msg=name)
    for name in ("case_id", "controller.omega_r", "fuzzy.dispersion.v1", "t", "alpha", "output"):
        np.testing.assert_array_equal(one[name].values, other[name].values, err_msg=name)


# ----------------------------------------------------------------------------- the study description

def test_a_sweep_is_every_combination_first_key_slowest():
    study = descriptions.from_dict(six_cases())
    assert [case.coordinates for case in study.cases] == [
        {"controller.omega_r": omega, "fuzzy.dispersion.v1": v1} for omega in (40, 70, 100) for v1 in (2, 5)]
    assert study.keys == ("controller.omega_r", "fuzzy.dispersion.v1")
    for case in study.cases:
        expected = hand_built_scenario(case.coordinates["controller.omega_r"], case.coordinates["fuzzy.dispersion.v1"])
        assert descriptions.scenario_digest(case.scenario) == descriptions.scenario_digest(expected)


def test_a_dispersion_override_keeps_the_others_of_the_preset():
    study = descriptions.from_dict({"sweep": {"fuzzy.dispersion.v1": [2]}})
    assert study.cases[0].scenario.dispersion == {"v1": 2.0, "v2": 5.0, "d1": 5.0, "d2": 5.0}


def test_nested_tables_mean_their_dotted_keys_and_linked_keys_follow():
    nested = descriptions.from_dict({"base": SHORT_BASE, "sweep": {"controller": {"omega_r": [40, 70]}}})
    dotted = descriptions.from_dict({"base": SHORT_BASE, "sweep": {"controller.omega_r": [40, 70]}})
    assert [descriptions.scenario_digest(c.scenario) for c in nested.cases] == \
        [descriptions.scenario_digest(c.scenario) for c in dotted.cases]
    linked = descriptions.from_dict({"sweep": {"fuzzy.dispersion.v1": [2, 10]},
                                     "linked": {"fuzzy.dispersion.d2": "fuzzy.dispersion.v1"}})
    assert [case.scenario.dispersion for case in linked.cases] == [
        {"v1": 2.0, "v2": 5.0, "d1": 5.0, "d2": 2.0}, {"v1": 10.0, "v2": 5.0, "d1": 5.0, "d2": 10.0}]
    assert linked.keys == ("fuzzy.dispersion.v1",)


def test_cases_that_do_not_set_a_key_take_the_base_value_as_coordinate():
    study = descriptions.from_dict({"base": SHORT_BASE,
                                    "cases": [{"controller.omega_r": 40}, {"friction.v": [110, 90]}]})
    assert study.keys == ("controller.omega_r", "friction.v")
    assert study.cases[0].coordinates == {"controller.omega_r": 40, "friction.v": [100.0, 100.0]}
    assert study.cases[1].coordinates == {"controller.omega_r": 70.0, "friction.v": [110, 90]}


def test_the_example_study_is_valid():
    study = descriptions.load(ROOT / "examples" / "study_omega_friction.toml")
    assert len(study) == 12
    assert {case.scenario.dispersion["d2"] for case in study.cases} == {2.0, 3.5, 5.0}


BAD_STUDIES = [
    ("unknown dotted key", SHORT_BASE_TOML, '[sweep]\n"controller.omega" = [40, 70]\n',
     ["case 0 (controller.omega = 40)", "controller.omega: unknown key"]),
    ("empty list", SHORT_BASE_TOML, '[sweep]\n"controller.omega_r" = []\n',
     ['sweep."controller.omega_r": expected a non-empty list of values, got []']),
    ("a case fails validation", SHORT_BASE_TOML, '[sweep]\n"controller.omega_r" = [40, 70]\n'
     '"fuzzy.dispersion.v1" = [5, 150]\n',
     ["case 1 (controller.omega_r = 40, fuzzy.dispersion.v1 = 150)",
      "fuzzy.dispersion.v1: a dispersion must be below 100 %"]),
    ("an unreachable case", SHORT_BASE_TOML, '[[cases]]\n"trajectory.radius" = 0.05\n'
     '[[cases]]\n"trajectory.radius" = 0.5\n', ["case 1 (trajectory.radius = 0.5): trajectory"]),
    ("a case with nothing fuzzy", SHORT_BASE_TOML, '[sweep]\n"fuzzy.dispersion.v1" = [5, 0]\n'
     '"fuzzy.dispersion.d1" = [5, 0]\n', ["case 3 (fuzzy.dispersion.v1 = 0, fuzzy.dispersion.d1 = 0)",
                                          "nothing is fuzzy"]),
    ("a base file that does not exist", 'base = "missing.toml"\n', '[sweep]\n"controller.omega_r" = [40]\n',
     ["base: ", "missing.toml: no such file"]),
    ("another time grid", SHORT_BASE_TOML, '[sweep]\n"trajectory.duration" = [0.1, 0.2]\n',
     ['sweep."trajectory.duration": every case must share the time grid', "101 instants", "201 instants"]),
    ("other alpha-levels", SHORT_BASE_TOML, '[[cases]]\n"controller.xi" = 1.0\n[[cases]]\n'
     '"fuzzy.alpha_levels" = [0, 0.5, 1]\n', ['cases[1]."fuzzy.alpha_levels": every case must share the alpha']),
    ("a repeated value", SHORT_BASE_TOML, '[sweep]\n"controller.omega_r" = [40, 70, 40]\n',
     ['sweep."controller.omega_r": the value 40 is given twice']),
    ("the same scenario twice", SHORT_BASE_TOML, '[[cases]]\n"controller.omega_r" = 40\n[[cases]]\n'
     '"controller.omega_r" = 40.0\n', ["case 1 (controller.omega_r = 40.0): the same scenario as case 0"]),
    ("a link to a key not swept", SHORT_BASE_TOML, '[sweep]\n"fuzzy.dispersion.v1" = [2, 5]\n[linked]\n'
     '"fuzzy.dispersion.d1" = "fuzzy.dispersion.v2"\n', ['linked."fuzzy.dispersion.d1": "fuzzy.dispersion.v2" is not']),
    ("both sweep and cases", SHORT_BASE_TOML, '[sweep]\n"controller.omega_r" = [40]\n[[cases]]\n'
     '"controller.xi" = 1.0\n', ["sweep: a study has either a [sweep] table or a [[cases]] list, not both"]),
    ("an unknown study key", SHORT_BASE_TOML, '[swept]\n"controller.omega_r" = [40]\n',
     ["swept: unknown key of a study"]),
    ("an unknown controller kind", SHORT_BASE_TOML, '[sweep]\n"controller.kind" = ["pid", "bogus"]\n',
     ['case 1 (controller.kind = "bogus"): controller.kind: ', "bogus"]),
    ("a controller kind that is not text", SHORT_BASE_TOML, '[sweep]\n"controller.kind" = ["pid", ["pid"]]\n',
     ['case 1 (controller.kind = ["pid"]): controller.kind: ']),
    ("a kind's own key in the base of a kind sweep", SHORT_BASE_TOML,
     '[base.controller]\nswitching_gain = 3.0\n[sweep]\n"controller.kind" = ["sliding_mode", "pid"]\n',
     ['case 1 (controller.kind = "pid"): controller.switching_gain: ', "sliding_mode",
      '[[cases]], "controller.switching_gain" in the \'sliding_mode\' ones']),
    ("a kind's own key swept with the kind", SHORT_BASE_TOML,
     '[sweep]\n"controller.kind" = ["pid", "sliding_mode"]\n"controller.switching_gain" = [2.0, 4.0]\n',
     ['case 0 (controller.kind = "pid", controller.switching_gain = 2.0): controller.switching_gain: ']),
]


@pytest.mark.parametrize("label, base, body, fragments", BAD_STUDIES, ids=[row[0] for row in BAD_STUDIES])
def test_a_bad_study_is_refused_before_any_case_runs(tmp_path, capsys, monkeypatch, label, base, body, fragments):
    def refuse(*args, **kwargs):
        raise AssertionError("a case ran before the refusal")

    monkeypatch.setattr(study_run, "run_case", refuse)
    path = write_study(tmp_path, body, base=base)
    out = tmp_path / "out"
    code = cli.main(["study", str(path), "--out", str(out), "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("fivebar study: error: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    assert sorted(os.listdir(tmp_path)) == ["study.toml"]  # nothing written


def test_a_directory_of_something_else_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(study_run, "run_case", lambda *a, **k: pytest.fail("a case ran"))
    path = write_study(tmp_path, '[sweep]\n"controller.omega_r" = [40]\n')
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code = cli.main(["study", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "holds files that are not a fivebar study's (notes.txt)" in err
    assert sorted(os.listdir(out)) == ["notes.txt"]


# ----------------------------------------------------------------------------- results

def test_study_nc_selects_the_numbers_of_each_case_envelope_csv(serial):
    """Exact: envelope.csv prints 17 significant digits, which give every double back."""
    _, directory = serial
    with xr.open_dataset(directory / "study.nc") as dataset:
        assert dataset.bounds.dims == ("case", "output", "alpha", "t", "bound")
        assert list(dataset.bound.values) == ["lower", "upper"]
        assert dataset.sizes["case"] == 6
        for case in range(6):
            selected = dataset.sel(case=case)
            rows = np.genfromtxt(directory / "cases" / str(selected.case_id.values) / "envelope.csv",
                                 delimiter=",", names=True, dtype=None, encoding="utf-8")
            for output in ("e1", "e2", "e_sum", "xp", "yp"):
                for alpha in (0.0, 1.0):
                    mine = rows[(rows["output"] == output) & (rows["alpha"] == alpha)]
                    bounds = selected.bounds.sel(output=output, alpha=alpha)
                    np.testing.assert_array_equal(bounds.sel(bound="lower").values, mine["lower"])
                    np.testing.assert_array_equal(bounds.sel(bound="upper").values, mine["upper"])
                    np.testing.assert_array_equal(selected.t.values, mine["t"])
            meta = json.loads((directory / "cases" / str(selected.case_id.values) / "meta.json").read_text())
            assert int(selected.n_simulations) == meta["n_simulations"]
            assert float(selected.wall_s) == meta["wall_s"]


def test_a_case_equals_its_scenario_analysed_alone(serial):
    """Case 3 (omega_r = 70, v1 +-5 %) against ``uncertainty.analyze`` of the hand-written scenario."""
    dataset, _ = serial
    selected = dataset.sel(case=3)
    assert (int(selected["controller.omega_r"]), int(selected["fuzzy.dispersion.v1"])) == (70, 5)
    alone = uncertainty.analyze(hand_built_scenario(70, 5), progress=False)
    np.testing.assert_array_equal(selected.bounds.values, alone.bounds)
    assert int(selected.n_simulations) == alone.n_simulations


def test_the_study_dataset_carries_its_provenance(serial):
    dataset, directory = serial
    versions = json.loads(dataset.attrs["versions"])
    for package in ("fivebar-fuzzy", "casadi", "numpy", "xarray", "netCDF4", "dask"):
        assert versions[package]
    assert json.loads(dataset.attrs["swept_keys"]) == ["controller.omega_r", "fuzzy.dispersion.v1"]
    assert dataset.attrs["polish_budget"] == 20
    assert list(dataset.seed.values) == [0] * 6
    commit = study_cases.toolkit_commit()
    assert dataset.attrs["toolkit_commit"] == (commit["commit"] if commit else "unknown (not a git checkout)")
    assert (directory / "study_summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("workers", ["processes", "dask"])
def test_parallel_runs_equal_the_serial_one_number_for_number(serial, workers):
    if workers == "processes":
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            dataset = uncertainty.study(six_cases(), executor=pool, progress=False)
        assert dataset.attrs["executor"] == "ProcessPoolExecutor"
    else:
        distributed = pytest.importorskip("distributed")
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                      silence_logs=40) as cluster, distributed.Client(cluster) as client:
            dataset = uncertainty.study(six_cases(), executor=client.get_executor(), progress=False)
        assert dataset.attrs["executor"] == "ClientExecutor"
    assert_same_numbers(dataset, serial[0])


def _malloc_trim_threshold():
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def test_the_local_dask_cluster_leaves_glibc_malloc_at_its_defaults():
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_ in its workers unless told not to.

    See ``uncertainty.studies.dask_cluster``.
    """
    distributed = pytest.importorskip("distributed")
    from uncertainty.studies.dask_cluster import local_cluster

    with local_cluster(1) as cluster, distributed.Client(cluster) as client:
        assert list(client.run(_malloc_trim_threshold).values()) == [os.environ.get("MALLOC_TRIM_THRESHOLD_")]
    with distributed.LocalCluster(n_workers=1, processes=True, dashboard_address=None, silence_logs=40) as cluster, \
            distributed.Client(cluster) as client:  # the default it corrects
        assert list(client.run(_malloc_trim_threshold).values()) == [os.environ.get("MALLOC_TRIM_THRESHOLD_", "65536")]


def test_fivebar_analyze_writes_envelope_nc_and_a_case_directory_is_an_analysis(tmp_path, capsys):
    """``fivebar analyze`` and a one-case study of the same scenario write the same files, the same numbers."""
    (tmp_path / "short.toml").write_text(textwrap.dedent(SHORT_BASE_TOML).replace("[base.", "["))
    assert cli.main(["analyze", str(tmp_path / "short.toml"), "--out", str(tmp_path / "alone")]) == 0
    study_file = write_study(tmp_path, "[[cases]]\n", base='base = "short.toml"\n')
    assert cli.main(["study", str(study_file), "--out", str(tmp_path / "study"), "--workers", "1"]) == 0
    capsys.readouterr()
    (case_dir,) = (tmp_path / "study" / "cases").iterdir()
    alone = sorted(os.listdir(tmp_path / "alone"))
    assert "envelope.nc" in alone and "fig8_joint_error.png" in alone
    assert sorted(os.listdir(case_dir)) == sorted(alone + ["case.json"])
    assert (case_dir / "envelope.csv").read_bytes() == (tmp_path / "alone" / "envelope.csv").read_bytes()
    result = uncertainty.FuzzyResult.load(tmp_path / "alone")
    envelope = xarray_io.read_netcdf(tmp_path / "alone" / "envelope.nc")
    assert envelope.bounds.dims == ("output", "alpha", "t", "bound")
    np.testing.assert_array_equal(envelope.bounds.values, result.bounds)
    np.testing.assert_array_equal(envelope.t.values, result.t)
    assert list(envelope.output.values) == list(result.outputs)
    xr.testing.assert_identical(envelope, result.to_xarray())


def synthetic_study(keys, n_cases=4):
    """A study dataset of made-up bounds (no analysis): case i's widths are (i + 1) 1e-4 of each output's unit."""
    outputs = ["e1", "e2", "e_sum", "xp", "yp"]
    t = np.linspace(0.0, 0.1, 5)
    bounds = np.zeros((n_cases, len(outputs), 2, len(t), 2))
    for case in range(n_cases):
        bounds[case, :, 0, :, 1] = (case + 1) * 1e-4 * np.sin(np.pi * t / 0.1)
    coordinates = {"case": np.arange(n_cases), "output": outputs, "alpha": [0.0, 1.0], "t": t,
                   "bound": ["lower", "upper"], "unit": ("output", [xarray_io.UNITS[o] for o in outputs])}
    coordinates.update({key: ("case", values) for key, values in keys.items()})
    return xr.Dataset({"bounds": (("case", "output", "alpha", "t", "bound"), bounds)}, coords=coordinates,
                      attrs={"swept_keys": json.dumps([key for key in keys])})


def test_the_summary_names_the_unit_of_every_axis():
    from uncertainty.report import study_plots

    dataset = synthetic_study({"controller.omega_r": [40.0, 40.0, 70.0, 70.0], "controller.xi": [0.8, 1.0] * 2,
                               "robot.l1_1": [0.244] * 4, "trajectory.profile": ["quintic"] * 4})
    dataset["robot.l1_1"].attrs["units"] = "m"  # read from the coordinate; the others from the table
    figure = study_plots.summary(dataset)
    axes = np.asarray(figure.axes).reshape(5, 4)
    assert [ax.get_xlabel() for ax in axes[-1]] == ["controller.omega_r (rad/s)", "controller.xi (dimensionless)",
                                                    "robot.l1_1 (m)", "trajectory.profile"]
    assert [ax.get_ylabel() for ax in axes[:, 0]] == ["e1 peak width (mrad)", "e2 peak width (mrad)",
                                                      "e_sum peak width (mrad)", "xp peak width (mm)",
                                                      "yp peak width (mm)"]
    drawn = axes[0, 0].get_lines()[0]  # xi = 0.8: cases 0 and 2, widths 1e-4 and 3e-4 rad
    np.testing.assert_array_equal(drawn.get_xdata(), [40.0, 70.0])
    np.testing.assert_allclose(drawn.get_ydata(), [0.1, 0.3], rtol=1e-12)
    study_plots.plt.close(figure)
    figure = study_plots.summary(synthetic_study({}))  # nothing swept: against the case index, which has no unit
    assert figure.axes[-1].get_xlabel() == "case" and figure.axes[0].get_ylabel() == "e1 peak width (mrad)"
    study_plots.plt.close(figure)


# ----------------------------------------------------------------------------- checkpoints

def test_a_changed_case_is_computed_again_and_an_unmatched_directory_is_not_trusted(tmp_path):
    events = []
    first = {"base": SHORT_BASE, "sweep": {"controller.omega_r": [40, 70]}}
    uncertainty.study(first, directory=tmp_path / "out", case_figures=False, progress=events.append)
    assert [event.status for event in events] == ["computed", "computed"]
    events.clear()
    uncertainty.study(first, directory=tmp_path / "out", case_figures=False, progress=events.append)
    assert [event.status for event in events] == ["reused", "reused"]
    # A directory whose case.json names other settings is recomputed, not read.
    events.clear()
    cases = tmp_path / "out" / "cases"
    victim = sorted(cases.iterdir())[0]
    record = json.loads((victim / "case.json").read_text())
    (victim / "case.json").write_text(json.dumps({**record, "key_sha256": "0" * 64}))
    uncertainty.study(first, directory=tmp_path / "out", case_figures=False, progress=events.append)
    assert sorted(event.status for event in events) == ["computed", "reused"]
    assert json.loads((victim / "case.json").read_text())["key_sha256"] == record["key_sha256"]
    # Another base (more generations) changes every case's id: both are computed again.
    events.clear()
    changed = {"base": {**SHORT_BASE, "analysis": {"generations": 2}}, "sweep": {"controller.omega_r": [40, 70]}}
    uncertainty.study(changed, directory=tmp_path / "out", case_figures=False, progress=events.append)
    assert [event.status for event in events] == ["computed", "computed"]
    assert len(list(cases.iterdir())) == 4


def test_a_failing_case_is_named_and_the_finished_ones_are_kept(tmp_path, capsys, monkeypatch):
    real = study_run.run_case

    def failing(scenario, *args, **kwargs):
        if scenario.controller.omega_r == 70:
            raise RuntimeError("boom")
        return real(scenario, *args, **kwargs)

    path = write_study(tmp_path, '[sweep]\n"controller.omega_r" = [40, 70]\n')
    out = tmp_path / "out"
    monkeypatch.setattr(study_run, "run_case", failing)
    code = cli.main(["study", str(path), "--out", str(out), "--workers", "1", "--no-case-figures"])
    err = capsys.readouterr().err.splitlines()
    assert code == 1
    assert err[-1] == (f"fivebar study: error: case 1 (controller.omega_r = 70): RuntimeError: boom; the 1 finished "
                       f"case is kept in {out / 'cases'}")
    assert len(case_dirs(out)) == 1 and not (out / "study.nc").exists()
    monkeypatch.setattr(study_run, "run_case", real)
    assert cli.main(["study", str(path), "--out", str(out), "--workers", "1", "--no-case-figures"]) == 0
    err = capsys.readouterr().err
    assert err.count("found done in its directory") == 1 and err.count("computed in") == 1
    assert (out / "study.nc").exists()


def case_dirs(directory):
    cases = pathlib.Path(directory) / "cases"
    return sorted(entry for entry in cases.iterdir() if not entry.name.startswith(".")) if cases.exists() else []


def killed_after(command, out, n_cases, log_path):
    """Run the study ``command`` until ``out`` holds ``n_cases`` case directories, then SIGKILL it.

    Returns
    -------
    (subprocess.Popen, dict)
        The killed process and, per finished case directory, its inode and its envelope's mtime.
    """
    with open(log_path, "w") as log:
        process = subprocess.Popen(command, stdout=log, stderr=log, start_new_session=True)
        try:
            while len(case_dirs(out)) < n_cases and process.poll() is None:
                time.sleep(0.01)
        finally:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    return process, {entry.name: (entry.stat().st_ino, (entry / "envelope.nc").stat().st_mtime_ns)
                     for entry in case_dirs(out)}


def test_a_killed_study_resumes_without_computing_a_finished_case_again(tmp_path, serial):
    study_file = write_study(tmp_path, '[sweep]\n"controller.omega_r" = [40, 70, 100]\n'
                                       '"fuzzy.dispersion.v1" = [2, 5]\n')
    out = tmp_path / "out"
    command = [sys.executable, "-m", "uncertainty.cli.parser", "study", str(study_file), "--out", str(out),
               "--workers", "1", "--no-case-figures"]
    process, finished = killed_after(command, out, 2, tmp_path / "first.log")
    assert process.returncode == -signal.SIGKILL
    assert 2 <= len(finished) < 6, (tmp_path / "first.log").read_text()
    assert not (out / "study.nc").exists()
    rerun = subprocess.run(command, capture_output=True, text=True, check=True)
    log_lines = rerun.stderr.splitlines()
    assert sum("computed in" in line for line in log_lines) == 6 - len(finished), rerun.stderr
    assert sum("found done in its directory, not computed again" in line for line in log_lines) == len(finished)
    for name, stamp in finished.items():
        entry = out / "cases" / name
        assert (entry.stat().st_ino, (entry / "envelope.nc").stat().st_mtime_ns) == stamp
    assert [entry.name for entry in (out / "cases").iterdir() if entry.name.startswith(".")] == []
    with xr.open_dataset(out / "study.nc") as resumed:
        assert_same_numbers(resumed, serial[0])  # the same six cases run at one go


#: Three controller kinds on a short case with the torques among the outputs.
KIND_SWEEP_TOML = SHORT_BASE_TOML + """outputs = ["e_sum", "tau1", "tau2"]
[sweep]
"controller.kind" = ["computed_torque", "pid", "sliding_mode"]
"""


def test_a_killed_kind_sweep_resumes_and_compares_the_kinds_in_controllers_png(tmp_path):
    """A sweep of strings: the kinds are a text coordinate of case, cached and resumed like any other sweep."""
    study_file = tmp_path / "kinds.toml"
    study_file.write_text(KIND_SWEEP_TOML)
    kinds = ["computed_torque", "pid", "sliding_mode"]
    study = descriptions.load(study_file)
    assert [case.coordinates for case in study.cases] == [{"controller.kind": kind} for kind in kinds]
    assert [case.scenario.controller.kind for case in study.cases] == kinds
    out = tmp_path / "out"
    command = [sys.executable, "-m", "uncertainty.cli.parser", "study", str(study_file), "--out", str(out),
               "--workers", "1", "--no-case-figures"]
    process, finished = killed_after(command, out, 1, tmp_path / "first.log")
    assert process.returncode == -signal.SIGKILL
    assert 1 <= len(finished) < 3, (tmp_path / "first.log").read_text()
    rerun = subprocess.run(command, capture_output=True, text=True, check=True)
    assert sum("computed in" in line for line in rerun.stderr.splitlines()) == 3 - len(finished), rerun.stderr
    assert rerun.stderr.count("found done in its directory, not computed again") == len(finished)
    for name, stamp in finished.items():
        entry = out / "cases" / name
        assert (entry.stat().st_ino, (entry / "envelope.nc").stat().st_mtime_ns) == stamp
    assert f"{out}/controllers.png" in rerun.stdout
    assert (out / "controllers.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with xr.open_dataset(out / "study.nc") as dataset:
        assert list(dataset["controller.kind"].values) == kinds
        assert dataset["controller.kind"].dtype.kind in "UO"
        assert list(dataset.output.values) == ["e_sum", "tau1", "tau2"]
        for case, identifier in zip(study.cases, dataset.case_id.values):
            assert identifier == study_cases.case_id(study_cases.key_digest(case, 20))
            with xr.open_dataset(out / "cases" / str(identifier) / "envelope.nc") as alone:
                np.testing.assert_array_equal(dataset.bounds.sel(case=case.index).values, alone.bounds.values)
        # The kinds' torques differ: each case ran its own law, not the default one.
        peaks = (dataset.bounds.sel(alpha=0.0, output="tau1", bound="upper")).max("t").values
        assert len(set(peaks.tolist())) == 3
    # The same directory rerun as a study of another sweep: its stale comparison goes.
    other = write_study(tmp_path, '[sweep]\n"controller.omega_r" = [40]\n', name="other.toml")
    assert cli.main(["study", str(other), "--out", str(out), "--workers", "1", "--no-case-figures",
                     "--quiet"]) == 0
    assert not (out / "controllers.png").exists() and (out / "study_summary.png").exists()


def test_progress_is_one_log_line_per_case_off_a_terminal(serial):
    import io

    stream = io.StringIO()
    uncertainty.study(six_cases(), directory=serial[1], progress=StudyProgress(stream))
    lines = stream.getvalue().splitlines()
    assert lines[0] == "study: 6 cases, 6 found done, 0 to compute on this process"
    assert len(lines) == 7 and all("found done in its directory" in line for line in lines[1:])
    assert lines[4].startswith("case 3 ") and "controller.omega_r = 70, fuzzy.dispersion.v1 = 5" in lines[4]
    terminal = io.StringIO()
    uncertainty.study(six_cases(), directory=serial[1], progress=StudyProgress(terminal, terminal=True))
    assert terminal.getvalue().count("\r") == 7 and terminal.getvalue().endswith("\n")
    assert "study: 6/6 cases (6 found done)" in terminal.getvalue()


# ----------------------------------------------------------------------------- the kernel cache

BUILD_SCRIPT = """
import json, os, pathlib, subprocess, sys, time
ready, go = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
from uncertainty.simulation import lanes
from uncertainty.simulation import simulate
from uncertainty.model.scenario import preset
from uncertainty.simulation.simulate import Simulator
compilations = []
real_run = subprocess.run
def counting_run(arguments, *args, **kwargs):
    if "-o" in arguments:
        compilations.append(arguments[-1])
    return real_run(arguments, *args, **kwargs)
subprocess.run = counting_run
ready.touch()
while not go.exists():
    time.sleep(0.001)
kernel = lanes.rollout_kernel("friction")
scalar = simulate._native_rollout(7, "friction")
run = Simulator.from_scenario(preset()).run()
print(json.dumps({"library": str(kernel.library), "vectorised": kernel.vectorised,
                  "max_e1": float(abs(run.e[:, 0]).max()), "compilations": len(compilations)}))
"""


def test_two_processes_building_the_same_new_kernel_both_succeed_with_one_library(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    script = tmp_path / "build.py"
    script.write_text(BUILD_SCRIPT)
    environment = {**os.environ, "FIVEBAR_CACHE_DIR": str(cache)}
    go = tmp_path / "go"
    processes = [subprocess.Popen([sys.executable, str(script), str(tmp_path / f"ready{i}"), str(go)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment)
                 for i in range(2)]
    while not all((tmp_path / f"ready{i}").exists() for i in range(2)):
        assert all(process.poll() is None for process in processes)
        time.sleep(0.01)
    go.touch()  # both start building at the same moment
    results = []
    for process in processes:
        out, err = process.communicate(timeout=600)
        assert process.returncode == 0, err
        results.append(json.loads(out))
    # Each library compiled once, by one of the two (the other waited for its lock and loaded it).
    compilations = [result.pop("compilations") for result in results]
    if results[0]["vectorised"]:
        assert sum(compilations) == 2, compilations
    assert results[0] == results[1]
    libraries = sorted(path.name for path in cache.iterdir() if path.suffix == ".so")
    assert len(libraries) == 2  # the lane roll-out and the scalar one, each once
    assert pathlib.Path(results[0]["library"]).name in libraries
    assert not [path for path in cache.iterdir() if path.name.startswith(".") or path.suffix == ".failed"]


PROBE = "double fivebar_probe(double x) { return 2 * x; }\n"


@pytest.fixture
def faked_compiler(tmp_path, monkeypatch):
    """Replace the compiler run by ``lanes._build`` with scripted outcomes; returns the list of outcomes."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    real = subprocess.run
    outcomes = []

    def run(arguments, *args, **kwargs):
        if "-o" in arguments and outcomes:
            returncode, stderr = outcomes.pop(0)
            if returncode is not None:
                return subprocess.CompletedProcess(arguments, returncode, "", stderr)
        return real(arguments, *args, **kwargs)

    monkeypatch.setattr(lanes.subprocess, "run", run)
    return outcomes


def test_a_compiler_killed_by_a_signal_does_not_poison_the_cache(tmp_path, faked_compiler):
    faked_compiler.append((-9, ""))
    library, error = lanes._compile("probe", PROBE, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None)
    assert library is None and "exited with status -9" in error
    assert not list(tmp_path.glob("*.failed"))
    library, error = lanes._compile("probe", PROBE, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None)
    assert error == "" and library.exists()


def test_a_failure_is_recorded_only_when_it_repeats(tmp_path, faked_compiler):
    faked_compiler.append((1, "error: a passing accident"))  # then the real compiler
    library, error = lanes._compile("probe", PROBE, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None)
    assert error == "" and library.exists() and not list(tmp_path.glob("*.failed"))
    other = PROBE.replace("2 * x", "3 * x")
    faked_compiler.extend([(1, "error: for good"), (1, "error: for good")])
    library, error = lanes._compile("probe", other, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None)
    assert library is None and error == "error: for good"
    (marker,) = tmp_path.glob("*.failed")
    assert marker.read_text() == "error: for good"
    faked_compiler.append((0, "must not be compiled again"))
    assert lanes._compile("probe", other, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, None) == \
        (None, "error: for good")
    assert faked_compiler == [(0, "must not be compiled again")]
