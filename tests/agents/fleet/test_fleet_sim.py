"""Virtual-time fleet simulation: small fleets with crossing missions, a head-on deadlock resolved (and why the
corridor for it must be three cells wide), recording and summary contract, determinism, and the physical seating
limit of the grid layout (docs/fleet-sim.md)."""

from __future__ import annotations

import json

import pytest

from minifab.agents.cli import main
from minifab.agents.errors import InputError
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.planning.missions import ScriptedMissions, StartPlace
from minifab.agents.recording import read_recording
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout

CONTRACT = ("missions_completed", "collisions", "area_violations", "reservation_overlaps", "deadlocks_detected",
            "deadlocks_resolved", "longest_wait_s", "acquire_latency_ms", "throughput_per_min")


def scripted(layout, starts, script, seconds, **config):
    places = [StartPlace(layout.station(s).area, layout.station(s).pose, s) for s in starts]
    ids = [f"C{i + 1}" for i in range(len(starts))]
    missions = ScriptedMissions(dict(zip(ids, script, strict=True)))
    return FleetSim(layout, FleetConfig(couriers=len(starts), sim_seconds=seconds, seed=1, **config),
                    missions=missions, places=places).run()


def assert_clean(summary):
    assert summary["collisions"] == 0
    assert summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0
    assert summary["checks"]["node_reservation_overlaps"] == 0


def test_grid_four_couriers_crossing_missions_all_done():
    grid = load_layout(bundled_layout("grid"))
    summary = scripted(grid, ["sw", "ne", "se", "nw"],
                       [["ne", "e1"], ["sw", "w2"], ["nw", "w2"], ["se", "e1"]], 120)
    assert_clean(summary)
    assert summary["missions_completed"] == 8
    assert summary["audit"] == "records"  # every 10 ms state went through the monitor's Auditor
    assert summary["auditor"]["stuck"] == 0
    assert summary["longest_wait_s"] < summary["wait_bound_s"]


@pytest.mark.parametrize("seed", [4, 6])
def test_grid_cyclic_exchange_of_the_process_test_is_live_in_virtual_time(seed):
    """The crossing of tests/agents/runtime/test_crossing.py[grid] (a cyclic exchange: two head-on pairs and a third
    courier in the only way out), with 20 ms network delays: the two seeds of 40 that took longest (34–43 s, the
    others 3–12 s) finish every mission within the documented wait bound, deterministically. The process test's own
    deadline is a failure detector only: real processes on a loaded machine are slower and not reproducible."""
    import dataclasses

    from minifab.agents.fleet.simulation import FLEET_NET

    grid = load_layout(bundled_layout("grid"))
    starts = ["nw", "ne", "e1", "sw"]
    places = [StartPlace(grid.station(s).area, grid.station(s).pose, s) for s in starts]
    missions = ScriptedMissions({"C1": ["ne"], "C2": ["e1"], "C3": ["sw"], "C4": ["nw"]})
    config = FleetConfig(couriers=4, sim_seconds=60, seed=seed, net=dataclasses.replace(FLEET_NET, delay_max=0.02))
    summary = FleetSim(grid, config, missions=missions, places=places).run()
    assert_clean(summary)
    assert summary["missions_completed"] == 4
    assert summary["deadlocks_detected"] > 0  # the head-on pairs do meet
    assert summary["longest_wait_s"] < summary["wait_bound_s"]


def test_minifactory_four_couriers_crossing_missions_all_done():
    factory = load_layout(bundled_layout("minifactory"))
    summary = scripted(factory, ["load", "screw", "glue", "inspect"],
                       [["inspect", "load"], ["unload", "glue"], ["load", "screw"], ["screw", "unload"]], 120)
    assert_clean(summary)
    assert summary["missions_completed"] == 8
    assert summary["auditor"]["stuck"] == 0
    assert summary["longest_wait_s"] < summary["wait_bound_s"]


def corridor_layout(tmp_path, rows):
    path = tmp_path / f"corridor-{rows}.toml"
    path.write_text(grid_toml(rows, 7, stations=[("west", 0, 0), ("east", 6, 0)], dwell=0.5, name="corridor"))
    return load_layout(path)


def swap_reachable(layout, a, b):
    """Whether two couriers holding areas ``a`` and ``b`` can end up holding ``b`` and ``a``: a search over the
    pairs of areas they may hold, one moving at a time into a neighbouring area (it holds both areas while it
    crosses, so the area it enters must not conflict with the other's), never two conflicting areas at once."""
    conflicts = conflict_relation(layout)
    nexts = {}
    for t in layout.transitions:
        nexts.setdefault(t.source, []).append(t.target)
    seen, todo = {(a, b)}, [(a, b)]
    while todo:
        x, y = todo.pop()
        for state in [(x2, y) for x2 in nexts.get(x, ())] + [(x, y2) for y2 in nexts.get(y, ())]:
            if state not in seen and not conflicts.conflicts(*state):
                seen.add(state)
                todo.append(state)
    return (b, a) in seen


def test_two_cells_wide_checkerboard_corridor_lets_nobody_pass(tmp_path):
    """Why the corridor of the head-on test is three cells wide: in a checkerboard corridor two cells wide, the
    two cells of a column overlap (orthogonal neighbours always do), so two couriers can never be in the same
    column, and one that is west of the other stays west of it. Head-on missions there can never be done by any
    courier logic; three cells wide, one courier waits in row 0 while the other passes in row 2."""
    narrow = corridor_layout(tmp_path, 2)
    assert not swap_reachable(narrow, narrow.station("west").area, narrow.station("east").area)
    wide = corridor_layout(tmp_path, 3)
    assert swap_reachable(wide, wide.station("west").area, wide.station("east").area)


def test_head_on_deadlock_on_a_narrow_corridor_resolved(tmp_path):
    """Two couriers drive head-on along a corridor three cells wide (a generated 7 × 3 checkerboard grid, the
    narrowest in which two couriers can pass, see above): each one blocks the other's way; the cycle is reported
    and one of them gets out of the way (re-routes through the far row or steps aside) while the other passes."""
    corridor = corridor_layout(tmp_path, 3)
    summary = scripted(corridor, ["west", "east"], [["east", "west"], ["west", "east"]], 120)
    assert_clean(summary)
    assert summary["missions_completed"] == 4
    assert summary["deadlocks_detected"] >= 1
    assert summary["deadlocks_resolved"] == summary["deadlocks_detected"]


def test_random_missions_flow_on_minifactory_and_grid():
    """Random lifelong missions, 4 couriers: the fleet keeps flowing (the old layouts livelocked)."""
    for name, least in (("minifactory", 30), ("grid", 10)):
        summary = FleetSim(load_layout(bundled_layout(name)),
                           FleetConfig(couriers=4, sim_seconds=120, seed=0, audit="fast")).run()
        assert_clean(summary)
        assert summary["missions_completed"] >= least, (name, summary["missions_completed"])
        assert summary["longest_wait_s"] < summary["wait_bound_s"]


def test_l_corridor_lifelong_missions():
    corridor = load_layout(bundled_layout("l-corridor"))
    summary = FleetSim(corridor, FleetConfig(couriers=1, sim_seconds=60, seed=3)).run()
    assert_clean(summary)
    assert summary["missions_completed"] >= 5
    assert summary["cache"]["hit_rate"] > 0.5  # repeated legs from rest are cached


def test_fast_audit_agrees_on_a_clean_run():
    grid = load_layout(bundled_layout("grid"))
    summary = scripted(grid, ["nw", "se"], [["se", "nw"], ["nw", "se"]], 60, audit="fast")
    assert_clean(summary)
    assert summary["audit"] == "fast" and summary["missions_completed"] == 4


def test_same_seed_same_run():
    grid = load_layout(bundled_layout("grid"))
    runs = [FleetSim(grid, FleetConfig(couriers=2, sim_seconds=20, seed=7)).run() for _ in range(2)]
    for key in CONTRACT:
        assert runs[0][key] == runs[1][key]


def test_cli_writes_recording_and_summary(tmp_path):
    record, out = tmp_path / "run.jsonl", tmp_path / "summary.json"
    status = main(["simulate-fleet", str(bundled_layout("grid")), "--couriers", "2", "--sim-seconds", "10",
                   "--seed", "2", "--record", str(record), "--json", str(out), "--quiet"])
    assert status == 0
    summary = json.loads(out.read_text())
    assert all(key in summary for key in CONTRACT)
    assert set(summary["acquire_latency_ms"]) >= {"p50", "p99"}
    kinds = {r.type for _, r in read_recording(record)}
    assert {"header", "state", "grant", "request", "mission"} <= kinds


def test_cli_push_turns_the_priority_push_on_and_counts_it(tmp_path):
    off, on = tmp_path / "off.json", tmp_path / "on.json"
    for flags, out in (([], off), (["--push"], on)):
        assert main(["simulate-fleet", "grid", "--couriers", "4", "--sim-seconds", "20", "--seed", "0", "--quiet",
                     "--json", str(out), *flags]) == 0
    brain_off, brain_on = json.loads(off.read_text())["brain"], json.loads(on.read_text())["brain"]
    assert brain_off["give_way"] == 0 < brain_on["give_way"]  # only the push gives way to an older request
    assert {"make_way", "impatient", "parks", "avoided"} <= set(brain_on)


def test_grid_cannot_seat_fifty_couriers():
    """Every courier must hold its start area and a held area blocks its ≤ 4 neighbours: the 4 × 4 grid seats at
    most 8 couriers (one checkerboard colour), so the 50-courier run uses a generated large grid
    (tests/fleet/test_fleet_scale.py, docs/fleet-sim.md)."""
    grid = load_layout(bundled_layout("grid"))
    with pytest.raises(InputError, match="seats at most"):
        FleetSim(grid, FleetConfig(couriers=50, sim_seconds=3600))
    assert main(["simulate-fleet", "grid", "--couriers", "50", "--sim-seconds", "3600", "--quiet"]) == 2
