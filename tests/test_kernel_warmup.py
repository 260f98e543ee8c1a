"""First-run builds: libraries built as separate jobs, the polish's beside the kernels only on a free core."""

import pathlib

import casadi as ca
import numpy as np

from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.model.scenario_file import load
from uncertainty.search import kernel_warmup, native_segments, polish
from uncertainty.simulation import compiled, lane_source, lanes
from uncertainty.simulation.simulate import Simulator

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def small_function(name):
    x = ca.MX.sym("x", 2)
    return ca.Function(name, [x], [ca.sin(x[0]) * x[1]])


def test_a_library_build_is_a_job_run_apart_and_found_afterwards(tmp_path, monkeypatch):
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    function = small_function("warmup_test_function")
    library, job = compiled.library_build(function, with_jacobian=True)
    assert job is not None and not library.exists()  # the C is written, the compiler not run yet
    assert job() and library.exists()
    assert compiled.library_build(function, with_jacobian=True) == (library, None)
    assert compiled.build_library(function, with_jacobian=True) == library
    external = ca.external(function.name(), str(library))
    np.testing.assert_allclose(float(external([0.3, 2.0])), np.sin(0.3) * 2.0, rtol=1e-15)


def test_the_polish_is_built_beside_the_kernels_only_on_a_core_they_leave_free(monkeypatch):
    scenario = preset("paper")
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    jobs, prebuilt = [], []

    def recording_build(function, name=None, with_jacobian=False, flags=compiled.CFLAGS):
        assert with_jacobian and function.name().startswith("polish_outputs_") and flags == polish.POLISH_FLAGS
        return None, lambda: jobs.append(function.name()) or True

    monkeypatch.setattr(kernel_warmup, "library_build", recording_build)
    monkeypatch.setattr(kernel_warmup, "compile_workers", lambda: 2)
    monkeypatch.setattr(lanes, "prebuild", lambda name, source: prebuilt.append(name))
    monkeypatch.setattr(native_segments, "built", lambda: True)
    monkeypatch.setattr(lanes, "built", lambda name, source: True)
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=True)  # every kernel built already
    assert jobs == [] and prebuilt == []
    monkeypatch.setattr(lanes, "built", lambda name, source: name != "lanes_rollout_friction")
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=True)  # one build: a core is free
    assert prebuilt == ["lanes_rollout_friction"] and jobs == ["polish_outputs_friction_2000_4"]
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=False)
    assert prebuilt == ["lanes_rollout_friction"] * 2 and len(jobs) == 1
    monkeypatch.setattr(kernel_warmup, "compile_workers", lambda: 1)  # the one core is the kernel's
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=True)
    assert prebuilt == ["lanes_rollout_friction"] * 3 and len(jobs) == 1


def test_a_core_is_left_free_when_the_largest_build_outlasts_the_others():
    # The C sizes (kB) of the paper preset's kernels, and of the pick-and-place example's.
    assert kernel_warmup.core_left_free([230, 32], 2)
    assert not kernel_warmup.core_left_free([340, 151, 121, 99, 39, 31], 2)
    assert kernel_warmup.core_left_free([340, 151, 121, 99, 39, 31], 4)
    assert not kernel_warmup.core_left_free([100, 100], 2) and not kernel_warmup.core_left_free([100], 1)


def test_the_kernels_of_each_example_are_one_set_per_variant():
    """What the three examples compile: the sensitivity kernels of their variant (the general one in kernels of
    two directions), the adjoint sweeps where they take them, and the roll-outs of the nominal and the uncertain
    plants; nothing specialised to the trajectory or the horizon."""
    expected = {
        "paper": ["lanes_sensitivity_friction_4", "lanes_rollout_friction"],
        "pick_and_place": ["lanes_sensitivity_payload_4", "lanes_sensitivity_payload_1", "lanes_adjoint_payload_2",
                           "lanes_adjoint_payload_1", "lanes_rollout_payload", "lanes_rollout_friction"],
        "vertical_via_points": ["lanes_sensitivity_2", "lanes_adjoint_2", "lanes_adjoint_1", "lanes_rollout",
                                "lanes_rollout_friction"],
    }
    for example, names in expected.items():
        scenario = preset("paper") if example == "paper" else load(EXAMPLES / f"{example}.toml")
        simulator = Simulator.from_scenario(scenario)
        indices = [INDEX[name] for name in scenario.uncertain]
        kernels = kernel_warmup.kernel_sources(simulator, scenario.robot, indices)
        assert [name for _, sources, _ in kernels for name, _ in sources()] == names


def test_built_tells_a_cached_library_or_a_recorded_failure(tmp_path, monkeypatch):
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    name, source = lane_source.rollout_source("friction")
    assert not lanes.built(name, source)
    vector = lanes._library_path(name, source, lanes.VECTOR_FLAGS, lanes.VECTOR_LIBRARIES, compiled.compiler())
    portable = lanes._library_path(name, source, lanes.PORTABLE_FLAGS, lanes.PORTABLE_LIBRARIES, compiled.compiler())
    vector.with_suffix(".failed").write_text("no vector build here")
    assert not lanes.built(name, source)  # the portable build is still to be tried
    portable.write_bytes(b"")
    assert lanes.built(name, source)
    vector.with_suffix(".failed").unlink()
    portable.unlink()
    vector.write_bytes(b"")
    assert lanes.built(name, source)
