"""Properties of trajectories inside and outside the workspace.

A random circle, line or via-point path either builds or is refused with a
``ScenarioError`` naming a ``trajectory`` key; a path that builds either runs to a
finite result that starts on the reference, or (a path faster than the closed loop can
follow, driving the plant out of its loop closure) stops with a ``PlantError`` naming
the plant and the instant.  Never another exception, never an error from CasADi.
"""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tests.properties import count_example
from uncertainty.model.scenario import ScenarioError
from uncertainty.model.scenario_file import from_dict
from uncertainty.model.validity import PlantError
from uncertainty.simulation.simulate import Simulator

#: Points anywhere around the robot: inside its workspace, near its singularities and far outside.
coordinate_x = st.floats(min_value=-0.6, max_value=0.6, allow_nan=False)
coordinate_y = st.floats(min_value=-0.3, max_value=0.7, allow_nan=False)
points = st.tuples(coordinate_x, coordinate_y).map(list)


@st.composite
def trajectory_tables(draw):
    kind = draw(st.sampled_from(["circle", "line", "via_points"]))
    table = {"duration": 0.1, "dt": 0.002}
    if kind == "circle":
        table.update(centre=draw(points), radius=draw(st.floats(min_value=1e-4, max_value=0.4)),
                     period=draw(st.floats(min_value=0.05, max_value=5.0)))
    elif kind == "line":
        table.update(kind="line", start=draw(points), end=draw(points),
                     motion_time=draw(st.floats(min_value=0.01, max_value=0.1)),
                     profile=draw(st.sampled_from(["quintic", "trapezoidal"])))
    else:
        n = draw(st.integers(2, 5))
        steps = draw(st.lists(st.floats(min_value=0.005, max_value=0.02), min_size=n - 1, max_size=n - 1))
        table.update(kind="via_points", points=draw(st.lists(points, min_size=n, max_size=n)),
                     times=[0.0, *np.cumsum(steps).tolist()])
    return table


@given(trajectory_tables())
def test_a_path_builds_and_runs_or_is_refused_naming_the_trajectory(table):
    count_example("random paths in and out of the workspace")
    settings = {"trajectory": table, "fuzzy": {"dispersion": {"v1": 5}}}
    try:
        scenario = from_dict(settings)
    except ScenarioError as error:
        assert str(error).startswith("trajectory"), str(error)
        return
    try:
        run = Simulator.from_scenario(scenario).run()
    except PlantError as error:
        assert "plant" in str(error) and " at t = " in str(error), str(error)
        return
    assert np.all(np.isfinite(run.e)) and np.all(np.isfinite(run.xy)) and np.all(np.isfinite(run.tau))
    np.testing.assert_allclose(run.xy[0], run.xy_reference[0], rtol=0, atol=1e-12)
