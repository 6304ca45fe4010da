"""Shared pytest fixtures and the slow-test policy.

Tests marked ``slow`` are skipped unless ``ASYM_BIPED_FULL=1`` is set, except
those also marked ``ci_subset``, which always run.
"""

import os

import numpy
import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get("ASYM_BIPED_FULL") == "1":
        return
    skip_slow = pytest.mark.skip(reason="slow test: set ASYM_BIPED_FULL=1 to run it")
    for item in items:
        if "slow" in item.keywords and "ci_subset" not in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture
def rng():
    return numpy.random.default_rng(12345)
