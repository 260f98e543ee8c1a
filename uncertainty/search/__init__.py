"""The alpha-level optimisation (Eq. 22): the bounds of every output at every level and instant.

The stages in the order ``analysis`` runs them: seeds and segment search
along the box's edges (``seeds``, ``lines``, ``edge_ranking``), the zero-error
search (``zero_error``) and refinement (``refine``, ``refine_steps``), Differential Evolution (``de``),
first-order certification (``certify``), face grids (``faces``) and the IPOPT
polish (``polish``), all updating one ``envelope.Envelope``; ``analysis.analyze``
returns a ``uncertainty.report.result.FuzzyResult``.

May import: ``uncertainty.report``, ``uncertainty.simulation``, ``uncertainty.model``,
``generated`` and ``uncertainty.progress``.
"""
