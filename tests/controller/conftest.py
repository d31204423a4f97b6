"""Fixtures: the two shipped configurations, deterministic (closed loops: antisway.closed_loop)."""

from __future__ import annotations

import pytest

from antisway.config import Config
from tests.helpers import config


@pytest.fixture(scope="session")
def inverted() -> Config:
    return config("default.yaml")


@pytest.fixture(scope="session")
def hanging() -> Config:
    return config("hanging.yaml")
