"""Suite-wide settings: one fixed hypothesis profile, so a property test draws the same examples on
every machine and every run (a failure found in CI is the failure found here)."""

from __future__ import annotations

from hypothesis import HealthCheck, settings

settings.register_profile(
    "aerodisp",
    derandomize=True,  # examples from a fixed seed: reproducible, no database needed
    database=None,
    deadline=None,  # no per-example wall-time limit: the suite must pass on a busy machine
    max_examples=200,
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.load_profile("aerodisp")
