"""``fivebar analyze``: the fuzzy analysis of a preset or scenario file, with Figs. 6-10.

The analysis and the figures are imported when the command runs, so that
``--help`` and a refused input answer at once.
"""

import argparse

from uncertainty import interrupts
from uncertainty.cli.arguments import add_run_arguments, non_negative_int, select_scenario
from uncertainty.model.settings import POLISH_BUDGET, STEP_METHODS
from uncertainty.report.magnification import DEFAULT_MAGNIFICATION, check_magnification

#: What ``fivebar analyze`` writes into its output directory, as its ``--help`` lists it.
FILES = """writes into DIR:
  envelope.csv              output,alpha,t,lower,upper: every bound of every output, alpha-level and instant
  envelope.nc               the same bounds and the nominal run as a netCDF dataset (xarray)
  meta.json                 wall time, simulations, the scenario's settings, versions, seed, stage times, counts
  arrays.npz                the bounds, the parameter vectors attaining them, the alpha-cut boxes, the reference
  fig6_workspace.png        the reference path in the plane, the robot drawn at t = 0
  fig7_joint_reference.png  the joint references from the inverse kinematics
  fig8_joint_error.png      e1, e2 with their envelopes at every alpha-level (with outputs e1 and e2)
  fig8b_error_sum.png       e_sum = |e1| + |e2| (Eq. 24) with its envelopes (with output e_sum)
  fig9_end_effector.png     the end effector's envelope in the plane and in time (with outputs xp and yp)
  fig9b_torques.png         the joint torques with their envelopes (with outputs tau1 or tau2)
  fig10_contributions.png   each fuzzy parameter's share of the alpha = 0 envelope width over time"""


def add_parser(commands):
    """Register the ``analyze`` sub-command."""
    parser = commands.add_parser(
        "analyze", help="fuzzy dynamic analysis: envelope.csv, envelope.nc, meta.json and Figs. 6-10",
        description="Fuzzy dynamic analysis (alpha-level optimisation): the bounds of every output at every "
                    "alpha-level and instant.", epilog=FILES, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser)
    parser.add_argument("--polish-budget", type=non_negative_int, default=POLISH_BUDGET, metavar="N",
                        help=f"at most this many uncertified bounds polished by IPOPT (default {POLISH_BUDGET})")
    parser.add_argument("--magnification", type=float, default=DEFAULT_MAGNIFICATION,
                        help="how many times Fig. 9's plane view magnifies the deviation from the reference "
                             f"(default {DEFAULT_MAGNIFICATION:g}, fixed so that runs compare by eye)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress line on stderr, even on a terminal")
    parser.set_defaults(run=run)


def controller_line(controller):
    """The control law and its keys (meta.json's ``settings.controller``), as one line of text."""
    keys = ", ".join(f"{key} {value}" for key, value in controller.items() if key != "kind")
    return f"controller: {controller.get('kind', 'computed_torque')} ({keys})"


def summary_table(result):
    """Peak envelope width per output and alpha-level, simulations and wall time, as text."""
    peaks = result.peak_envelope()
    levels = result.alpha_levels
    lines = ["output  " + "".join(f"alpha={a:<10g}" for a in levels)]
    for output in result.outputs:
        lines.append(f"{output:<8}" + "".join(f"{peaks[output][a]:<16.4e}" for a in levels))
    lines.append(f"simulations: {result.n_simulations}   wall time: {result.wall_s:.1f} s   "
                 f"bounds certified/polished/improved: {result.counts['certified']}/{result.counts['polished']}/"
                 f"{result.counts['improved_by_polish']} of {result.counts['bounds']}")
    return "\n".join(lines)


def integration_lines(integration):
    """How the bounds were integrated and their discretisation error per output, as text."""
    schedule = integration["substeps"]
    counts = [count for count, _ in schedule]
    method = STEP_METHODS[integration["method"]]
    lines = [f"integration: {method}, {min(counts)} to {max(counts)} substeps per interval "
             f"(mean {integration['substeps_mean']:.2f}, {integration['mode']}); discretisation error of the bounds "
             f"(one more halving, a fraction of the peak width; tolerance {integration['tolerance']:g}, search "
             f"{integration['search_tolerance']:g}):",
             "  " + "   ".join(f"{name} {value:.1e}" for name, value in integration["error_estimate"].items())]
    if not integration["met"]:
        lines.append(f"  the tolerance is NOT met: {integration['note']}")
    return "\n".join(lines)


def run(args):
    """Run the analysis; the output directory gets the whole result or nothing."""
    from uncertainty.progress import Progress
    from uncertainty.report.output import StagedOutput, write_result

    scenario = select_scenario(args.scenario, args.preset)
    scenario.require_uncertain()
    check_magnification(args.magnification)
    output = StagedOutput(args.out, args.overwrite, inputs=[args.scenario])
    from uncertainty.search.analysis import analyze  # after every refusal: it loads CasADi, SciPy, matplotlib
    interrupts.checkpoint()  # a Ctrl-C while CasADi built its expressions may have been swallowed
    with Progress(False if args.quiet or args.no_progress else None) as progress, output as staging:
        result = analyze(scenario, progress=progress, polish_budget=args.polish_budget)
        with output.writing():
            write_result(result, staging, args.magnification)
    if not args.quiet:
        print("peak envelope width (upper - lower) per output and alpha-level:")
        print(summary_table(result))
        print(result.contribution_table())
        print(controller_line(result.settings["controller"]))
        if result.integration:
            print(integration_lines(result.integration))
        print(f"wrote {args.out}")
    return 0
