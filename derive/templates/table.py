"""Table I of the five-bar and the names of the generated functions' vectors, without CasADi.

``generated.fivebar`` re-exports every name; this module lets the toolkit read
parameter names, paper values and units without loading CasADi.
"""

from types import MappingProxyType

TABLE_I = None  # filled in by derive.codegen

PARAMETERS = tuple(row[0] for row in TABLE_I)
PAPER = MappingProxyType({row[0]: row[1] for row in TABLE_I})
UNITS = MappingProxyType({row[0]: row[2] for row in TABLE_I})
DESCRIPTIONS = MappingProxyType({row[0]: row[3] for row in TABLE_I})
N_PARAMETERS = len(PARAMETERS)
STATE = ("qa1", "qa2", "dqa1", "dqa2", "ie1", "ie2")
REFERENCE = ("qd1", "qd2", "dqd1", "dqd2", "ddqd1", "ddqd2")
SETTINGS = ("k_p", "k_d", "k_i", "feedforward", "coulomb_smoothing")
OUTPUTS = ("e1", "e2", "xp", "yp", "tau1", "tau2")
