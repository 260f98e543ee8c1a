"""Shared fixtures: the paper's parameter vector and random admissible states."""

import numpy as np
import pytest

from tests import properties
from uncertainty.model.parameters import INDEX, paper_vector


@pytest.fixture(scope="session")
def paper():
    return paper_vector()


@pytest.fixture(scope="session")
def frictionless(paper):
    p = paper.copy()
    for name in ("v1", "v2", "d1", "d2"):
        p[INDEX[name]] = 0.0
    return p


def elbow_circle_intersection(b1, b2, l21, l22):
    """P below B1 -> B2 at distances l21, l22 from B1, B2 (written independently of derive/)."""
    d = b2 - b1
    dist = np.hypot(*d)
    along = (l21 ** 2 - l22 ** 2 + dist ** 2) / (2 * dist)
    height = np.sqrt(l21 ** 2 - along ** 2)
    unit = d / dist
    return b1 + along * unit + height * np.array([unit[1], -unit[0]])


def random_configurations(p, n, rng, margin=0.3):
    """Random points P near the preset circle, their joint angles by independent geometry.

    Returns a list of (qa, qp, xy) with every singularity measure above ``margin``.
    """
    l11, l12, l21, l22 = p[INDEX["l1_1"]], p[INDEX["l1_2"]], p[INDEX["l2_1"]], p[INDEX["l2_2"]]
    a1, a2 = np.array([p[INDEX["xa_1"]], 0.0]), np.array([p[INDEX["xa_2"]], 0.0])
    out = []
    while len(out) < n:
        xy = np.array([0.0, 0.1]) + rng.uniform(-0.09, 0.09, 2)
        angles = []
        for a, l1, l2, sigma in ((a1, l11, l21, 1), (a2, l12, l22, -1)):
            rho = xy - a
            reach = np.hypot(*rho)
            c = (l1 ** 2 + reach ** 2 - l2 ** 2) / (2 * l1 * reach)
            if abs(c) > 1:
                break
            angles.append(np.arctan2(rho[1], rho[0]) + sigma * np.arccos(c))
        if len(angles) < 2:
            continue
        qa = np.array(angles)
        b1 = a1 + l11 * np.array([np.cos(qa[0]), np.sin(qa[0])])
        b2 = a2 + l12 * np.array([np.cos(qa[1]), np.sin(qa[1])])
        qp = np.array([np.arctan2(*(xy - b1)[::-1]), np.arctan2(*(xy - b2)[::-1])])
        measures = (np.sin(qp[0] - qp[1]), np.sin(qa[0] - qp[0]), np.sin(qp[1] - qa[1]))
        if min(measures) > margin:
            out.append((qa, qp, xy))
    return out


def pytest_terminal_summary(terminalreporter):
    """Print how many examples each property test ran (hypothesis)."""
    if properties.EXAMPLES:
        terminalreporter.write_sep("-", "property examples run")
        for name, count in sorted(properties.EXAMPLES.items()):
            terminalreporter.write_line(f"{count:6d}  {name}")
