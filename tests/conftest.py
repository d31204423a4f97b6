"""Suite-wide settings: hypothesis searches the same examples on every run (derandomize),
so a property test that passes today passes on CI tomorrow; no example database.

Derandomized, hypothesis still mixes into its draws the constants of the project's
modules that are loaded when a test runs (``providers._get_local_constants``), so the
examples would depend on which tests ran before (a subset, or an xdist worker's
share). Every project module is imported here, first: the examples are then the same
for any selection and any worker.
"""

import importlib
import pkgutil
from pathlib import Path

from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "controller", "sim", "antisway", "bench")

for package in PACKAGES:
    for module in pkgutil.walk_packages([str(ROOT / package)], prefix=f"{package}."):
        importlib.import_module(module.name)

settings.register_profile("antisway", derandomize=True, database=None, deadline=None)
settings.load_profile("antisway")
