"""First-run builds: libraries built as separate jobs, the polish's beside the kernels only on a first run."""

import casadi as ca
import numpy as np

from uncertainty.model.parameters import INDEX
from uncertainty.model.scenario import preset
from uncertainty.search import kernel_warmup
from uncertainty.simulation import compiled, lanes
from uncertainty.simulation.simulate import Simulator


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


def test_the_polish_is_built_beside_the_kernels_only_when_a_kernel_is_built(monkeypatch):
    scenario = preset("paper")
    simulator = Simulator.from_scenario(scenario)
    indices = [INDEX[name] for name in scenario.uncertain]
    jobs, prebuilt = [], []

    def recording_build(function, name=None, with_jacobian=False):
        assert with_jacobian and function.name().startswith("polish_outputs_")
        return None, lambda: jobs.append(function.name()) or True

    monkeypatch.setattr(kernel_warmup, "library_build", recording_build)
    monkeypatch.setattr(lanes, "prebuild", lambda name, source: prebuilt.append(name))
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=True)  # every kernel built already
    assert jobs == [] and prebuilt == []
    monkeypatch.setattr(lanes, "built", lambda name, source: name != "lanes_rollout_friction")
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=True)
    assert prebuilt == ["lanes_rollout_friction"] and jobs == ["polish_outputs_friction_2000_4"]
    kernel_warmup.warm_kernels(simulator, scenario.robot, indices, polish=False)
    assert prebuilt == ["lanes_rollout_friction"] * 2 and len(jobs) == 1


def test_built_tells_a_cached_library_or_a_recorded_failure(tmp_path, monkeypatch):
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    name, source = lanes.rollout_source("friction")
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
