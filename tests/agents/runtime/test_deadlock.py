"""A head-on deadlock on a narrow corridor (tests/agents_rt/corridor.toml): two couriers at the two ends of the
two-way, 0.3 m wide work lane are sent to each other's station. They enter the lane from both ends and each then
holds the lane area the other needs next: the protocol reports the cycle, the yielder withdraws, backs out and
re-routes through the bypass, and both missions are done with a clean recording."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.integration

STARTS = {"C1": "load", "C2": "unload"}
MISSIONS = {"C1": ["unload"], "C2": ["load"]}


def test_head_on_deadlock_on_a_narrow_corridor_is_resolved(launch, rt):
    fleet = launch("corridor", starts=STARTS, missions=MISSIONS)
    fleet.go(timeout=120)
    rt.wait_missions(fleet, MISSIONS, timeout=120)
    fleet.stop()
    summary = rt.audit(fleet)
    assert summary["collisions"] == 0
    assert summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0
    assert summary["missions_completed"] == 2
    assert summary["deadlocks_detected"] >= 1
    assert summary["deadlocks_resolved"] >= 1
    records = rt.records(fleet)
    yields = [r for r in records if r.type == "withdraw" and "deadlock" in r.reason]
    assert yields, "a courier yielded"
    first = min(r.t for r in records if r.type == "deadlock" and r.event == "detected")
    done = max(r.t for r in records if r.type == "mission" and r.event == "done")
    assert done > first  # the missions were finished after the deadlock, not before
