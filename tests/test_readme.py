"""The README's Python example runs as printed."""

import pathlib
import re

import matplotlib.pyplot as plt

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no Python example"
    namespace = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    printed = capsys.readouterr().out
    assert "e1 at t = 0.5 s lies in [" in printed and "max |e1| = " in printed
    result = namespace["result"]
    lower, upper = result.bound("e1", 0.0)[500]
    assert lower < upper
    assert result.uncertain == ("m2_1", "v1", "d1")
    plt.close("all")
