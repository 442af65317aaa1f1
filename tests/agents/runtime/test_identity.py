"""One courier, one identity, one pose: real `minifab agent` processes on loopback (ideal plant, no missions).

* a second process with the same courier id, reachable on the network (its own store), is refused at start with a
  clear error (exit 2), and the first one carries on;
* a lost ``courier.json`` while the store still holds an area: the restarted courier keeps the area, does not move
  (no ``started`` line, no control loop, the pose file is not rewritten) and says why (event line and stderr).
Waits are on the agents' stdout lines and exits, never on sleeps."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from minifab.agents.runtime.agent import agent_command
from minifab.agents.runtime.pose_store import state_path
from minifab.protocol.zenoh_config import free_ports, loopback_endpoint

pytestmark = pytest.mark.integration

LAYOUT = Path(__file__).parent / "corridor.toml"


@pytest.fixture
def agent(agent_lines):
    """``agent(tmp, name, port, connect, db[, roster])``: a context manager running courier C1's agent process."""

    @contextmanager
    def run(tmp: Path, name: str, port: int, connect: list[int], db: Path, roster: tuple[str, ...] = ("C1", "C2")
            ) -> Iterator:
        cmd = agent_command(
            LAYOUT, "C1", list(roster), "load", factory="ident", listen=[loopback_endpoint(port)],
            connect=[loopback_endpoint(p) for p in connect], db=db, record=tmp / f"{name}.jsonl", t0=0.0,
            plant="ideal")
        proc = agent_lines(cmd, tmp / f"{name}.stderr")
        try:
            yield proc
        finally:
            if proc.popen.poll() is None:
                proc.stop()

    return run


def test_a_second_process_with_the_same_courier_id_is_refused_at_start(tmp_path, agent):
    first_port, second_port = free_ports(2)
    with agent(tmp_path, "first", first_port, [], tmp_path / "first.db") as first:
        first.wait("ready")
        with agent(tmp_path, "second", second_port, [first_port], tmp_path / "second.db") as second:
            assert second.popen.wait(60) == 2
        message = second.stderr()
        assert "another process with node id 'C1' is reachable on the network" in message
        assert "Traceback" not in message
        assert not any(e["event"] == "ready" for e in second.lines)
        assert first.popen.poll() is None, "the first process must carry on"
        assert "another process claims node id" not in first.stderr()
        assert first.stop() == 0


def test_a_lost_pose_file_with_a_held_area_keeps_the_area_and_does_not_move(tmp_path, agent):
    (port,) = free_ports(1)
    db = tmp_path / "C1.db"
    with agent(tmp_path, "life1", port, [], db, roster=("C1",)) as life1:
        placed = life1.wait("placed")
        assert placed["area"] == "west"
        life1.wait("started")
    assert life1.popen.returncode == 0
    pose_file = state_path(db)
    assert pose_file.exists()
    pose_file.unlink()  # the lost courier.json; the store still holds "west" (and what it took to park)
    with agent(tmp_path, "life2", port, [], db, roster=("C1",)) as life2:
        ready = life2.wait("ready")
        assert "west" in ready["held"] and ready["restart"] is False  # (it may have asked for more to park)
        still = life2.wait("holding_still")
        assert still["held"] == ready["held"]
        assert "no persisted pose" in still["reason"] and str(db) in still["reason"]
        assert life2.stop() == 0
    assert not any(e["event"] in ("started", "placed") for e in life2.lines), life2.lines
    assert not pose_file.exists(), "a courier that does not know where it is must not write a pose"
    assert f"holds {ready['held']} and does not move: " in life2.stderr()


def test_a_pose_in_an_area_the_store_does_not_hold_keeps_the_courier_still(tmp_path, agent):
    """The pose file says the courier stood in "work3", the store holds only what it held: it does not move."""
    (port,) = free_ports(1)
    db = tmp_path / "C1.db"
    with agent(tmp_path, "life1", port, [], db, roster=("C1",)) as life1:
        life1.wait("started")
    pose_file = state_path(db)
    data = json.loads(pose_file.read_text())
    data["area"] = "work3"  # far from the start station: never held in the first life
    pose_file.write_text(json.dumps(data))
    with agent(tmp_path, "life2", port, [], db, roster=("C1",)) as life2:
        ready = life2.wait("ready")
        assert "work3" not in ready["held"] and ready["restart"] is True
        still = life2.wait("holding_still")
        assert still["held"] == ready["held"]
        assert "the persisted pose is in area 'work3'" in still["reason"] and str(db) in still["reason"]
        assert life2.stop() == 0
    assert not any(e["event"] == "started" for e in life2.lines)
    assert json.loads(pose_file.read_text()) == data, "the pose file is kept as it was"


def test_two_couriers_with_one_id_that_meet_after_starting_leave_the_older_running(tmp_path, agent):
    """The first agent dials the second's port before anything listens there; the second starts listening with no
    peer. Whether the first's retry links them during the second's start-up check (refused at start) or after it
    (the identity claims meet at run time), the second — the newer claim — exits 2 and the first carries on."""
    first_port, second_port = free_ports(2)
    with agent(tmp_path, "first", first_port, [second_port], tmp_path / "first.db") as first:
        first.wait("ready")
        with agent(tmp_path, "second", second_port, [], tmp_path / "second.db") as second:
            assert second.popen.wait(60) == 2
        message = second.stderr()
        assert "another process with" in message and "is reachable on the network" in message, message[-2000:]
        assert "Traceback" not in message
        assert first.popen.poll() is None, "the older process must carry on"
        assert first.stop() == 0
