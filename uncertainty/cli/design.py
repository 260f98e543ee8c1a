"""``fivebar design``: the variables whose worst case over the fuzzy box is best, each design an exact analysis.

``fivebar design DESIGN.toml --out DIR`` checks the design file and the
directory, then runs the optimiser's batches of designs on ``--workers N``
local processes (``--dask-local N``, ``--scheduler ADDRESS``), keeping every
evaluation in ``DIR/evaluations/<id>/``; rerunning the command computes only
the missing ones.  It writes ``DIR/design.nc``, ``DIR/best.toml``,
``DIR/pareto.png`` (several objectives) or ``DIR/convergence.png`` (one) and
the chosen designs' full analyses in ``DIR/best/``, and prints the front as a
table with the improvement over the base design.
"""

import math
import sys
import time

from uncertainty import interrupts
from uncertainty.cli import study as study_cli


def add_parser(commands):
    """Register the ``design`` sub-command."""
    parser = commands.add_parser(
        "design", help="robust design: the variables whose worst case is best, resumable: design.nc",
        description="Search the variables of a design file (dotted scenario keys with bounds or choices) for "
                    "the least objectives (statistics of the bounds of an output at an alpha-level) within its "
                    "constraints, every design an exact fuzzy analysis of the base's fuzzy box kept in "
                    "DIR/evaluations/<id>/ (a rerun computes only the missing ones); writes DIR/design.nc (every "
                    "evaluated design), DIR/best.toml (the chosen design as a scenario), DIR/pareto.png or "
                    "DIR/convergence.png, and DIR/best/ (the chosen designs' full analyses).")
    parser.add_argument("design_file", metavar="DESIGN.toml", help="the design file (see docs/design.md)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="the design's directory: new, empty, or that of an earlier run of a design (whose "
                             "evaluations are used, not computed again)")
    study_cli.add_executor_arguments(parser, "evaluations")
    parser.add_argument("--no-full-analyses", action="store_true",
                        help="do not analyse the chosen designs at the base's alpha-levels and outputs in DIR/best/")
    parser.add_argument("--no-case-figures", action="store_true",
                        help="write DIR/best/'s case directories without Figs. 6-9")
    parser.add_argument("--quiet", action="store_true",
                        help="print nothing on stdout and no progress (errors still go to stderr)")
    parser.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    parser.set_defaults(run=run)


def _number(value):
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.6g}"


def _value(value):
    from uncertainty.studies.description import format_value

    if isinstance(value, str):
        return value
    return f"{value:.6g}" if isinstance(value, float) else format_value(value)


def front_table(outcome):
    """The front (or the best design) as text lines: variables, objectives, constraints; the base last."""
    design = outcome.design
    names = [item.name for item in design.criteria]
    best_id = None if outcome.best is None else outcome.rows[outcome.best].case_id
    header = ["design", *design.keys, *names]
    front = list({outcome.rows[row].case_id: row for row in reversed(range(len(outcome.rows)))
                  if outcome.ranks[row] == 0 and row != 0}.values())  # each design once, its first row
    front.sort(key=lambda row: outcome.rows[row].criteria[design.objectives[0].name])
    table = []
    for row in front + [0]:
        mark = "base" if row == 0 else f"{row}{' *' if outcome.rows[row].case_id == best_id else ''}"
        values = outcome.values(row)
        table.append([mark, *(_value(values[key]) if key in values else "?" for key in design.keys),
                      *(_number(outcome.rows[row].criteria[name]) for name in names)])
    widths = [max(len(str(line[i])) for line in [header] + table) for i in range(len(header))]
    return ["  ".join(str(cell).rjust(width) for cell, width in zip(line, widths)) for line in [header] + table]


def improvement_lines(outcome):
    """How the chosen design's objectives compare with the base design's."""
    if outcome.best is None:
        return ["no design is feasible: every evaluated design is out of reach, refused or beyond a constraint"]
    lines = []
    for criterion in outcome.design.objectives:
        best, base = outcome.rows[outcome.best].criteria[criterion.name], outcome.base.criteria[criterion.name]
        change = (f"{100.0 * (best - base) / abs(base):+.1f} %" if outcome.base.valid and base != 0
                  else "base design infeasible" if not outcome.base.valid else "")
        lines.append(f"{criterion.name}: {_number(best)} against the base's {_number(base)} ({change})")
    return lines


def run(args):
    """Check the design and the directory, run the missing evaluations, write the design's files."""
    from uncertainty.designs import description as descriptions
    from uncertainty.studies.cases import CaseStore

    start = time.perf_counter()
    design = descriptions.load(args.design_file)
    from uncertainty.designs.run import DESIGN_ENTRIES, DesignFailed
    from uncertainty.designs.run import design as run_design

    CaseStore(args.out, entries=DESIGN_ENTRIES, folder="evaluations", kind="design")  # checked, nothing written
    interrupts.checkpoint()
    with study_cli.executor_of(args) as (executor, threads):
        try:
            outcome = run_design(design, executor, directory=args.out, polish_budget=args.polish_budget,
                                 threads_per_case=threads, progress=False if args.quiet or args.no_progress else None,
                                 full_analyses=not args.no_full_analyses, case_figures=not args.no_case_figures)
        except DesignFailed as error:
            print(f"fivebar design: error: {error}", file=sys.stderr)
            return 1
    if not args.quiet:
        counts = outcome.counts
        print(f"{len(outcome.rows) - 1} evaluations ({design.optimiser.algorithm}, seed {design.optimiser.seed}): "
              f"{counts['computed']} analysed, {counts['reused']} found done, {counts['repeat']} repeats, "
              f"{counts['refused']} refused; {time.perf_counter() - start:.1f} s")
        title = "Pareto front" if len(design.objectives) > 1 else "best design"
        print(f"{title} (* the chosen design; the base last):")
        for line in front_table(outcome):
            print("  " + line)
        for line in improvement_lines(outcome):
            print(line)
        figure = "pareto.png" if len(design.objectives) > 1 else "convergence.png"
        written = [f"{args.out}/{name}" for name in ("design.nc", figure)]
        if outcome.best is not None:
            written.append(f"{args.out}/best.toml")
            if not args.no_full_analyses:
                written.append(f"{args.out}/best/")
        print(f"wrote {', '.join(written)}")
    return 0
