"""``fivebar analyze``: the fuzzy analysis of a preset or scenario file, with Figs. 6-9."""

from uncertainty.cli.arguments import add_run_arguments, non_negative_int, select_scenario
from uncertainty.progress import Progress
from uncertainty.report import plots
from uncertainty.report.output import StagedOutput, write_result
from uncertainty.search.analysis import analyze


def add_parser(commands):
    """Register the ``analyze`` sub-command."""
    parser = commands.add_parser(
        "analyze", help="fuzzy dynamic analysis: envelope.csv, meta.json and Figs. 6-9",
        description="Fuzzy dynamic analysis (alpha-level optimisation): the bounds of every output at every "
                    "alpha-level and instant; writes envelope.csv, meta.json, arrays.npz and Figs. 6-9.")
    add_run_arguments(parser)
    parser.add_argument("--polish-budget", type=non_negative_int, default=20, metavar="N",
                        help="at most this many uncertified bounds polished by IPOPT (default 20)")
    parser.add_argument("--magnification", type=float, default=plots.DEFAULT_MAGNIFICATION,
                        help="how many times Fig. 9's plane view magnifies the deviation from the reference "
                             f"(default {plots.DEFAULT_MAGNIFICATION:g}, fixed so that runs compare by eye)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress line on stderr, even on a terminal")
    parser.set_defaults(run=run)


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


def run(args):
    """Run the analysis; the output directory gets the whole result or nothing."""
    scenario = select_scenario(args.scenario, args.preset)
    scenario.require_uncertain()
    plots.check_magnification(args.magnification)
    output = StagedOutput(args.out, args.overwrite, inputs=[args.scenario])
    with Progress(False if args.quiet or args.no_progress else None) as progress, output as staging:
        result = analyze(scenario, progress=progress, polish_budget=args.polish_budget)
        with output.writing():
            write_result(result, staging, args.magnification)
    if not args.quiet:
        print("peak envelope width (upper - lower) per output and alpha-level:")
        print(summary_table(result))
        print(result.contribution_table())
        print(f"wrote {args.out}")
    return 0
