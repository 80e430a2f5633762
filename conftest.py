"""Marks for the docstring examples (pytest collects them from src with --doctest-modules).

The examples that fit the posterior mode take several seconds (most of it
compilation), so they belong to the slow tier
(``pytest -m "not slow"`` leaves them out)."""

import pytest

SLOW_DOCTESTS = {
    "cspace_bayes.fitting.fit",
    "cspace_bayes.advice.advise",
    "cspace_bayes.denoise.denoise",
}


def pytest_collection_modifyitems(items):
    for item in items:
        if isinstance(item, pytest.DoctestItem) and item.name in SLOW_DOCTESTS:
            item.add_marker(pytest.mark.slow)
