"""Analyses report how they were integrated and their discretisation error: meta.json, envelope.nc, the CLI.

A short analysis (0.3 s of the paper circle, v1 and d2 fuzzy, a few DE
generations), with ``[integration] substeps`` 1, 2 and ``"auto"``.  ``"auto"``
must take more steps where the Coulomb compensation is stiff (joint velocities
near zero with the plants' friction off the model's), one elsewhere, give the
same numbers when run again, and its bounds must be closer to an analysis at 8
substeps everywhere than those of one substep.
"""

import dataclasses
import json
import types
import warnings

import numpy as np
import pytest

import uncertainty
from uncertainty.cli import parser as cli
from uncertainty.model.parameters import INDEX
from uncertainty.report import xarray_io
from uncertainty.search import integration_check
from uncertainty.search.envelope import output_values
from uncertainty.simulation import step_control
from uncertainty.simulation.simulate import Simulator

SHORT = """\
[trajectory]
duration = 0.3
[fuzzy]
alpha_levels = [0, 0.5, 1]
[fuzzy.dispersion]
v1 = 5
d2 = 5
[analysis]
generations = 3
[integration]
substeps = {substeps}
"""


def scenario(substeps):
    return uncertainty.from_dict({"trajectory": {"duration": 0.3}, "fuzzy": {"alpha_levels": [0, 0.5, 1],
                                  "dispersion": {"v1": 5, "d2": 5}}, "analysis": {"generations": 3},
                                  "integration": {"substeps": substeps}})


@pytest.fixture(scope="module")
def results():
    return {substeps: uncertainty.analyze(scenario(substeps), progress=False) for substeps in (1, "auto", 8)}


def test_a_fixed_schedule_is_reported_with_its_estimate(results):
    report = results[1].integration
    assert report["mode"] == "fixed" and report["substeps"] == [[1, 300]] and report["substeps_max"] == 1
    assert set(report["error_estimate"]) == set(results[1].outputs)
    assert all(value >= 0 for value in report["error_estimate"].values())
    assert report["met"] == (max(report["error_estimate"].values()) <= report["tolerance"])
    assert report["search_tolerance"] == 1e-4
    np.testing.assert_array_equal(results[1].substeps, np.ones(300))


def test_auto_refines_where_the_compensation_is_stiff_only(results):
    result = results["auto"]
    counts = result.substeps
    plan = result.integration["plan"]
    assert result.integration["mode"] == "auto"
    assert plan["stiff_intervals"] > 0 and counts.max() > 1
    assert 1 < counts.mean() < counts.max()  # fine only in places
    # The stiff intervals are those where a joint's reference velocity is small: the rest keep one step.
    simulator = uncertainty.Simulator.from_scenario(scenario(1))
    slow = np.abs(simulator.reference_outputs[2:4]).min(axis=0)[:-1] < 0.3
    assert np.all(counts[~slow] == 1)
    assert plan["coulomb_mismatch"] == [0.0, pytest.approx(2.5)]  # d2 fuzzy by 5 % of 50 N m


def test_auto_bounds_are_closer_to_a_finer_analysis_than_one_substep(results):
    fine = results[8].bounds
    widths = np.max(fine[:, 0, :, 1] - fine[:, 0, :, 0], axis=1)[:, None, None, None]
    one = np.max(np.abs(results[1].bounds - fine) / widths)
    auto = np.max(np.abs(results["auto"].bounds - fine) / widths)
    assert auto < one / 4, (auto, one)


def test_auto_gives_the_same_numbers_again(results):
    again = uncertainty.analyze(scenario("auto"), progress=False)
    np.testing.assert_array_equal(again.bounds, results["auto"].bounds)
    np.testing.assert_array_equal(again.substeps, results["auto"].substeps)
    assert again.integration == results["auto"].integration


def test_the_witness_estimate_is_that_of_every_witness_run_whole_at_once(results, monkeypatch):
    """The estimate folds batches of witnesses run to their horizons; here every witness runs to the end in one
    batch, its values past its horizon dropped, and the extremes over each box are taken at once."""
    result = results["auto"]
    simulator = Simulator.from_scenario(scenario("auto")).with_substeps(result.substeps)
    indices = [INDEX[name] for name in result.uncertain]

    def plants_of(points):
        plants = np.tile(result.robot, (len(points), 1))
        plants[:, indices] = points
        return plants

    flat = result.arguments.reshape(-1, len(indices))
    points, inverse = np.unique(flat, axis=0, return_inverse=True)
    assert len(points) > 3 * 7  # several batches below
    instants = np.broadcast_to(np.arange(len(result.t))[None, None, :, None], result.bounds.shape).reshape(-1)
    horizons = np.zeros(len(points), dtype=np.int64)
    np.maximum.at(horizons, inverse.ravel(), instants)
    finer = simulator.with_substeps(step_control.doubled(simulator.substeps))
    fine = output_values(finer.outputs(plants_of(points))[1], result.outputs)  # (n, n_out, n_t), whole runs
    past = np.arange(len(result.t))[None, :] > horizons[:, None]  # (n, n_t)
    fine[np.broadcast_to(past[:, None, :], fine.shape)] = np.nan
    extremes = result.bounds.copy()
    for a, box in enumerate(result.boxes):
        inside = np.all((points >= box[:, 0]) & (points <= box[:, 1]), axis=1)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN instants
            extremes[:, a] = np.stack([np.nanmin(fine[inside], axis=0), np.nanmax(fine[inside], axis=0)], axis=-1)
    widths = np.max(result.bounds[:, 0, :, 1] - result.bounds[:, 0, :, 0], axis=1)
    expected = np.nanmax(np.abs(extremes - result.bounds), axis=(1, 2, 3)) / widths
    assert result.integration["error_estimate"] == dict(zip(result.outputs, expected.tolist()))
    monkeypatch.setattr(integration_check, "WITNESS_BATCH", 7)
    envelope = types.SimpleNamespace(bounds=result.bounds, arguments=result.arguments)
    estimate, _ = integration_check.witness_estimate(simulator, envelope, plants_of, result.outputs, result.boxes)
    assert estimate == result.integration["error_estimate"]


def test_the_representative_points_are_the_nominal_the_corners_and_drawn_points():
    box = np.array([[0.0, 1.0], [2.0, 4.0]])
    points = integration_check.representative_points(box, np.array([0.5, 3.0]), seed=7)
    assert len(points) == 1 + 4 + integration_check.INTERIOR_POINTS
    assert np.all((points >= box[:, 0]) & (points <= box[:, 1]))
    np.testing.assert_array_equal(points, integration_check.representative_points(box, np.array([0.5, 3.0]), 7))


def test_meta_envelope_and_the_command_line_carry_the_report(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(SHORT.format(substeps=2))
    assert cli.main(["analyze", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "integration: RK4, 2 to 2 substeps per interval (mean 2.00, fixed)" in printed
    meta = json.loads((tmp_path / "out" / "meta.json").read_text())
    assert meta["integration"]["substeps"] == [[2, 300]]
    assert meta["settings"]["integration"] == {"substeps": 2, "tolerance": 2e-4}
    dataset = xarray_io.read_netcdf(tmp_path / "out" / "envelope.nc")
    np.testing.assert_array_equal(dataset["substeps"].values, np.full(300, 2))
    estimate = meta["integration"]["error_estimate"]
    np.testing.assert_allclose(dataset["discretisation_error"].values,
                               [estimate[name] for name in dataset["output"].values])
    loaded = uncertainty.FuzzyResult.load(tmp_path / "out")
    assert loaded.integration == meta["integration"]
    np.testing.assert_array_equal(loaded.substeps, np.full(300, 2))


def test_simulate_reports_its_estimate(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(SHORT.format(substeps='"auto"'))
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "run"), "--plant", "d2=47.5"]) == 0
    printed = capsys.readouterr().out
    assert "integration: RK4, 1 to " in printed and "auto" in printed
    summary = json.loads((tmp_path / "run" / "simulation.json").read_text())
    assert summary["integration"]["mode"] == "auto"
    assert summary["integration"]["met"] is True
    assert max(summary["integration"]["error_estimate"].values()) <= 2e-4


def test_substeps_change_the_settings_digest_of_a_result():
    one, two = scenario(1), dataclasses.replace(scenario(1), simulation=dataclasses.replace(
        scenario(1).simulation, substeps=2))
    assert one.to_dict()["integration"] != two.to_dict()["integration"]


def test_a_run_that_tracks_exactly_is_measured_against_the_scale_floor():
    """e and P within a nanoradian and a nanometre: the scale is the floor, not the run's own (0) peak."""
    measure = step_control.run_measure_with(np.zeros((5, 2)))
    outputs = np.zeros((1, 5, 6))
    finer = outputs.copy()
    finer[0, 3, 0] = 1e-13  # e1 moves by 1e-13 rad under halving
    finer[0, 2, 2:4] = [3e-14, 4e-14]  # P by 5e-14 m
    estimate, scales, angle_scale = measure(outputs, finer)
    assert scales == {"e": step_control.RUN_SCALE_FLOOR, "P": step_control.RUN_SCALE_FLOOR} and angle_scale == 1e-9
    assert estimate["e"] == pytest.approx(1e-4) and estimate["P"] == pytest.approx(5e-5)
    outputs[0, 1, 1] = 2e-3  # a real peak is its own scale
    assert measure(outputs, finer)[1]["e"] == 2e-3


def test_a_run_that_tracks_exactly_meets_the_tolerance_without_refining_rounding():
    """Feed-forward on the exact model: what error is left is RK4's; "auto" meets the tolerance against the
    scale floor with local targets no finer than the probe's rounding (not 64 steps everywhere)."""
    scenario = uncertainty.from_dict({"trajectory": {"duration": 0.3},
                                      "controller": {"acceleration_feedforward": True}})
    run = uncertainty.Simulator.from_scenario(scenario).run()
    assert run.integration.mode == "auto" and run.integration.met
    assert np.abs(run.e).max() < 1e-12
    assert run.integration.substeps.max() < step_control.MAX_SUBSTEPS
