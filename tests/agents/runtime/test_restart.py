"""A courier agent SIGKILLed mid-transition: while it is dead nobody is granted (or enters) an area conflicting with
the areas it holds; restarted with the same command line, it recovers from its persisted protocol state (SQLite)
and its sensed position (the safety-stop rest pose it persisted), and finishes its missions."""

from __future__ import annotations

import math

import pytest

from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import load_layout

pytestmark = pytest.mark.integration

STARTS = {"C1": "load", "C2": "park1", "C3": "park2"}
# C1 drives east along the work lane; C2 comes round from its parking siding through the west end into the same
# lane, so it needs the areas C1 holds when it dies. C3 stays parked: with three voters, C2 and C3 are a majority
# while C1 is dead (with two, nobody could be granted anything).
MISSIONS = {"C1": ["unload"], "C2": ["screw"], "C3": []}


def moving_between_lane_areas(record: dict) -> bool:
    return (record.get("type") == "state" and record["courier"] == "C1" and len(record["held"]) >= 2
            and any(a.startswith("w") for a in record["held"]) and math.hypot(*record["v"][:2]) > 0.05)


def test_killed_courier_blocks_its_areas_then_recovers_and_finishes(launch, rt):
    fleet = launch("minifactory", starts=STARTS, missions=MISSIONS)
    telemetry = rt.Telemetry(fleet)
    try:
        fleet.go(timeout=120)
        last = telemetry.wait(moving_between_lane_areas, timeout=60)
        fleet.kill("C1")  # SIGKILL: no shutdown at all, mid-transition
        layout = load_layout(fleet.spec.layout, certify_goals=False)
        conflicts = conflict_relation(layout)
        dead_held = set(last["held"])
        # Wait (on telemetry) until C2 has asked for an area C1's holdings block, then for 2 s more of C2's states.
        asked = telemetry.wait(lambda r: r.get("type") == "request" and r["courier"] == "C2"
                               and bool(conflicts.neighbours(r["area"]) & dead_held), timeout=60)
        telemetry.wait(lambda r: r.get("type") == "state" and r["courier"] == "C2" and r["t"] >= asked["t"] + 2.0,
                       timeout=30)
    finally:
        telemetry.close()
    fleet.restart("C1")
    fleet.wait_for(lambda: bool(fleet.seen("C1", "started", life=2)), 60, "C1 to restart")
    restarted = fleet.seen("C1", "started", life=2)[0]
    assert restarted["restart"] is True and restarted["incarnation"] == 2
    assert set(restarted["held"]) <= dead_held | set(fleet.seen("C1", "ready", life=2)[0]["held"])
    rt.wait_missions(fleet, MISSIONS, timeout=120)
    fleet.stop()

    summary = rt.audit(fleet)
    assert summary["collisions"] == 0
    assert summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0
    assert summary["missions_completed"] == 2
    records = rt.records(fleet)
    restart = next(r for r in records if r.type == "restart" and r.courier == "C1")
    regranted = {r.area for r in records if r.type == "grant" and r.courier == "C1" and r.t == restart.t}
    assert regranted  # the recovered holdings are declared again after the restart record
    t_kill = last["t"]
    for r in records:  # nobody was granted, or stood in, an area conflicting with the dead courier's holdings
        if r.courier == "C2" and t_kill <= r.t <= restart.t:
            if r.type == "grant":
                assert not conflicts.neighbours(r.area) & regranted, r
            if r.type == "state":
                assert not conflicts.neighbours(r.area) & regranted if r.area else True, r
    # it resumed from where the drive's safety stop left it: its first state after the restart is near the last one
    before = [r for r in records if r.type == "state" and r.courier == "C1" and r.t <= t_kill + 0.05]
    after = [r for r in records if r.type == "state" and r.courier == "C1" and r.t > restart.t]
    assert before and after
    rest = restarted["pose"]  # the safety stop's rest pose, persisted by the dead process
    assert math.dist(before[-1].x[:2], rest[:2]) < 0.1  # braking from the last state seen moves it a little
    assert math.dist(rest[:2], after[0].x[:2]) < 0.02  # and it started moving from there (10 ms later)
