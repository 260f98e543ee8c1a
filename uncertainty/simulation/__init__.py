"""The closed loop run: roll-outs of the plant under the controller, their sensitivities and adjoints.

The compiled kernels (``compiled``, the lane-vectorised roll-outs of ``lanes``),
the ``Simulator`` of one scenario's closed loop, forward sensitivities with
respect to the plant's parameters (``sensitivity``) and adjoint gradients of
outputs at chosen instants (``adjoint``).

May import: ``uncertainty.model``, ``generated`` and ``uncertainty.progress``.
"""
