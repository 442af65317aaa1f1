"""The example user project (docs/examples/user-project: its own layout and tests) run as its user runs it: a fresh
pytest process in a copy of the project, with two pytest-xdist workers (their factories' ports and run folders must
never collide). Its three tests: missions complete clean, a courier killed mid-route keeps its areas held while the
others wait, a head-on meeting resolves. Two workers run two factories at once on 2 cores, so they run the ideal plant
(``--minifab-plant ideal``: ẍ = u, a fraction of the planar model's CPU); the plant is not what this test is about."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

PROJECT = Path(__file__).parents[2] / "docs" / "examples" / "user-project"


def test_the_example_project_passes_with_two_xdist_workers(pytester):
    """Two of its tests at once, one per worker (the kill-and-restart ones run alone below: under two
    factories at once on 2 cores its restarted fleet can meet the brain's known liveness gap, docs/testing.md)."""
    shutil.copytree(PROJECT, pytester.path, dirs_exist_ok=True)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-n", "2", "-rA", "--minifab-plant", "ideal",
                                            "-k", "not killed and not restart", timeout=500)
    text = result.stdout.str()
    assert result.parseoutcomes().get("passed") == 2, text[-6000:]
    assert "2 workers [2 items]" in text
    for name in ("test_missions_complete_clean", "test_a_head_on_meeting_resolves"):
        assert f"PASSED tests/test_bakery.py::{name}" in text


def test_the_example_projects_kill_and_restart_test_passes(pytester):
    """The kill-and-restart test (alone). The project's test that then waits for every mission is marked xfail there
    (a known liveness gap of the brain, issue 16) and is not run here: an xfail proves nothing and can cost 2 min."""
    shutil.copytree(PROJECT, pytester.path, dirs_exist_ok=True)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-rA", "-k", "killed", timeout=500)
    text = result.stdout.str()
    assert result.parseoutcomes().get("passed") == 1, text[-6000:]
    assert "PASSED tests/test_bakery.py::test_a_killed_courier_keeps_its_areas_and_the_others_wait" in text
