"""Each fuzzy parameter's share of the envelope width (``uncertainty.search.contributions``).

* an analytic identity: for a response linear in the parameters the
  contributions are |g_i| (b_i - a_i) and sum to the width exactly;
* a scenario where one parameter alone is fuzzy: its share is 1 wherever the
  width is positive, 0 where it is 0;
* the paper preset: at 10 instants the four friction shares of e1 and of e2
  rank as the widths of one-parameter-at-a-time envelopes do, computed here
  independently of the analysis (257 points across each parameter's
  alpha = 0 cut, the others nominal).  The instants are spread evenly over the
  stretches where the width is at least a tenth of its peak and that are not
  within 0.25 s after a joint-velocity reversal: after a reversal the bounds
  sit at switching surfaces, where the first-order shares describe one side of
  the surface (see the module's docstring).  Two parameters whose
  one-at-a-time widths differ by less than `TIE` of the larger are not
  required in any order: the shares are taken at the bounds' arguments (the
  corners), the one-at-a-time widths at the nominal values of the others, and
  the two differ by the interactions of the parameters.
"""

import dataclasses

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import uncertainty  # noqa: E402
from uncertainty.model.parameters import INDEX  # noqa: E402
from uncertainty.model.scenario import preset  # noqa: E402
from uncertainty.model.scenario_file import from_dict
from uncertainty.report.contribution_table import ranking_table, shares
from uncertainty.report.result import FuzzyResult  # noqa: E402
from uncertainty.search.contributions import first_order_contributions  # noqa: E402
from uncertainty.search.envelope import output_values  # noqa: E402
from uncertainty.simulation.simulate import Simulator

#: Seconds after a joint-velocity reversal that the ranking test leaves out.
AFTER_REVERSAL_S = 0.25
#: One-at-a-time widths closer than this fraction of the larger count as a tie in the ranking test.
TIE = 0.25


def test_a_linear_response_is_decomposed_exactly():
    rng = np.random.default_rng(5)
    n_vars, n_t = 5, 7
    boxes = np.array([[[1.0 - w, 1.0 + w] for w in rng.uniform(0.01, 0.2, n_vars)],
                      [[1.0, 1.0]] * n_vars])
    slopes = rng.normal(size=(n_t, n_vars))
    slopes[0] = 0.0  # an instant with zero width
    bounds = np.zeros((1, 2, n_t, 2))
    arguments = np.zeros((1, 2, n_t, 2, n_vars))
    gradients = np.broadcast_to(slopes[None, None, :, None, :], arguments.shape).copy()
    for a, box in enumerate(boxes):
        for side, sign in ((0, -1.0), (1, 1.0)):
            arguments[0, a, :, side] = np.where(sign * slopes > 0, box[:, 1], box[:, 0])
            bounds[0, a, :, side] = np.einsum("kv,kv->k", slopes, arguments[0, a, :, side])
    contributions = first_order_contributions(bounds, arguments, gradients, boxes, ("e1",))
    width = bounds[0, :, :, 1] - bounds[0, :, :, 0]
    np.testing.assert_allclose(contributions[0, 0], np.abs(slopes) * (boxes[0, :, 1] - boxes[0, :, 0]), rtol=1e-12)
    np.testing.assert_allclose(contributions[0].sum(axis=-1), width, rtol=1e-12, atol=1e-15)
    assert np.all(contributions[0, 1] == 0)  # a crisp level has nothing to share
    share = shares(contributions)
    np.testing.assert_allclose(share[0, 0, 1:].sum(axis=-1), 1.0, rtol=1e-12)
    assert np.all(share[0, 0, 0] == 0) and np.all(share[0, 1] == 0)


def test_coordinates_inside_their_interval_and_kinks_take_no_share():
    boxes = np.array([[[0.0, 1.0], [0.0, 1.0]]])
    # The maximum at x = (0.4, 1): x0 inside its interval (as next to a switching surface).
    arguments = np.zeros((2, 1, 1, 2, 2))
    arguments[:, 0, 0, 1] = [0.4, 1.0]
    arguments[:, 0, 0, 0] = [0.0, 0.0]
    gradients = np.zeros_like(arguments)
    gradients[:, 0, 0, 1] = [50.0, 1.0]  # steep towards the surface
    gradients[:, 0, 0, 0] = [3.0, 1.0]
    bounds = np.array([[[[0.0, 2.0]]], [[[0.0, 2.0]]]])  # the lower bounds are 0: e_sum's is at a kink
    c = first_order_contributions(bounds, arguments, gradients, boxes, ("e1", "e_sum"))
    np.testing.assert_allclose(c[0, 0, 0], [0.5 * 3.0, 0.5 * (1.0 + 1.0)])  # e1: x0 counts at its lower end only
    np.testing.assert_allclose(c[1, 0, 0], [0.0, 0.5 * 1.0])  # e_sum: its minimum at the kink takes none


@pytest.fixture(scope="module")
def single():
    scenario = from_dict({"preset": "paper", "trajectory": {"duration": 0.6},
                          "fuzzy": {"dispersion": {"v1": 0, "v2": 0, "d1": 0, "d2": 5}},
                          "analysis": {"generations": 5}})
    return uncertainty.analyze(scenario, progress=False, polish_budget=2)


def test_one_fuzzy_parameter_takes_the_whole_width(single, tmp_path):
    assert single.uncertain == ("d2",)
    for output in single.outputs:
        for alpha_level in single.alpha_levels:
            share = single.contributions(output, alpha_level)
            width = single.bound(output, alpha_level) @ np.array([-1.0, 1.0])
            assert share.shape == (len(single.t), 1)
            np.testing.assert_array_equal(share[width > 0, 0], 1.0)
            np.testing.assert_array_equal(share[width == 0, 0], 0.0)
    assert np.any(single.bound("e2", 0.0) @ np.array([-1.0, 1.0]) > 0)
    single.save(tmp_path)
    np.testing.assert_array_equal(FuzzyResult.load(tmp_path).contributions("e1", 0.0), single.contributions("e1", 0.0))


def test_contributions_name_unknown_outputs_and_levels(single):
    with pytest.raises(KeyError, match="xq"):
        single.contributions("xq", 0.0)
    with pytest.raises(KeyError, match="0.3"):
        single.contributions("e1", 0.3)


def test_the_figure_stacks_the_shares_per_output(single):
    figure = single.plot_contributions()
    assert len(figure.axes) == len(single.outputs)
    assert [text.get_text() for text in figure.axes[0].get_legend().get_texts()] == ["d2"]
    plt.close(figure)
    fig, axes = plt.subplots(len(single.outputs), 1)
    assert single.plot_contributions(alpha_level=0.5, axes=axes) is fig
    plt.close(fig)


def test_the_table_ranks_by_the_largest_share():
    t = np.arange(3) * 0.1
    share_array = np.zeros((1, 1, 3, 3))
    share_array[0, 0] = [[0.2, 0.3, 0.5], [0.6, 0.1, 0.3], [0.1, 0.1, 0.8]]
    bounds = np.zeros((1, 1, 3, 2))
    bounds[0, 0, :, 1] = [0.05, 1.0, 1.0]  # the first instant's width is below a tenth of the peak
    text = ranking_table(t, share_array, bounds, ("e1",), (0.0,), ("a", "b", "c"))
    rows = text.splitlines()[2:]
    assert [row.split()[0] for row in rows] == ["c", "a", "b"]
    assert rows[0].split()[1] == "0.800" and rows[2].split()[1] == "0.100"


@pytest.fixture(scope="module")
def paper():
    base = preset("paper")
    scenario = dataclasses.replace(base, analysis=dataclasses.replace(base.analysis, generations=10))
    return scenario, uncertainty.analyze(scenario, progress=False, polish_budget=3)


def _one_at_a_time_widths(scenario, result, points=257):
    """(n_outputs, n_instants, n_uncertain): the envelope width at alpha = 0 with one parameter fuzzy at a time."""
    simulator = Simulator.from_scenario(scenario)
    box = result.boxes[result.alpha_levels.index(0.0)]
    widths = np.empty((len(result.outputs), len(result.t), len(result.uncertain)))
    for j, name in enumerate(result.uncertain):
        plants = np.tile(scenario.robot, (points, 1))
        plants[:, INDEX[name]] = np.linspace(box[j, 0], box[j, 1], points)
        values = output_values(simulator.outputs(plants)[1], result.outputs)
        widths[:, :, j] = values.max(axis=0) - values.min(axis=0)
    return widths


def _smooth_instants(scenario, width, count=10):
    """``count`` instants evenly spread where the width is >= 0.1 of its peak, not just after a reversal."""
    simulator = Simulator.from_scenario(scenario)
    dqd = simulator.reference_outputs[2:4]
    allowed = width >= 0.1 * width.max()
    after = round(AFTER_REVERSAL_S / scenario.simulation.dt)
    for row in dqd:
        for k in np.flatnonzero(np.sign(row[1:]) * np.sign(row[:-1]) < 0) + 1:
            allowed[k:k + after] = False
    candidates = np.flatnonzero(allowed)
    return candidates[np.linspace(0, len(candidates) - 1, count).round().astype(int)]


@pytest.mark.parametrize("output", ["e1", "e2"])
def test_friction_shares_rank_like_one_at_a_time_widths(paper, output):
    scenario, result = paper
    widths = _one_at_a_time_widths(scenario, result)[result.outputs.index(output)]
    share = result.contributions(output, 0.0)
    instants = _smooth_instants(scenario, result.bound(output, 0.0) @ np.array([-1.0, 1.0]))
    assert len(set(instants.tolist())) == 10
    full_agreement = 0
    for k in instants:
        full_agreement += list(np.argsort(-share[k])) == list(np.argsort(-widths[k]))
        for p in range(len(result.uncertain)):
            for q in range(len(result.uncertain)):
                if widths[k, p] > widths[k, q] / (1.0 - TIE):
                    assert share[k, p] > share[k, q], (
                        f"{output} at t = {result.t[k]:.3f} s: shares {np.round(share[k], 3)} of "
                        f"{result.uncertain}, one-at-a-time widths {np.round(widths[k] / widths[k].sum(), 3)}")
    print(f"\n{output}: the whole ranking agrees at {full_agreement} of {len(instants)} instants")
