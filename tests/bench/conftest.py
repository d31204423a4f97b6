"""Fixtures of the peers' tests: the configuration the bench's peers pose their QPs on."""

from __future__ import annotations

import pytest

from antisway.config import load_config


@pytest.fixture(scope="module")
def cfg():
    # The peers pose the end-effector-tracking problem (plan.payload off) on the whole
    # state (perfect sensors), as the bench.
    return load_config(
        "config/default.yaml", ["controller.plan.payload=false", "sensors.preset=perfect"]
    )


@pytest.fixture
def tinympc():
    """The TinyMPC module. Missing, it fails the test rather than skip it: ``make install``
    installs it (``pip install --no-deps tinympc==0.0.8``, see the Makefile)."""
    try:
        import tinympc
    except ImportError:
        pytest.fail(
            "tinympc is not installed: make install, or pip install --no-deps tinympc==0.0.8"
        )
    return tinympc
