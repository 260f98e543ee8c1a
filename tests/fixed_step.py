"""Scenarios at a fixed RK4 scheme, for tests of what only a fixed scheme guarantees.

The default ``[integration] substeps = "auto"`` chooses each run's or batch's
schedule from its own measured error; a test of RK4's order in dt, of batches
and single runs giving the same bits, of the exact Coulomb sign or of agreement
with a reference integrated at one step of dt takes one fixed step per interval.
"""

import dataclasses


def one_substep(scenario, substeps=1):
    """The scenario with ``[integration] substeps`` fixed (default one RK4 step per output interval)."""
    return dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, substeps=substeps))
