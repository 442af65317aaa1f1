"""The parts of minifab.testing on their own: fault lines, per-worker ports, layout lookup, the relays, the failure
messages, the cheap plugin import, and the virtual-time factory fixture (this suite runs with the plugin loaded)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from minifab.agents.errors import InputError
from minifab.agents.runtime.agent import Agent, AgentSettings
from minifab.agents.runtime.faults import DriveOut, Faults, parse_fault
from minifab.testing.assertions import (
    FactoryAuditError,
    assert_clean,
    assert_missions,
    assert_throughput,
    assert_waits_below,
)
from minifab.testing.layouts import LayoutNotFound, resolve_layout
from minifab.testing.ports import BASE_PORT, SPAN, factory_ports, worker_index
from minifab.testing.relays import Link

BAKERY = Path(__file__).parents[2] / "docs" / "examples" / "user-project" / "bakery.toml"


# --- faults ---------------------------------------------------------------------------------------------------------
def test_fault_lines_parse_or_are_refused_naming_the_rule():
    assert parse_fault("drive-out 3 4 0.5") == ("drive-out", DriveOut(0.6, 0.8, 0.5))
    assert parse_fault("slow 2.5") == ("slow", 0.0025)
    assert parse_fault("clear") == ("clear", None)
    for bad in ("drive-out 0 0 1", "drive-out 1 0", "drive-out 1 0 -1", "slow x", "slow 5000", "slow nan", "", "go"):
        with pytest.raises(InputError, match=r"expected 'fault drive-out DX DY DISTANCE'"):
            parse_fault(bad)


def test_the_broken_drive_takes_over_the_command_and_clear_gives_it_back():
    faults = Faults()
    assert faults.command((0.1, 0.2, 0.0), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]) == (0.1, 0.2, 0.0)
    assert faults.apply("drive-out 1 0 0.5") == {"kind": "drive-out", "slow_ms": 0.0, "drive_out": True}
    u = faults.command((0.1, 0.2, 0.0), [1.0, 1.0, 0.0], [0.0, 0.0, 0.0])
    assert u == (1.0, 0.0, 0.0)  # saturated towards (1.5, 1.0), whatever the controller asked
    assert faults.command((0.0, 0.0, 0.0), [1.5, 1.0, 0.0], [0.0, 0.0, 0.0]) == (0.0, 0.0, 0.0)  # holds there
    faults.apply("slow 3")
    assert faults.slow_s == 0.003
    assert faults.apply("clear") == {"kind": "clear", "slow_ms": 0.0, "drive_out": False}
    assert faults.command((0.1, 0.2, 0.0), [1.5, 1.0, 0.0], [0.0, 0.0, 0.0]) == (0.1, 0.2, 0.0)


def _agent(tmp_path: Path, test_faults: bool) -> Agent:
    return Agent(AgentSettings(layout=BAKERY, courier="C1", roster=("C1",), start="dough", db=tmp_path / "C1.db",
                               record=tmp_path / "C1.jsonl", test_faults=test_faults))


def test_fault_lines_reach_only_an_agent_started_with_test_faults(tmp_path, capsys):
    plain = _agent(tmp_path, test_faults=False)
    plain._fault("drive-out 1 0 0.5")
    assert plain.faults is None and capsys.readouterr().out == ""  # ignored (and logged)
    armed = _agent(tmp_path, test_faults=True)
    armed._fault("drive-out 1 0 0.5")
    armed._fault("slow -1")
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [e["event"] for e in events] == ["fault", "fault"]
    assert events[0]["drive_out"] is True and "error" not in events[0]
    assert "'fault slow -1'" in events[1]["error"]


# --- ports, layouts -------------------------------------------------------------------------------------------------
def test_workers_draw_ports_from_disjoint_ranges():
    assert worker_index("gw0") == 0 and worker_index("gw3") == 3 and worker_index("master") == 0
    zero, three = factory_ports(6, "gw0"), factory_ports(6, "gw3")
    assert len(set(zero)) == 6 and len(set(three)) == 6
    assert all(BASE_PORT <= p < BASE_PORT + SPAN for p in zero)
    assert all(BASE_PORT + 3 * SPAN <= p < BASE_PORT + 4 * SPAN for p in three)
    assert not set(factory_ports(6, "gw0")) & set(zero)  # round robin: not handed out again at once


def test_layouts_are_files_near_the_test_or_bundled_names(tmp_path):
    assert resolve_layout("grid", None, "here").name == "grid.toml"
    assert resolve_layout("bakery.toml", BAKERY.parent, "here") == BAKERY.resolve()
    with pytest.raises(LayoutNotFound, match=r"^the marker: layout 'nope.toml' is neither a file \(.*nope.toml\)"):
        resolve_layout("nope.toml", tmp_path, "the marker")
    with pytest.raises(LayoutNotFound, match="no layout: give one with the marker"):
        resolve_layout(None, tmp_path, "the marker")


# --- relays ---------------------------------------------------------------------------------------------------------
def _echo_server() -> socket.socket:
    server = socket.create_server(("127.0.0.1", 0))

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            threading.Thread(target=lambda c=conn: [c.sendall(d) for d in iter(lambda: c.recv(1024), b"")],
                             daemon=True).start()

    threading.Thread(target=serve, daemon=True).start()
    return server


def _receive(s: socket.socket) -> bytes:
    """What arrives; b"" once the connection is closed (an orderly close, or a reset: unread bytes were dropped)."""
    try:
        return s.recv(16)
    except ConnectionResetError:
        return b""


def _roundtrip(port: int) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        try:
            s.sendall(b"ping")
        except (ConnectionResetError, BrokenPipeError):
            return b""
        data = b""
        while len(data) < 4 and (chunk := _receive(s)):
            data += chunk
        return data


def test_a_cut_link_closes_its_connections_and_refuses_new_ones_until_healed():
    server = _echo_server()
    (port,) = factory_ports(1)
    link = Link(port, server.getsockname()[1])
    try:
        assert _roundtrip(port) == b"ping"
        held = socket.create_connection(("127.0.0.1", port), timeout=5)
        held.sendall(b"x")
        assert held.recv(16) == b"x"
        link.cut()
        assert _receive(held) == b""  # closed by the cut
        held.close()
        assert _roundtrip(port) == b""  # accepted and closed at once: no connection through a cut link
        link.heal()
        assert _roundtrip(port) == b"ping"
    finally:
        link.close()
        server.close()


# --- failure messages -----------------------------------------------------------------------------------------------
def _summary(**checks) -> dict:
    base = {"collisions": 0, "area_violations": 0, "reservation_overlaps": 0, "stuck": 0, "first_events": {},
            "layout": "my.toml", "factory": "f1", "recording": None, "missions_completed": 3,
            "throughput_per_min": 1.5, "duration_s": 120.0, "longest_wait_s": 0.0, "per_courier": {"C1": {
                "missions_completed": 3}}}
    base.update(checks)
    return base


def test_assert_clean_names_the_couriers_areas_and_times():
    summary = _summary(collisions=1, reservation_overlaps=2, stuck=1, first_events={
        "collisions": [{"t": 4.25, "couriers": ["C1", "C2"], "overlap_m2": 0.0012, "states": {
            "C1": {"x": [0.1, 0.2, 0.0], "area": "a1"}, "C2": {"x": [0.15, 0.2, 0.0], "area": "a2"}}}],
        "reservation_overlaps": [{"t": 7.5, "courier": "C2", "area": "a3",
                                  "conflicts_with": {"courier": "C1", "area": "a4"}}],
        "stuck": [{"t": 40.0, "courier": "C3", "since": 9.0, "mission_to": "oven", "area": "a5",
                   "held_by_grants": ["a5"]}]})
    with pytest.raises(FactoryAuditError) as failed:
        assert_clean(summary)
    message = str(failed.value)
    assert message.startswith("the audit of factory f1 (layout my.toml) found 1 collision, 2 reservation overlaps, "
                              "1 stuck courier")
    assert "collision: C1 and C2 overlap by 0.0012 m² at t = 4.250 s (C1 in a1 at (0.100, 0.200); C2 in a2" in message
    assert "reservation overlap: C2 was granted a3 at t = 7.500 s while C1 held the conflicting area a4" in message
    assert "... and 1 more reservation overlap episodes" in message
    assert "stuck courier: C3, on its mission to oven, has not moved since t = 9.000 s" in message
    assert_clean(summary, expect=("collisions", "reservation_overlaps", "stuck"))  # all expected: passes
    with pytest.raises(FactoryAuditError, match="found no area violation although the test expected some"):
        assert_clean(_summary(), expect=["area_violations"])
    with pytest.raises(ValueError, match=r"expect=\['crashes'\]: not a check"):
        assert_clean(_summary(), expect=["crashes"])


def test_bounds_name_the_longest_wait_and_the_missions():
    summary = _summary(longest_wait_s=12.5, longest_wait={"courier": "C2", "area": "work2", "requested_t": 3.0,
                                                          "ended_by": "grant"})
    assert_waits_below(summary, 13.0)
    with pytest.raises(FactoryAuditError, match=r"longest wait 12.500 s ≥ 10 s: C2 waited for area work2 from "
                                                r"t = 3.000 s, ended by grant"):
        assert_waits_below(summary, 10.0)
    assert_throughput(summary, 1.0)
    with pytest.raises(FactoryAuditError, match=r"throughput 1.500 missions/min over 120.0 s, expected at least 2"):
        assert_throughput(summary, 2.0)
    with pytest.raises(FactoryAuditError, match=r"3 missions completed, expected at least 4 \(per courier"):
        assert_missions(summary, 4)


# --- the plugin -----------------------------------------------------------------------------------------------------
def test_the_plugin_is_cheap_to_import():
    code = ("import sys, minifab.testing.plugin, minifab.testing; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('zenoh', 'numpy', 'shapely', 'matplotlib') "
            "or m.startswith('minifab.agents')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.minifab_layout("../../docs/examples/user-project/bakery.toml")
async def test_a_virtual_factory_resolves_a_head_on_meeting(minifab_virtual_factory):
    factory = await minifab_virtual_factory.start(starts={"C1": "dough", "C2": "pack"},
                                                  missions={"C1": ["pack"], "C2": ["dough"]})
    summary = await factory.run(120)
    assert summary["missions_completed"] == 2 and factory.missions_done("C1") == 1
    assert summary["deadlocks_detected"] >= 1 and Path(summary["recording"]).is_file()
    assert_waits_below(summary, 60)
