"""4 courier agent processes with crossing missions, real Zenoh on loopback: the run is clean and every mission is
done (the agents' own recordings, merged and audited, are the verdict; the live monitor must agree)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.integration

CASES = {
    # start stations; each courier is sent to another's start (the four routes cross on the one-way loop)
    "minifactory": ({"C1": "glue", "C2": "inspect", "C3": "screw", "C4": "unload"},
                    {"C1": ["screw"], "C2": ["unload"], "C3": ["glue"], "C4": ["inspect"]}),
    # corners and a middle station of the 4 × 4 grid: a cyclic exchange, routes crossing in the middle
    "grid": ({"C1": "nw", "C2": "ne", "C3": "e1", "C4": "sw"},
             {"C1": ["ne"], "C2": ["e1"], "C3": ["sw"], "C4": ["nw"]}),
}


@pytest.mark.parametrize("layout", sorted(CASES))
def test_crossing_missions_are_collision_free_and_complete(launch, rt, layout):
    starts, missions = CASES[layout]
    fleet = launch(layout, starts=starts, missions=missions, monitor=layout == "minifactory")
    fleet.go(timeout=120)
    # A failure detector, not a timing contract: the grid's cyclic exchange meets two head-on pairs whose resolution
    # takes 3–43 s in virtual time (tests/agents/fleet/test_fleet_sim.py) and longer on a loaded machine
    rt.wait_missions(fleet, missions, timeout=300)
    codes = fleet.stop()
    assert all(code == 0 for code in codes.values()), codes  # clean shutdown of every process
    summary = rt.audit(fleet)
    assert summary["collisions"] == 0
    assert summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0
    assert summary["stuck"] == 0
    assert summary["missions_completed"] == 4
    done = {(r.courier, r.to) for r in rt.records(fleet) if r.type == "mission" and r.event == "done"}
    assert done == {(c, m[0]) for c, m in missions.items()}
    records = rt.records(fleet)
    for courier in fleet.ids:  # every agent ran its loop, counted its periods and kept the ≥ 100 Hz state contract
        lives = summary["control_loop"][courier]
        assert lives and lives[0]["periods"] > 1000
        grid = [round(r.t / 0.01) for r in records if r.type == "state" and r.courier == courier]
        # every state on the 10 ms grid, every grid instant from the first to the last present, once
        assert all(abs(r.t / 0.01 - round(r.t / 0.01)) < 1e-6 for r in records
                   if r.type == "state" and r.courier == courier)
        assert grid == list(range(grid[0], grid[0] + len(grid)))
        assert abs(len(grid) - lives[0]["periods"] / 10) <= 1  # one state per 10 periods the loop counted
    if "live_monitor" in summary:  # best effort (a subscriber may miss samples) but it saw no violation
        live = summary["live_monitor"]
        assert live["collisions"] == 0 and live["area_violations"] == 0 and live["reservation_overlaps"] == 0
