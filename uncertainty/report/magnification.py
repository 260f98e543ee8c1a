"""How many times Fig. 9's plane view magnifies the end effector's deviation from the reference path."""

import math
from numbers import Real

#: Fixed unless one is given, so that the figures of two runs compare by eye (1 mm drawn as 1 cm).
DEFAULT_MAGNIFICATION = 10.0


def check_magnification(magnification):
    """The magnification as a float; ``ValueError`` naming it unless positive and finite.

    Parameters
    ----------
    magnification : float

    Returns
    -------
    float
    """
    if isinstance(magnification, bool) or not isinstance(magnification, Real):
        raise ValueError(f"magnification: expected a number, got {magnification!r}")
    value = float(magnification)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"magnification: must be a positive finite number, got {magnification!r}")
    return value
