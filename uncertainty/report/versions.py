"""The versions of the packages the numbers depend on (for meta.json and ``fivebar --version``)."""

import platform
from importlib import metadata


def versions():
    """Versions of the packages the numbers depend on."""
    out = {"python": platform.python_version()}
    for package in ("fivebar-fuzzy", "casadi", "sympy", "numpy", "scipy"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = None
    return out
