"""What is analysed: the robot's parameters, fuzzy numbers, trajectories, settings and scenarios.

Plain descriptions and their checks: parameter vectors by name, fuzzy numbers
and alpha-cuts, trajectory kinds and the workspace they must keep, a plant's
physical admissibility, and the scenario (preset, TOML file or dictionary)
validated key by key.  Nothing here runs the closed loop.

May import: ``generated`` and ``uncertainty.progress``; no other layer of ``uncertainty``.
"""
