"""The result of an analysis and what shows it: FuzzyResult, its files (CSV, JSON, npz, netCDF) and figures.

May import: ``uncertainty.model``, ``generated`` and ``uncertainty.progress``; it does not
run simulations or searches.
"""
