"""Command line ``fivebar``: ``simulate`` (one closed-loop run), ``analyze`` (the fuzzy analysis), ``study``.

``fivebar simulate --preset paper --out DIR`` or ``fivebar simulate SCENARIO.toml --out DIR``
writes ``DIR/simulation.csv``, ``DIR/simulation.json`` and Figs. 6-8; ``--plant v1=105,d2=47.5``
sets plant values while the controller keeps the scenario's nominal model.  ``fivebar study
STUDY.toml --out DIR`` runs many analyses (``uncertainty.cli.study``), ``fivebar design DESIGN.toml
--out DIR`` searches for the design whose worst case is best (``uncertainty.cli.design``).

A bad input (scenario, plant values, output directory) is one line on stderr and exit
code 2, and nothing is written; Ctrl-C is one line and exit code 130.  Any other
exception is a bug and shows its traceback.
"""

import argparse
import json
import sys

from uncertainty import interrupts
from uncertainty.cli import analyze as analysis_cli
from uncertainty.cli import design as design_cli
from uncertainty.cli import study as study_cli
from uncertainty.cli.arguments import add_run_arguments, select_scenario
from uncertainty.model.parameters import parse_assignments, with_values
from uncertainty.report.output import OutputError
from uncertainty.report.versions import versions

DESCRIPTION = """Fuzzy dynamic analysis of a five-bar (2-DOF planar parallel) robot: one
closed-loop simulation, or the bounds of the tracking error and of the end-effector
position under uncertain parameters given as fuzzy numbers."""
EPILOG = """examples:
  fivebar analyze --preset paper --out results/paper
  fivebar analyze my_robot.toml --out results/mine --overwrite
  fivebar simulate --preset paper --out run --plant v1=105,d2=47.5
  fivebar study examples/study_omega_friction.toml --out results/study_omega_friction
  fivebar design examples/design_pick_and_place.toml --out results/design_pick_and_place

An output directory is written whole or not at all: a failed or interrupted run
leaves it as it was (a study's keeps every case finished, each written whole).
Exit codes: 0 done, 1 a case of a study (an evaluation of a design) failed, 2 bad input, 130 interrupted (Ctrl-C)."""


def simulate(args):
    """Run one closed-loop simulation and write its table, summary and figures."""
    from uncertainty.report.output import StagedOutput

    scenario = select_scenario(args.scenario, args.preset)
    overrides = parse_assignments(args.plant or "")
    plant = with_values(scenario.robot, overrides, "plant parameter")
    output = StagedOutput(args.out, args.overwrite, inputs=[args.scenario])
    from uncertainty.simulation.simulate import Simulator  # after every refusal: it loads CasADi
    interrupts.checkpoint()  # a Ctrl-C while CasADi built its expressions may have been swallowed
    with output as staging:
        result = Simulator.from_scenario(scenario).run(plant)
        summary = {"max_abs_e1": float(abs(result.e[:, 0]).max()), "max_abs_e2": float(abs(result.e[:, 1]).max()),
                   "plant_overrides": overrides, "integration": result.integration.to_dict()}
        with output.writing():
            write_simulation(result, summary, scenario, staging)
    if not args.quiet:
        print(f"max |e1| = {summary['max_abs_e1']:.4e} rad, max |e2| = {summary['max_abs_e2']:.4e} rad; "
              f"wrote {args.out}")
        print(analysis_cli.controller_line(scenario.controller.describe()))
        print(result.integration.summary())
    return 0


def write_simulation(result, summary, scenario, directory):
    """The files of ``fivebar simulate``: simulation.csv, simulation.json, Figs. 6-8 (e1, e2 over time)."""
    from uncertainty.report import plots
    from uncertainty.report.output import save_figure
    from uncertainty.report.result import motion_end

    result.to_csv(directory / "simulation.csv")
    path = scenario.trajectory.describe()
    via = path.get("kind") == "via_points"
    save_figure(plots.workspace(result.xy_reference, scenario.robot, result.qd[0], kind=path.get("kind"),
                                via_points=path.get("points") if via else None,
                                via_times=path.get("times") if via else None), directory / "fig6_workspace.png")
    save_figure(plots.joint_reference(result.t, result.qd), directory / "fig7_joint_reference.png")
    save_figure(plots.run_joint_error(result.t, result.e, motion_end=motion_end(path)),
                directory / "fig8_joint_error.png")
    (directory / "simulation.json").write_text(json.dumps({**summary, "settings": scenario.to_dict()}, indent=2)
                                               + "\n")


def version_text():
    """``fivebar X (casadi Y, sympy Z)``: this package and the versions the generated code depends on."""
    found = versions()
    return (f"fivebar {found['fivebar-fuzzy'] or 'unknown'} (casadi {found['casadi'] or 'not installed'}, "
            f"sympy {found['sympy'] or 'not installed'})")


class _VersionAction(argparse.Action):
    """``--version``: the versions are looked up only when asked for (the lookup costs a tenth of a second)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def build_parser():
    """The ``fivebar`` argument parser with its sub-commands."""
    parser = argparse.ArgumentParser(prog="fivebar", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_VersionAction,
                        help="print the version of fivebar, casadi and sympy and exit")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                     help="what to run (fivebar COMMAND --help tells more)")
    sim = commands.add_parser("simulate", help="one closed-loop run: simulation.csv and Figs. 6-8",
                              description="One closed-loop run of the scenario's robot under computed torque "
                                          "+ PID; writes simulation.csv, simulation.json, Figs. 6-7 (the "
                                          "reference) and fig8_joint_error.png (e1, e2 over time).")
    add_run_arguments(sim)
    sim.add_argument("--plant", metavar="NAME=VALUE,...",
                     help="plant values by name, e.g. v1=105,d2=47.5 (the controller keeps the scenario's "
                          "nominal model)")
    sim.set_defaults(run=simulate)
    analysis_cli.add_parser(commands)
    study_cli.add_parser(commands)
    design_cli.add_parser(commands)
    return parser


def _one_line(error):
    """An exception's message on one line (a ``KeyError`` without its quotes)."""
    message = error.args[0] if isinstance(error, KeyError) and error.args else error
    return "; ".join(line.strip() for line in str(message).splitlines() if line.strip())


def main(argv=None):
    """Entry point of the ``fivebar`` console script; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print(f"fivebar {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as error:
        if interrupts.received():  # the interrupt came out of compiled code as another error (CasADi: SystemError)
            print(f"fivebar {args.command}: interrupted", file=sys.stderr)
            return 130
        if not isinstance(error, (OutputError, ValueError, TypeError, KeyError)):
            raise
        # ScenarioError, WorkspaceError and TrajectoryError are ValueErrors.
        print(f"fivebar {args.command}: error: {_one_line(error)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
