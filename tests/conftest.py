"""Suite-wide settings: hypothesis searches the same examples on every run (derandomize),
so a property test that passes today passes on CI tomorrow; no example database.

Tests marked ``alone`` judge pacing or control quality on the wall clock (a realtime
run's pass criteria, the sim's schedule): under xdist they hold a lock the other
worker's tests share, so nothing of the suite runs beside them, as in a one-process
run. The rest overlap freely.

Derandomized, hypothesis still mixes into its draws the constants of the project's
modules that are loaded when a test runs (``providers._get_local_constants``), so the
examples would depend on which tests ran before (a subset, or an xdist worker's
share). Every project module is imported here, first: the examples are then the same
for any selection and any worker.
"""

import fcntl
import importlib
import os
import pkgutil
from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "controller", "sim", "antisway", "bench")

for package in PACKAGES:
    for module in pkgutil.walk_packages([str(ROOT / package)], prefix=f"{package}."):
        importlib.import_module(module.name)

settings.register_profile("antisway", derandomize=True, database=None, deadline=None)
settings.load_profile("antisway")


@pytest.fixture(autouse=True)
def _alone_when_marked(request, tmp_path_factory):
    """Under xdist: an exclusive lock for ``alone`` tests, a shared one for the rest, on
    a file of this run's base directory (the workers' common parent)."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        yield
        return
    path = tmp_path_factory.getbasetemp().parent / "alone.lock"
    with path.open("a") as lock:
        alone = request.node.get_closest_marker("alone") is not None
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
