"""Trajectory kinds: exact derivatives, rest at the ends, exact knots, samples files, runs through the CLI."""

import csv
import re

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from generated import fivebar
from uncertainty.cli import parser as cli
from uncertainty.model.trajectories import (
    Line,
    Samples,
    SamplesFileError,
    TrajectorySettingError,
    ViaPoints,
    read_samples,
)
from uncertainty.model.trajectory import Circle
from uncertainty.model.trajectory_settings import KINDS

START, END = (-0.05, 0.08), (0.05, 0.12)
VIA_POINTS = [(-0.05, 0.08), (-0.02, 0.12), (0.03, 0.115), (0.05, 0.09), (0.0, 0.07)]
VIA_TIMES = [0.0, 0.3, 0.65, 0.9, 1.3]


def sample_path(n=12, motion_time=1.1):
    """A smooth closed-form path sampled at uneven times (first 0)."""
    t = np.sort(np.concatenate([[0.0, motion_time], np.random.default_rng(3).uniform(0, motion_time, n - 2)]))
    xy = np.column_stack([0.04 * np.sin(2.5 * t), 0.1 + 0.03 * np.cos(1.7 * t)])
    return t, xy


EXAMPLES = {
    "circle": Circle(),
    "line_quintic": Line(START, END, 1.0),
    "line_trapezoidal": Line(START, END, 1.0, profile="trapezoidal", blend_time=0.3),
    "via_points": ViaPoints(VIA_POINTS, VIA_TIMES),
    "samples": Samples(*sample_path()),
}
# Where the second derivative may jump (central differences of P'' are not used across these).
BREAKS = {
    "circle": [],
    "line_quintic": [1.0],
    "line_trapezoidal": [0.3, 0.7, 1.0],
    "via_points": VIA_TIMES,
    "samples": list(sample_path()[0]),
}
MOTION_TIME = {"line_quintic": 1.0, "line_trapezoidal": 1.0, "via_points": VIA_TIMES[-1],
               "samples": sample_path()[0][-1]}


def derivatives(trajectory):
    """t -> (P, dP/dt, d2P/dt2) by CasADi's automatic differentiation."""
    t = ca.SX.sym("t")
    xy = trajectory.position(t)
    velocity = ca.jacobian(xy, t)
    return ca.Function("derivatives", [t], [xy, velocity, ca.jacobian(velocity, t)])


def evaluate(function, times):
    values = function.map(len(times))(np.asarray(times, dtype=float)[None, :])
    return [np.asarray(v).T for v in values]


def instants_away_from(breaks, n=40, end=1.5, gap=1e-3):
    times = np.random.default_rng(0).uniform(gap, end, 4 * n)
    keep = np.all(np.abs(times[:, None] - np.asarray(breaks + [0.0])[None, :]) > gap, axis=1)
    return times[keep][:n]


@pytest.mark.parametrize("name", EXAMPLES)
def test_derivatives_agree_with_central_differences(name):
    # Steps: 1e-5 s for P' (truncation h^2 P'''/6 and rounding eps |P| / h stay below 1e-8 of the peak of P'),
    # 5e-5 s for the second difference (truncation h^2 P''''/12 and rounding 4 eps |P| / h^2 below 1e-7 of
    # the peak of P''); the instants keep 1 ms away from any piece boundary, where P''' or P'' may jump.
    function = derivatives(EXAMPLES[name])
    times = instants_away_from(BREAKS[name])
    xy, velocity, acceleration = evaluate(function, times)
    peak_velocity = np.abs(velocity).max()
    peak_acceleration = np.abs(acceleration).max()
    assert peak_velocity > 0 and peak_acceleration > 0
    h = 1e-5
    ahead, behind = evaluate(function, times + h)[0], evaluate(function, times - h)[0]
    np.testing.assert_allclose(velocity, (ahead - behind) / (2 * h), rtol=0, atol=1e-6 * peak_velocity)
    h = 5e-5
    ahead, behind = evaluate(function, times + h)[0], evaluate(function, times - h)[0]
    np.testing.assert_allclose(acceleration, (ahead - 2 * xy + behind) / h ** 2, rtol=0,
                               atol=1e-6 * peak_acceleration)


@pytest.mark.parametrize("name", ["line_quintic", "via_points"])
def test_rest_to_rest_kinds_start_and_end_with_exactly_zero_velocity_and_acceleration(name):
    _, velocity, acceleration = evaluate(derivatives(EXAMPLES[name]), [0.0, MOTION_TIME[name]])
    assert np.all(velocity == 0.0) and np.all(acceleration == 0.0)


def test_trapezoidal_line_starts_and_ends_at_zero_velocity_with_the_blend_acceleration():
    line = EXAMPLES["line_trapezoidal"]
    _, velocity, acceleration = evaluate(derivatives(line), [0.0, 1.0])
    assert np.all(velocity == 0.0)
    blend_acceleration = (np.array(END) - np.array(START)) / ((1.0 - 0.3) * 0.3)
    np.testing.assert_allclose(acceleration, [blend_acceleration, -blend_acceleration], rtol=1e-14)


@pytest.mark.parametrize("name", list(MOTION_TIME))
def test_p_holds_at_the_last_point_after_the_motion(name):
    trajectory = EXAMPLES[name]
    xy, velocity, acceleration = evaluate(derivatives(trajectory), MOTION_TIME[name] + np.array([1e-9, 0.1, 0.7]))
    last = {"line_quintic": END, "line_trapezoidal": END, "via_points": VIA_POINTS[-1],
            "samples": sample_path()[1][-1]}[name]
    assert np.all(xy == np.asarray(last)) and np.all(velocity == 0.0) and np.all(acceleration == 0.0)


def test_quintic_line_is_the_minimum_jerk_polynomial():
    times = np.linspace(0, 1.0, 201)
    xy, velocity, acceleration = evaluate(derivatives(EXAMPLES["line_quintic"]), times)
    s = 10 * times ** 3 - 15 * times ** 4 + 6 * times ** 5
    ds = 30 * times ** 2 - 60 * times ** 3 + 30 * times ** 4
    dds = 60 * times - 180 * times ** 2 + 120 * times ** 3
    delta = np.array(END) - np.array(START)
    np.testing.assert_allclose(xy, np.array(START) + s[:, None] * delta, rtol=0, atol=1e-15)
    np.testing.assert_allclose(velocity, ds[:, None] * delta, rtol=0, atol=1e-14)
    np.testing.assert_allclose(acceleration, dds[:, None] * delta, rtol=0, atol=1e-13)


def toolbox_trapezoidal(q0, qf, T, V=None):
    """The Robotics Toolbox's ``trapezoidal_func`` (q, qd, qdd at a time), written out for comparison."""
    V = (qf - q0) / T * 1.5 if V is None else V
    tb = (q0 - qf + V * T) / V
    a = V / tb

    def at(t):
        if t <= tb:
            return q0 + a / 2 * t ** 2, a * t, a
        if t <= T - tb:
            return (qf + q0 - V * T) / 2 + V * t, V, 0.0
        if t <= T:
            return qf - a / 2 * T ** 2 + a * T * t - a / 2 * t ** 2, a * T - a * t, -a
        return qf, 0.0, 0.0
    return at, tb


@pytest.mark.parametrize("blend_time, speed_factor", [(None, None), (0.25, 1 / 0.75), (0.5, 2.0)])
def test_trapezoidal_line_is_the_toolbox_lspb(blend_time, speed_factor):
    # With no blend time the toolbox's default speed (1.5 x the mean) gives blend_time = motion_time / 3.
    T = 1.2
    line = Line(START, END, T, profile="trapezoidal", blend_time=None if blend_time is None else blend_time * T)
    times = instants_away_from([line.blend_time, T - line.blend_time, T], end=1.5)
    xy, velocity, acceleration = evaluate(derivatives(line), times)
    for axis in (0, 1):
        q0, qf = START[axis], END[axis]
        at, tb = toolbox_trapezoidal(q0, qf, T, None if speed_factor is None else speed_factor * (qf - q0) / T)
        assert tb == pytest.approx(line.blend_time, rel=1e-12)
        expected = np.array([at(t) for t in times])
        np.testing.assert_allclose(xy[:, axis], expected[:, 0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(velocity[:, axis], expected[:, 1], rtol=0, atol=1e-14)
        np.testing.assert_allclose(acceleration[:, axis], expected[:, 2], rtol=1e-12, atol=1e-14)


def test_via_points_pass_every_point_at_its_time():
    xy, _, _ = evaluate(derivatives(EXAMPLES["via_points"]), VIA_TIMES)
    np.testing.assert_allclose(xy, VIA_POINTS, rtol=0, atol=1e-12)


def test_via_points_are_c2_with_the_clamped_spline_at_the_knots():
    path = EXAMPLES["via_points"]
    function = derivatives(path)
    knots = np.array(VIA_TIMES[1:-1])
    before = evaluate(function, np.nextafter(knots, -np.inf))
    at = evaluate(function, knots)
    spline = CubicSpline(VIA_TIMES, VIA_POINTS, bc_type="clamped")
    for order, (left, right) in enumerate(zip(before, at)):
        scale = np.abs(evaluate(function, np.linspace(0, VIA_TIMES[-1], 301))[order]).max()
        np.testing.assert_allclose(left, right, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(right, spline(knots, order), rtol=0, atol=1e-12 * scale)


def test_two_via_points_are_the_quintic_line():
    times = np.linspace(0, 1.5, 151)
    two = evaluate(derivatives(ViaPoints([START, END], [0.0, 1.0])), times)
    line = evaluate(derivatives(EXAMPLES["line_quintic"]), times)
    for a, b in zip(two, line):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)


def test_samples_reproduce_their_samples_and_follow_the_clamped_spline():
    t, xy = sample_path()
    function = derivatives(EXAMPLES["samples"])
    np.testing.assert_allclose(evaluate(function, t)[0], xy, rtol=0, atol=1e-12)
    spline = CubicSpline(t, xy, bc_type="clamped")
    times = np.linspace(0, t[-1], 397)
    for order, value in enumerate(evaluate(function, times)):
        expected = spline(times, order)
        np.testing.assert_allclose(value, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_the_joint_references_of_every_kind_are_the_inverse_kinematics_of_p(paper):
    from uncertainty.model.trajectory import reference_function

    for trajectory in EXAMPLES.values():
        times = np.linspace(0, 1.5, 31)
        r, xy = (np.asarray(a) for a in reference_function(trajectory, paper).map(len(times))(times[None, :]))
        np.testing.assert_allclose(r[0:2], np.asarray(fivebar.inverse_kinematics.map(len(times))(xy, paper)),
                                   rtol=0, atol=1e-14)


def test_registry_names_each_kind_by_its_description():
    assert set(KINDS) == {"circle", "line", "via_points", "samples"}
    for example in EXAMPLES.values():
        kind = KINDS[example.describe()["kind"]]
        assert isinstance(example, kind.trajectory_class)
    np.testing.assert_array_equal(EXAMPLES["via_points"].via_points, VIA_POINTS)
    assert EXAMPLES["via_points"].describe()["points"] == [list(p) for p in VIA_POINTS]


@pytest.mark.parametrize("make, key", [
    (lambda: Line(START, END, 0.0), "motion_time"),
    (lambda: Line(START, END, -1.0), "motion_time"),
    (lambda: Line((0.0,), END, 1.0), "start"),
    (lambda: Line(START, ("a", 0.1), 1.0), r"end\[0\]"),
    (lambda: Line(START, END, 1.0, profile="cubic"), "profile"),
    (lambda: Line(START, END, 1.0, blend_time=0.2), "blend_time"),
    (lambda: Line(START, END, 1.0, profile="trapezoidal", blend_time=0.6), "blend_time"),
    (lambda: Line(START, END, 1.0, profile="trapezoidal", blend_time=0.0), "blend_time"),
    (lambda: ViaPoints([START], [0.0]), "points"),
    (lambda: ViaPoints([START, END], [0.0]), "times"),
    (lambda: ViaPoints([START, END], [0.1, 1.0]), r"times\[0\]"),
    (lambda: ViaPoints([START, END, START], [0.0, 1.0, 1.0]), r"times\[2\]"),
    (lambda: ViaPoints([START, (0.0, float("nan"))], [0.0, 1.0]), r"points\[1\]\[1\]"),
    (lambda: Samples([0.0, 0.1, 0.2], [START, END, START]), "xy"),
    (lambda: Samples([0.0, 0.1, 0.3, 0.2], [START, END, START, END]), r"t\[3\]"),
])
def test_bad_settings_name_their_key(make, key):
    with pytest.raises(TrajectorySettingError, match=f"^{key}: "):
        make()


def write_samples(path, rows, header="t,x,y"):
    path.write_text(header + "\n" + "".join(row + "\n" for row in rows))
    return path


def test_a_samples_file_is_read_in_any_column_order(tmp_path):
    t, xy = sample_path()
    path = tmp_path / "path.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["y", "t", "x"])
        for time, (x, y) in zip(t, xy):
            writer.writerow([repr(float(y)), repr(float(time)), repr(float(x))])
    samples = read_samples(path)
    np.testing.assert_array_equal(samples.t, t)
    np.testing.assert_array_equal(samples.xy, xy)
    assert samples.describe() == {"kind": "samples", "file": str(path), "n_samples": len(t),
                                  "motion_time": t[-1]}


GOOD_ROWS = ["0,0.0,0.1", "0.1,0.01,0.1", "0.2,0.02,0.11", "0.3,0.02,0.12"]
BAD_FILES = [
    ("t,x\n0,0\n0.1,0\n0.2,0\n0.3,0\n", r"row 1: missing column 'y'"),
    ("t,x,y,z\n" + "\n".join(r + ",1" for r in GOOD_ROWS) + "\n", r"row 1: unknown column 'z'"),
    ("t,x,t\n" + "\n".join(GOOD_ROWS) + "\n", r"row 1: column 't' appears 2 times"),
    ("t,x,y\n0,0,0.1\n0.1,0,0.1\n0.1,0,0.1\n0.3,0,0.1\n", r"row 4: t must be strictly increasing, got 0.1 after 0.1"),
    ("t,x,y\n0,0,0.1\n0.2,0,0.1\n0.1,0,0.1\n0.3,0,0.1\n", r"row 4: t must be strictly increasing"),
    ("t,x,y\n0,0,0.1\n0.1,nan,0.1\n0.2,0,0.1\n0.3,0,0.1\n", r"row 3: x is not a finite number: 'nan'"),
    ("t,x,y\n0,0,0.1\n0.1,0,inf\n0.2,0,0.1\n0.3,0,0.1\n", r"row 3: y is not a finite number"),
    ("t,x,y\n0,0,0.1\n0.1,0,abc\n0.2,0,0.1\n0.3,0,0.1\n", r"row 3: y is not a number: 'abc'"),
    ("t,x,y\n0,0,0.1\n0.1,0,\n0.2,0,0.1\n0.3,0,0.1\n", r"row 3: y is not a number: ''"),
    ("t,x,y\n0,0,0.1\n0.1,0\n0.2,0,0.1\n0.3,0,0.1\n", r"row 3: expected 3 values, got 2"),
    ("t,x,y\n0,0,0.1\n\n0.2,0,0.1\n0.3,0,0.1\n", r"row 3: empty row"),
    ("t,x,y\n0,0,0.1\n0.1,0,0.1\n0.2,0,0.1\n", r"at least 4 samples are needed, got 3"),
    ("t,x,y\n0.1,0,0.1\n0.2,0,0.1\n0.3,0,0.1\n0.4,0,0.1\n", r"row 2: the first time must be 0, got 0.1"),
    ("", r"empty file"),
]


@pytest.mark.parametrize("text, message", BAD_FILES)
def test_bad_samples_files_are_refused_with_file_row_and_reason(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(SamplesFileError, match=f"^{re.escape(str(path))}(, |: ){message}"):
        read_samples(path)


def test_a_missing_or_unreadable_samples_file_is_refused(tmp_path):
    with pytest.raises(SamplesFileError, match=f"^{re.escape(str(tmp_path / 'none.csv'))}: no such file"):
        read_samples(tmp_path / "none.csv")
    with pytest.raises(SamplesFileError, match=f"^{re.escape(str(tmp_path))}: cannot be read"):
        read_samples(tmp_path)
    (tmp_path / "binary.csv").write_bytes(b"t,x,y\n\xff\xfe\n")
    with pytest.raises(SamplesFileError, match="binary.csv: cannot be read"):
        read_samples(tmp_path / "binary.csv")


# --- every kind through `fivebar simulate` and `fivebar analyze` -------------------------------------------

SHORT_RUN = ('duration = 0.3\n[fuzzy]\nalpha_levels = [0, 1]\n[fuzzy.dispersion]\nv1 = 5\n'
             '[analysis]\ngenerations = 2\npolish = false\n')
KIND_TABLES = {
    "circle": 'kind = "circle"\nperiod = 0.6\n',
    "line_quintic": 'kind = "line"\nstart = [-0.05, 0.08]\nend = [0.05, 0.12]\nmotion_time = 0.2\n',
    "line_trapezoidal": 'kind = "line"\nstart = [-0.05, 0.08]\nend = [0.05, 0.12]\nmotion_time = 0.2\n'
                        'profile = "trapezoidal"\nblend_time = 0.05\n',
    "via_points": 'kind = "via_points"\npoints = [[-0.05, 0.08], [0.0, 0.12], [0.04, 0.1]]\ntimes = [0, 0.1, 0.25]\n',
    "samples": 'kind = "samples"\nfile = "path.csv"\n',
}
LAST_POINT = {"line_quintic": (0.05, 0.12), "line_trapezoidal": (0.05, 0.12), "via_points": (0.04, 0.1),
              "samples": (0.03, 0.11)}


def scenario_file(tmp_path, name):
    write_samples(tmp_path / "path.csv", ["0,-0.03,0.1", "0.05,-0.02,0.105", "0.1,0.0,0.11", "0.2,0.03,0.11"])
    path = tmp_path / f"{name}.toml"
    table, rest = SHORT_RUN.split("\n[fuzzy]", 1)
    path.write_text("[trajectory]\n" + KIND_TABLES[name] + table + "\n[fuzzy]" + rest)
    return path


@pytest.mark.parametrize("name", KIND_TABLES)
def test_every_kind_runs_through_simulate(tmp_path, name, paper, capsys):
    path = scenario_file(tmp_path, name)
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 0
    table = np.genfromtxt(tmp_path / "out" / "simulation.csv", delimiter=",", names=True)
    assert table["t"][-1] == pytest.approx(0.3)
    assert (tmp_path / "out" / "fig6_workspace.png").stat().st_size > 0
    if name in LAST_POINT:  # the reference holds at the last point: its joint angles are those of the point
        qd_last = np.asarray(fivebar.inverse_kinematics(np.array(LAST_POINT[name]), paper)).ravel()
        np.testing.assert_allclose([table["qd1"][-1], table["qd2"][-1]], qd_last, rtol=0, atol=1e-14)


@pytest.mark.parametrize("name", KIND_TABLES)
def test_every_kind_runs_through_analyze(tmp_path, name, capsys):
    path = scenario_file(tmp_path, name)
    out = tmp_path / "out"
    assert cli.main(["analyze", str(path), "--out", str(out), "--no-progress"]) == 0
    rows = np.genfromtxt(out / "envelope.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert len(rows) == 5 * 2 * 301
    lower, upper = rows["lower"], rows["upper"]
    assert np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower <= upper)
    for output in ("e1", "e2", "e_sum", "xp", "yp"):
        outer = rows[(rows["output"] == output) & (rows["alpha"] == 0)]
        inner = rows[(rows["output"] == output) & (rows["alpha"] == 1)]
        assert np.all(outer["lower"] <= inner["lower"]) and np.all(inner["upper"] <= outer["upper"])
    assert (out / "fig9_end_effector.png").exists()
