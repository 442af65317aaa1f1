"""4 courier agents on two "hosts" (network namespaces a and b, 2 + 2) that reach each other only through a chain of
`minifab router`s (a's router → a middle router → b's router): missions complete and the audit is clean; cutting
the link stalls both halves (2 of 4 voters is no majority: no grant is recorded during the cut) and the run
recovers when the link returns. The processes are the launcher's (`FleetSpec.hosts`), run inside the namespaces."""

from __future__ import annotations

import time

import pytest

from minifab.agents.recording import merge_recordings
from minifab.agents.runtime.hosts import parse_hosts
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.agents.runtime.router import router_command
from minifab.layouts.loader import bundled_layout

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STARTS = {"C1": "glue", "C2": "inspect", "C3": "screw", "C4": "unload"}
# each courier goes to another's start and back: the routes cross between the two hosts' couriers
MISSIONS = {"C1": ["screw", "glue"], "C2": ["unload", "inspect"], "C3": ["glue", "screw"], "C4": ["inspect", "unload"]}
ROUTER = "tcp/127.0.0.1:7447"
HOSTS = {"hosts": {
    "a": {"address": "127.0.0.1", "couriers": ["C1", "C2"], "router": ROUTER, "router_connect": ["tcp/10.77.1.1:7447"]},
    "b": {"address": "127.0.0.1", "couriers": ["C3", "C4"], "router": ROUTER, "router_connect": ["tcp/10.77.2.1:7447"]},
}}  # fmt: skip


def test_four_couriers_split_over_two_hosts_behind_routers_complete_and_a_cut_stalls_them(hosts, tmp_path):
    for name in ("a", "m", "b"):
        hosts.add(name)
    hosts.link("a", "10.77.1.2/24", "m", "10.77.1.1/24")
    hosts.link("m", "10.77.2.1/24", "b", "10.77.2.2/24")
    assert not hosts.routes_to("a", "10.77.2.2") and not hosts.routes_to("b", "10.77.1.2"), "a and b share no route"
    plan = parse_hosts(HOSTS, list(STARTS), "test hosts")
    spec = FleetSpec(layout=bundled_layout("minifactory"), couriers=4, ids=list(STARTS), workdir=tmp_path / "run",
                     seed=None, missions=MISSIONS, starts=STARTS, monitor=False, hosts=plan)
    fleet = Fleet(spec)
    try:
        for cid in fleet.ids:  # the launcher's command lines, each run on its courier's host
            fleet.procs[cid].cmd[:0] = ["ip", "netns", "exec", hosts.ns(plan.host_of(cid).name)]
        routers = {
            "rm": hosts.run_in("m", router_command(["tcp/10.77.1.1:7447", "tcp/10.77.2.1:7447"], factory="f")),
            "ra": hosts.run_in("a", router_command([ROUTER], plan.router_connect(plan.hosts[0]), factory="f")),
            "rb": hosts.run_in("b", router_command([ROUTER], plan.router_connect(plan.hosts[1]), factory="f")),
        }
        for name, cmd in routers.items():
            fleet.supervisor.add(name, cmd, fleet.workdir / f"{name}.log").spawn()
            fleet.supervisor[name].wait_event(lambda e: e["event"] == "ready", 30)
        middle = fleet.supervisor["rm"]
        opened = {e["zid"] for e in middle.events if e["event"] == "link" and e["kind"] == "open"}
        if len(opened) < 2:
            fleet.wait_for(lambda: len({e["zid"] for e in middle.events
                                        if e["event"] == "link" and e["kind"] == "open"}) >= 2, 30,
                           "the middle router to see both hosts' routers")
        ra_zid = fleet.supervisor["ra"].events[0]["zid"]
        for cid in fleet.ids:
            fleet.spawn(cid)
        fleet.go(timeout=120)
        fleet.wait_for(lambda: all(fleet.missions_done(c) >= 1 for c in fleet.ids), 120, "every first mission")

        cut_at = time.time() - fleet.t0
        mark = middle.mark()
        hosts.cut("a-m")
        middle.wait_event(lambda e: e["event"] == "link" and e["kind"] == "closed" and e["zid"] == ra_zid, 60, mark)
        stalled = sum(fleet.missions_done(c) for c in fleet.ids)
        heal_at = time.time() - fleet.t0
        hosts.heal("a-m")
        fleet.wait_for(lambda: all(fleet.missions_done(c) >= 2 for c in fleet.ids), 180,
                       "every mission after the link came back")
        codes = fleet.stop()
        assert all(code == 0 for code in codes.values()), codes
        merged = fleet.workdir / "run.jsonl"
        fleet.merge(merged)
        summary = fleet.audit(merged)
    finally:
        fleet.stop()
        fleet.supervisor.close()
    assert summary["collisions"] == 0 and summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0 and summary["stuck"] == 0
    assert summary["missions_completed"] == 8
    assert stalled < 8, "the cut stalled the second missions"
    grants = [r for r in list(merge_recordings([merged]))[1:] if r.type == "grant"]
    during = [r for r in grants if cut_at + 1.0 < r.t < heal_at]
    assert during == [], f"grants while the hosts were cut apart (no side holds a majority): {during}"
    assert any(r.t > heal_at for r in grants), "grants resumed after the link came back"
