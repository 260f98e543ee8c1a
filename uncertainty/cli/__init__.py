"""The command line ``fivebar``: ``simulate``, ``analyze``, ``study`` and ``design``.

``main`` is the console script's entry point.  It imports the commands itself,
so that a Ctrl-C at any moment, while the modules load too, is one line on
stderr and exit code 130 (``uncertainty.interrupts`` finds the ones a library
swallows); each command imports its numeric machinery only when
it runs, so that ``--version``, ``--help`` and a refused input answer at once.

May import every other layer of ``uncertainty``; nothing imports it.
"""

import sys

#: Exit code of a run stopped by Ctrl-C (128 + SIGINT).
INTERRUPTED = 130


def main(argv=None):
    """Entry point of the ``fivebar`` console script; returns the exit code.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
    """
    from uncertainty import interrupts

    try:
        interrupts.install()
        from uncertainty.cli import parser

        interrupts.checkpoint()  # a Ctrl-C while the modules loaded was held until they had
        code = parser.main(argv)
        if code != INTERRUPTED:
            interrupts.checkpoint()  # one held while a module loaded after the command's last checkpoint
        return code
    except KeyboardInterrupt:
        print("fivebar: interrupted", file=sys.stderr)
        return INTERRUPTED
