"""``fivebar analyze``: the fuzzy analysis of a preset or scenario file, with Figs. 6-9."""

import pathlib
import shutil
import tempfile

from uncertainty import plots
from uncertainty.analysis import analyze


def add_parser(commands):
    """Register the ``analyze`` sub-command."""
    parser = commands.add_parser("analyze", help="fuzzy dynamic analysis (alpha-level optimisation)")
    parser.add_argument("scenario", nargs="?", help="scenario TOML file")
    parser.add_argument("--preset", choices=("paper",))
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--polish-budget", type=int, default=20,
                        help="at most this many uncertified bounds polished by IPOPT (default 20)")
    parser.add_argument("--magnification", type=float, default=plots.DEFAULT_MAGNIFICATION,
                        help="how many times Fig. 9's plane view magnifies the deviation from the reference "
                             f"(default {plots.DEFAULT_MAGNIFICATION:g}, fixed so that runs compare by eye)")
    parser.add_argument("--no-progress", action="store_true", help="no progress line even on a terminal")
    parser.set_defaults(run=run)


def _save(fig, path):
    fig.savefig(path, dpi=130)
    plots.plt.close(fig)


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
    """Run the analysis; write the contract files only when it succeeded."""
    from uncertainty.cli import _scenario

    scenario = _scenario(args)
    if args.polish_budget < 0:
        raise ValueError(f"--polish-budget must be >= 0, got {args.polish_budget}")
    plots.check_magnification(args.magnification)
    result = analyze(scenario, progress=False if args.no_progress else None, polish_budget=args.polish_budget)
    out = pathlib.Path(args.out)
    # Write into a temporary directory first, so a failure leaves no partial result.
    staging = pathlib.Path(tempfile.mkdtemp(prefix=".analyze-", dir=out.parent if out.parent.exists() else None))
    try:
        result.save(staging)
        _save(result.plot_workspace(), staging / "fig6_workspace.png")
        _save(result.plot_joint_reference(), staging / "fig7_joint_reference.png")
        if {"e1", "e2"} <= set(result.outputs):
            _save(result.plot_joint_error(), staging / "fig8_joint_error.png")
        if "e_sum" in result.outputs:
            _save(result.plot_error_sum(), staging / "fig8b_error_sum.png")
        if {"xp", "yp"} <= set(result.outputs):
            _save(result.plot_end_effector(magnification=args.magnification), staging / "fig9_end_effector.png")
        out.mkdir(parents=True, exist_ok=True)
        for path in staging.iterdir():
            shutil.move(str(path), out / path.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print("peak envelope width (upper - lower) per output and alpha-level:")
    print(summary_table(result))
    print(f"wrote {out}")
    return 0
