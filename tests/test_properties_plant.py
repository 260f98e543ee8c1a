"""Properties of ``fivebar simulate --plant``: any string either runs or is refused in one line.

A random ``--plant`` string (valid and invalid names, numbers, garbage, repeated names,
values that make an impossible robot) gives exit code 0 with a finite result, or exit
code 2 with one line on stderr naming the entry at fault and no file written; never a
traceback.
"""

import contextlib
import io

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.properties import costly, count_example
from uncertainty.cli import parser as cli
from uncertainty.model.parameters import PARAMETERS

NAMES = st.one_of(st.sampled_from(PARAMETERS), st.sampled_from(["mass", "V1", "l2", "", " v1 ", "m2_1x"]))
VALUES = st.one_of(
    st.floats(min_value=-2.0, max_value=2.0).map(repr),           # small, often impossible (negative) values
    st.floats(min_value=90.0, max_value=110.0).map(repr),         # friction-sized values
    st.sampled_from(["nan", "inf", "-inf", "1e400", "abc", "", "1,5", "0x10", "--1"]),
)
ENTRY = st.one_of(st.tuples(NAMES, VALUES).map(lambda pair: f"{pair[0]}={pair[1]}"),
                  st.text(alphabet="v12=.,- abc", max_size=8))
PLANTS = st.lists(ENTRY, min_size=0, max_size=4).map(",".join)


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("plant") / "short.toml"
    path.write_text("[trajectory]\nduration = 0.05\n")
    return path


@costly(quick_examples=10)
@given(text=PLANTS)
def test_a_plant_string_runs_or_is_refused_in_one_line(text, short_scenario, tmp_path_factory):
    count_example("random --plant strings")
    out = tmp_path_factory.mktemp("run") / "out"
    with contextlib.redirect_stderr(io.StringIO()) as stderr:
        code = cli.main(["simulate", str(short_scenario), "--out", str(out), f"--plant={text}", "--quiet"])
    err = stderr.getvalue()
    if code == 0:
        table = np.loadtxt(out / "simulation.csv", delimiter=",", skiprows=1)
        assert np.all(np.isfinite(table))
        return
    assert code == 2, (text, code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fivebar simulate: error: "), err
    assert "Traceback" not in err
    assert not out.exists()


def test_a_name_given_twice_is_refused(short_scenario, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["simulate", str(short_scenario), "--out", str(out), "--plant", "v1=101,d2=49,v1=102"]) == 2
    assert capsys.readouterr().err == "fivebar simulate: error: plant parameter 'v1' is given twice\n"
    assert not out.exists()
