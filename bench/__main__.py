"""``python -m bench [MODULE ...]``: run the benchmark modules and print one table each."""

import importlib
import sys

from bench import machine_header

#: Benchmark modules, each with ``run() -> bench.Table``; add new ones here.
MODULES = ("bench.simulation", "bench.fuzzy_methods", "bench.ablations", "bench.many_parameters", "bench.tasks",
           "bench.studies", "bench.compile", "bench.cli", "bench.integration", "bench.controllers",
           "bench.design", "bench.every_bound")


def main(argv=None):
    """Print the machine header, then the table of every benchmark module.

    Parameters
    ----------
    argv : list of str, optional
        Short names of the modules to run (e.g. ``["simulation"]``); default: all of `MODULES`.

    Returns
    -------
    int
        The exit status (0).
    """
    names = list(sys.argv[1:] if argv is None else argv) or [name.rpartition(".")[2] for name in MODULES]
    known = {name.rpartition(".")[2]: name for name in MODULES}
    unknown = [name for name in names if name not in known]
    if unknown:
        raise SystemExit(f"unknown benchmark {', '.join(unknown)}; known: {', '.join(known)}")
    print(machine_header(), flush=True)
    for name in names:
        tables = importlib.import_module(known[name]).run()
        for table in tables if isinstance(tables, (list, tuple)) else [tables]:
            print()
            print(table.render(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
