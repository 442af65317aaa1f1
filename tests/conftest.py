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



_OWN_CACHE: list[str] = []


def pytest_configure(config) -> None:
    """The suite's certification cache (`minifab.layouts.cache`) is a fresh temporary folder shared by every test and
    agent process of the run (removed at the end), never the user's ``~/.cache/minifab``."""
    if "MINIFAB_CACHE_DIR" not in os.environ:
        import tempfile

        _OWN_CACHE.append(tempfile.mkdtemp(prefix="minifab-test-cache-"))
        os.environ["MINIFAB_CACHE_DIR"] = _OWN_CACHE[0]


def pytest_unconfigure(config) -> None:
    import shutil

    for folder in _OWN_CACHE:
        shutil.rmtree(folder, ignore_errors=True)
