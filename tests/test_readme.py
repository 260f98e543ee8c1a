"""The README's Python example runs as printed, and what it prints is what the result holds."""

import pathlib
import re

import matplotlib.pyplot as plt
import numpy as np

import uncertainty

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no Python example"
    assert sum(len(block.splitlines()) for block in blocks) <= 10, "the README's example is longer than ten lines"
    namespace = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    printed = capsys.readouterr().out
    result, scenario, run = namespace["result"], namespace["scenario"], namespace["run"]
    assert result.uncertain == ("m2_1", "v1", "d1")

    # The printed interval is the result's bound of e1 at alpha = 0, t = 0.5 s, and is an interval.
    lower, upper = result.bound("e1", 0.0)[500]
    assert result.t[500] == 0.5
    assert f"e1 at t = 0.5 s lies in [{lower:.3e}, {upper:.3e}] rad ({result.n_simulations} simulations)" in printed
    assert lower < upper

    # alpha = 1 is the nominal run, simulated on its own (the analysis' RK4 schedule), and every alpha = 0
    # interval holds it.
    nominal = uncertainty.Simulator.from_scenario(scenario, substeps=result.substeps).run(scenario.robot)
    at_one = result.bound("e1", 1.0)
    np.testing.assert_array_equal(at_one[:, 0], at_one[:, 1])
    np.testing.assert_allclose(at_one[:, 0], nominal.e[:, 0], rtol=0, atol=1e-15)
    for output in ("e1", "e_sum"):
        widest, nominal_bounds = result.bound(output, 0.0), result.bound(output, 1.0)
        assert np.all(widest[:, 0] <= nominal_bounds[:, 0]) and np.all(nominal_bounds[:, 1] <= widest[:, 1])

    # The one plant's run is printed as simulated, and it is not the model's.
    assert f"one plant: max |e1| = {np.abs(run.e[:, 0]).max():.3e} rad" in printed
    assert run.e.shape == nominal.e.shape == (2001, 2)
    assert np.abs(run.e - nominal.e).max() > 1e-4
    plt.close("all")
