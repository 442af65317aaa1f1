"""Couriers hosted K to a process (`minifab up/run --per-process K`, `runtime.host`): real agent host processes over
real Zenoh on loopback. A fleet of 12 couriers in 3 hosts completes lifelong missions with a clean audit; a SIGKILL
of one host is the crash of each of its couriers (nobody is granted an area conflicting with what they hold while
they are dead; restarted, each recovers its holdings from its own store and moves on); a fault of one hosted courier
— its control loop crashing, its id held by an older process, its store's disk full — stops that courier alone."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout

pytestmark = pytest.mark.integration


def ticking(fleet: Fleet, courier: str, since: float, seconds: float) -> bool:
    """Whether a courier's ``stats`` lines show its loop ticking on for ``seconds`` of run time after ``since``."""
    lines = [e for e in fleet.seen(courier, "stats") if e["t"] >= since and e.get("loop")]
    return bool(lines) and lines[-1]["t"] >= lines[0]["t"] + seconds and \
        lines[-1]["loop"]["ticks"] > lines[0]["loop"]["ticks"] + 100


def test_a_fault_of_one_hosted_courier_stops_it_alone(tmp_path: Path):
    spec = FleetSpec(layout=bundled_layout("grid"), couriers=3, workdir=tmp_path / "f", seed=5, monitor=False,
                     per_process=3, test_faults=True, stats_every=0.2)
    with Fleet(spec) as fleet:
        assert set(fleet.procs) == {"host1"} and fleet.hosted("C2")
        fleet.go(timeout=180)
        fleet.send("host1", "fault C2 crash")  # C2's control tick raises outside its brain's guard
        fleet.wait_for(lambda: bool(fleet.seen("C2", "courier_exit")), 60, "C2 to end")
        ended = fleet.seen("C2", "courier_exit")[0]["t"]
        assert fleet.proc("C1").alive() and not fleet.alive("C2")
        # its neighbours' loops keep their periods: a second of ticks after C2 ended
        fleet.wait_for(lambda: all(ticking(fleet, c, ended, 1.0) for c in ("C1", "C3")), 60,
                       "C1 and C3 to keep ticking")
        fleet.send("host1", "stop C3")  # one courier stopped alone, cleanly
        fleet.wait_for(lambda: bool(fleet.seen("C3", "bye")), 60, "C3 to stop")
        stopped = fleet.seen("C3", "bye")[0]["t"]
        fleet.wait_for(lambda: ticking(fleet, "C1", stopped, 0.5), 60, "C1 to keep ticking")
        assert fleet.alive("C1")
        codes = fleet.stop()
    assert codes == {"host1": 0}
    bye = {c: fleet.seen(c, "bye") for c in fleet.ids}
    assert all(len(b) == 1 for b in bye.values())
    assert bye["C1"][0]["loop"]["ticks"] > bye["C3"][0]["loop"]["ticks"] > bye["C2"][0]["loop"]["ticks"]
    summary = fleet.merged_audit()
    assert summary["collisions"] == 0 and summary["reservation_overlaps"] == 0


@pytest.mark.slow
def test_twelve_couriers_in_three_hosts_complete_missions_and_survive_a_host_kill(tmp_path: Path):
    layout_file = tmp_path / "grid8.toml"
    layout_file.write_text(grid_toml(8, 8))
    # the ideal plant (ẍ = u): twelve 1 kHz loops in three processes leave a loaded 2-core machine little room
    spec = FleetSpec(layout=layout_file, couriers=12, workdir=tmp_path / "f", seed=11, monitor=False,
                     per_process=4, plant="ideal")
    layout = load_layout(layout_file, certify_goals=False)
    conflicts = conflict_relation(layout)
    with Fleet(spec) as fleet:
        assert sorted(fleet.procs) == ["host1", "host2", "host3"]
        fleet.go(timeout=300)
        fleet.wait_for(lambda: sum(fleet.missions_done(c) for c in fleet.ids) >= 12, 180,
                       "12 missions done by the fleet")
        dead = [c for c in fleet.ids if fleet.process_of[c] == "host3"]
        alive = [c for c in fleet.ids if c not in dead]
        fleet.kill("host3")  # SIGKILL: the crash of each of its four couriers at once
        killed = time.monotonic()
        fleet.wait_for(lambda: all(fleet.seen(c, "exited", life=1) for c in dead), 30, "host3 to be gone")
        done = {c: fleet.missions_done(c) for c in alive}
        # the others go on while host3's couriers are dead (round the areas these hold): a mission more
        fleet.wait_for(lambda: sum(fleet.missions_done(c) for c in alive) > sum(done.values()), 240,
                       "a living courier to complete a mission")
        assert time.monotonic() > killed
        fleet.restart("host3")
        fleet.wait_started(timeout=120, names=dead)
        for c in dead:
            started = fleet.seen(c, "started", life=2)[0]
            assert started["restart"] is True and started["incarnation"] == 2
        before = sum(fleet.missions_done(c) for c in dead)
        fleet.wait_for(lambda: sum(fleet.missions_done(c) for c in dead) > before, 240,
                       "a restarted courier to complete a mission")
        codes = fleet.stop()
    assert all(code == 0 for code in codes.values()), codes
    summary = fleet.merged_audit()
    assert summary["collisions"] == 0 and summary["area_violations"] == 0 and summary["reservation_overlaps"] == 0
    assert summary["missions_completed"] >= 14
    from minifab.agents.recording import merge_recordings

    records = list(merge_recordings([fleet.workdir / "run.jsonl"]))[1:]
    for c in dead:
        restart = next(r for r in records if r.type == "restart" and r.courier == c)
        regranted = {r.area for r in records if r.type == "grant" and r.courier == c and r.t == restart.t}
        assert regranted, c  # it held areas at its death and declares them again, recovered from its store
        last = max(r.t for r in records if r.courier == c and r.t < restart.t)
        for r in records:  # while it was dead nobody was granted an area conflicting with what it held
            if r.type == "grant" and r.courier != c and last <= r.t <= restart.t:
                assert r.area not in regranted and not conflicts.neighbours(r.area) & regranted, (c, r)


def test_a_hosted_courier_whose_id_another_process_holds_stops_alone(tmp_path: Path):
    from minifab.agents.runtime.agent import agent_command
    from minifab.agents.runtime.supervisor import Supervisor
    from minifab.protocol.zenoh_config import free_ports

    spec = FleetSpec(layout=bundled_layout("grid"), couriers=3, workdir=tmp_path / "f", seed=5, monitor=False,
                     per_process=3, stats_every=0.2)
    fleet = Fleet(spec)
    lone = Supervisor(workdir=tmp_path / "lone")
    try:
        # an older process already holds the id C2 in this factory (its own store, reachable from the host's C2)
        cmd = agent_command(spec.layout, "C2", fleet.ids, fleet.starts["C2"], factory=fleet.factory,
                            listen=[f"tcp/127.0.0.1:{free_ports(1)[0]}"], connect=fleet.endpoints[:3],
                            db=tmp_path / "lone" / "C2.db", record=tmp_path / "lone" / "C2.jsonl", t0=fleet.t0,
                            stop_on_eof=True)
        older = lone.add("C2", cmd, tmp_path / "lone" / "C2.log").spawn()
        older.wait_event(lambda e: e["event"] == "ready", 120)
        with fleet:
            fleet.wait_for(lambda: bool(fleet.seen("C2", "courier_exit")), 120, "the host's C2 to stop")
            assert fleet.seen("C2", "courier_exit")[0]["status"] == 2
            assert "another process" in fleet.proc("C2").log_tail().lower()
            fleet.wait_for(lambda: all(fleet.seen(c, "placed") for c in ("C1", "C3")), 120, "C1 and C3 placed")
            fleet.send("host1", "go")
            fleet.wait_started(120, names=["C1", "C3"])
            since = max(fleet.seen(c, "started")[0]["t"] for c in ("C1", "C3"))
            fleet.wait_for(lambda: all(ticking(fleet, c, since, 1.0) for c in ("C1", "C3")), 60,
                           "C1 and C3 to keep ticking")
            codes = fleet.stop()
        assert codes == {"host1": 2}  # the host's status is its worst courier's
        assert older.alive()  # the older process keeps the id
    finally:
        lone.stop(["C2"], 15.0)
        lone.close()


def test_a_hosted_courier_whose_disk_is_full_stops_alone(tmp_path: Path, small_tmpfs: Path, fill_disk):
    import json

    mount = small_tmpfs
    spec = FleetSpec(layout=bundled_layout("grid"), couriers=3, workdir=tmp_path / "f", seed=5, monitor=False,
                     per_process=3, stats_every=0.2)
    fleet = Fleet(spec)
    host_spec = fleet.workdir / "host1.json"  # C2's store (and physical state) on the small file system
    data = json.loads(host_spec.read_text())
    data["couriers"][1]["db"] = str(mount / "C2.db")
    host_spec.write_text(json.dumps(data))
    with fleet:
        fleet.go(timeout=180)
        fill_disk(mount)
        fleet.wait_for(lambda: bool(fleet.seen("C2", "courier_exit")), 120, "C2 to stop on its full disk")
        assert fleet.seen("C2", "courier_exit")[0]["status"] == 2
        assert "cannot write the reservation store" in fleet.proc("C2").log_tail()
        ended = fleet.seen("C2", "courier_exit")[0]["t"]
        fleet.wait_for(lambda: all(ticking(fleet, c, ended, 1.0) for c in ("C1", "C3")), 60,
                       "C1 and C3 to keep ticking")
        codes = fleet.stop()
    assert codes == {"host1": 2}
    assert all(len(fleet.seen(c, "bye")) == 1 for c in ("C1", "C3"))
