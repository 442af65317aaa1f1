"""Shared test configuration: deterministic hypothesis runs; pytester for the plugin's tests (tests/testing)."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

pytest_plugins = ("pytester",)

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, max_examples=200)
settings.load_profile(os.environ.get("MINIFAB_HYPOTHESIS_PROFILE", "ci"))
