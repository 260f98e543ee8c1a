"""Shared pieces of the property tests (hypothesis): profiles, example counts, strategies.

Two profiles: ``quick`` (the default suite, a few dozen examples per property) and
``thorough`` (``make test-all``: at least 200 examples per property).  Every property
counts the examples it ran, and the test session prints the counts at its end.
"""

import collections
import os

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from uncertainty.model.fuzzy import FuzzyNumber

QUICK_EXAMPLES = 25
THOROUGH_EXAMPLES = 200

settings.register_profile("quick", max_examples=QUICK_EXAMPLES, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=THOROUGH_EXAMPLES, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "quick")
settings.load_profile(PROFILE)


def costly(quick_examples):
    """Settings of a property whose examples each run an analysis: fewer in the quick profile."""
    return settings(max_examples=quick_examples if PROFILE == "quick" else THOROUGH_EXAMPLES)

#: Examples run per property in this session (printed by ``tests/conftest.py``).
EXAMPLES = collections.Counter()


def count_example(name):
    """Count one example of the property ``name``."""
    EXAMPLES[name] += 1


finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
levels = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


@st.composite
def fuzzy_numbers(draw, max_points=8):
    """Convex, normal piecewise-linear fuzzy numbers: rising to a core of 1, then falling."""
    n_rising = draw(st.integers(0, max_points // 2 - 1))
    n_falling = draw(st.integers(0, max_points // 2 - 1))
    centre = draw(finite)
    widths = draw(st.lists(st.floats(min_value=0.0, max_value=100.0, allow_nan=False),
                           min_size=n_rising + n_falling + 3, max_size=n_rising + n_falling + 3))
    # Breakpoints: support start, rising interior, core [b, c], falling interior, support end.
    offsets = [0.0]
    for width in widths:
        offsets.append(offsets[-1] + width)
    points = [centre + offset for offset in offsets]
    rising = sorted(draw(st.lists(st.floats(min_value=0.0, max_value=1.0, exclude_min=True, exclude_max=True),
                                  min_size=n_rising, max_size=n_rising)))
    falling = sorted(draw(st.lists(st.floats(min_value=0.0, max_value=1.0, exclude_min=True, exclude_max=True),
                                   min_size=n_falling, max_size=n_falling)), reverse=True)
    memberships = [0.0, *rising, 1.0, 1.0, *falling, 0.0]
    return FuzzyNumber(points, memberships)
