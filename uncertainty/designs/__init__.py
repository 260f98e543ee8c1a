"""Robust design: the variables (gains, kinds, dimensions) whose worst case over the fuzzy box is best.

``description`` reads a design file (its ``variables``, ``criteria`` and
``optimiser``), ``evaluations`` evaluates a design by an exact fuzzy analysis
kept by content, ``run`` drives the optimiser batch by batch, and ``outputs``
writes ``design.nc``, ``best.toml``, the figure and the chosen designs' full
analyses.  Above ``studies``, whose case store, executors and study of the
chosen designs it uses.
"""
