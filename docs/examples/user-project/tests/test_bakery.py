"""Integration tests of the bakery line (../bakery.toml) on real couriers: each test starts its factory, drives it,
and the minifab plugin audits the couriers' recordings when the test returns (collisions, area violations,
reservation overlaps, stuck couriers fail the test)."""

import pytest

pytestmark = pytest.mark.minifab_layout("../bakery.toml")
LANE = {"work1", "work2", "work3"}


async def test_missions_complete_clean(minifab_factory):
    factory = await minifab_factory.start(starts={"C1": "dough", "C2": "park"},
                                          missions={"C1": ["oven", "inspect"], "C2": ["glaze"]})
    await factory.wait_missions(timeout=120)
    assert factory.missions_done("C1") == 2 and factory.missions_done("C2") == 1


async def kill_and_restart_c1(factory):
    """Start three couriers, kill C1 mid-route, check its areas stay held while the others go on, restart it."""
    await factory.start(starts={"C1": "dough", "C2": "park", "C3": "pack"},
                        missions={"C1": ["inspect"], "C2": ["oven"], "C3": ["glaze"]})
    # Kill C1 mid-route: while it moves from one lane area into the next (it holds both).
    await factory.wait(lambda: len(factory.held("C1") & LANE) >= 2, "C1 between two lane areas", timeout=60)
    factory.kill("C1")
    dead_held = factory.held("C1")
    killed_at = factory.now()
    # Three more seconds of the others' telemetry: they route around C1's areas or wait for them.
    for courier in ("C2", "C3"):
        await factory.wait_record(lambda r, c=courier: r["type"] == "state" and r["courier"] == c
                                  and r["t"] > killed_at + 3.0, f"3 s of {courier}", timeout=30)
    assert factory.held("C1") == dead_held  # a dead courier's areas stay held: nobody released them
    restarted = await factory.restart("C1")
    assert restarted["restart"] and set(restarted["held"]) <= dead_held


async def test_a_killed_courier_keeps_its_areas_and_the_others_wait(minifab_factory):
    await kill_and_restart_c1(minifab_factory)


@pytest.mark.xfail(strict=False, reason="known liveness gap of the courier brain (minifab issue 16): an idle courier "
                   "standing in an area another one needs may never make way (docs/testing.md, Limits)")
async def test_after_the_restart_every_mission_completes(minifab_factory):
    await kill_and_restart_c1(minifab_factory)
    await minifab_factory.wait_missions(timeout=120)


async def test_a_head_on_meeting_resolves(minifab_factory):
    factory = await minifab_factory.start(starts={"C1": "dough", "C2": "pack"},
                                          missions={"C1": ["pack"], "C2": ["dough"]})
    await factory.wait_missions(timeout=120)
    summary = factory.finish()  # audit now (the plugin would at the end): clean, or the test fails here
    assert summary["missions_completed"] == 2
