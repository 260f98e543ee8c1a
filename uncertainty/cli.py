"""Command line: ``fivebar simulate`` and ``fivebar analyze``.

``fivebar simulate --preset paper --out DIR`` or ``fivebar simulate SCENARIO.toml --out DIR``
writes ``DIR/simulation.csv`` and Figs. 6-7; ``--plant v1=105,d2=47.5`` sets
plant values while the controller keeps the scenario's nominal model.
"""

import argparse
import json
import pathlib
import sys

from uncertainty import analysis_cli, plots
from uncertainty import scenario as scenario_module
from uncertainty.parameters import parse_assignments, with_values
from uncertainty.workspace import WorkspaceError


def _scenario(args):
    if args.scenario and args.preset:
        raise scenario_module.ScenarioError("give either a scenario file or --preset, not both")
    if args.scenario:
        return scenario_module.load(args.scenario)
    return scenario_module.preset(args.preset or "paper")


def _save(fig, path):
    fig.savefig(path, dpi=130)
    plots.plt.close(fig)


def simulate(args):
    """Run one closed-loop simulation and write its table and figures."""
    scenario = _scenario(args)
    plant = with_values(scenario.robot, parse_assignments(args.plant or ""), "plant parameter")
    simulator = scenario.simulator()
    result = simulator.run(plant)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result.to_csv(out / "simulation.csv")
    _save(plots.workspace(result.xy_reference, scenario.robot, result.qd[0]), out / "fig6_workspace.png")
    _save(plots.joint_reference(result.t, result.qd), out / "fig7_joint_reference.png")
    summary = {"max_abs_e1": float(abs(result.e[:, 0]).max()), "max_abs_e2": float(abs(result.e[:, 1]).max()),
               "plant_overrides": parse_assignments(args.plant or "")}
    (out / "simulation.json").write_text(json.dumps({**summary, "settings": scenario.to_dict()}, indent=2) + "\n")
    print(f"max |e1| = {summary['max_abs_e1']:.4e} rad, max |e2| = {summary['max_abs_e2']:.4e} rad; wrote {out}")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(prog="fivebar", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser("simulate", help="one closed-loop run")
    sim.add_argument("scenario", nargs="?", help="scenario TOML file")
    sim.add_argument("--preset", choices=scenario_module.PRESETS)
    sim.add_argument("--out", required=True, help="output directory")
    sim.add_argument("--plant", help="plant values by name, e.g. v1=105,d2=47.5")
    sim.set_defaults(run=simulate)
    analysis_cli.add_parser(commands)
    return parser


def main(argv=None):
    """Entry point of the ``fivebar`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (scenario_module.ScenarioError, WorkspaceError, KeyError, ValueError, TypeError) as error:
        message = error.args[0] if isinstance(error, KeyError) and error.args else error
        print(f"fivebar {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
