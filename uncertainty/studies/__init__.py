"""Studies of many analyses: the study file, its cases (cached by content), their runs on processes or Dask.

May import: ``uncertainty.search``, ``uncertainty.report``, ``uncertainty.simulation``,
``uncertainty.model``, ``generated`` and ``uncertainty.progress``.
"""
