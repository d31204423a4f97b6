"""Suite-wide settings: hypothesis searches the same examples on every run (derandomize),
so a property test that passes today passes on CI tomorrow; no example database."""

from hypothesis import settings

settings.register_profile("antisway", derandomize=True, database=None, deadline=None)
settings.load_profile("antisway")
