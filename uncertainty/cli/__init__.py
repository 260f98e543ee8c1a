"""The command line ``fivebar``: ``simulate``, ``analyze`` and ``study``.

May import every other layer of ``uncertainty``; nothing imports it.
"""

from uncertainty.cli.parser import main

__all__ = ["main"]
