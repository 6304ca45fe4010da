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


def fast_gait_kwargs() -> dict | None:
    """Env kwargs selecting the gait of the fast tests (the shipped one unless
    ``ASYM_BIPED_TEST_GAIT=PATH``, with ``ASYM_BIPED_TEST_MU``), or None when there is none."""
    from asym_biped_env.gait.io import DEFAULT_GAIT

    path = os.environ.get("ASYM_BIPED_TEST_GAIT")
    if path:
        return {"gait": path, "friction_coefficient": float(os.environ.get("ASYM_BIPED_TEST_MU", "2.0"))}
    return {} if DEFAULT_GAIT.exists() else None


@pytest.fixture(scope="session")
def env_kwargs() -> dict:
    from asym_biped_env.gait.io import DEFAULT_GAIT

    kwargs = fast_gait_kwargs()
    if kwargs is None:
        pytest.skip(f"no gait for the env tests: the shipped gait {DEFAULT_GAIT} is missing "
                    f"(set ASYM_BIPED_TEST_GAIT=PATH to use another gait file)")
    return kwargs
