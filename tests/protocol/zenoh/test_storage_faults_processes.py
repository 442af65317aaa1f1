"""Storage faults on real protocol-agent processes over Zenoh on loopback (issue 13, storage half): a wiped WAL, a
store restored from a backup (rollback), a truncated store, a corrupt record, one store opened twice, a full disk
(a real 1 MiB tmpfs).

Every wait is for an output line or a snapshot condition, with a timeout; nothing sleeps to synchronise.
"""

from __future__ import annotations

import contextlib
import shutil
import sqlite3
import subprocess
from pathlib import Path

import pytest

from minifab.agents.runtime.protocol_fleet import Fleet, protocol_agent_command
from minifab.protocol.zenoh_config import free_ports

pytestmark = pytest.mark.integration


def granted(event) -> bool:
    return event["event"] == "granted"


def test_wiped_wal_voter_abstains_and_no_area_is_granted_twice(tmp_path) -> None:
    """n00 holds A on the votes of n00 and n01 (n02 is down); n01's WAL — all its state — is deleted and n01
    restarts: it abstains until every peer answered, then keeps n00's grant, so n02 never gets A while n00 holds it."""
    with Fleet(3, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        holder, wiped, late = fleet.agents
        late.stop()
        assert holder.request("acquire h A", "granted", 10)["areas"] == ["A"]
        wiped.kill()
        wal = fleet.dir / f"{wiped.node_id}.sqlite-wal"
        assert wal.stat().st_size > (fleet.dir / f"{wiped.node_id}.sqlite").stat().st_size  # its state lived there
        wal.unlink()
        mark = wiped.mark()
        wiped.start()
        wiped.wait("ready", 30, mark)
        late.start()
        late.poll_snapshot(lambda s: not s["checking_state"], 30)  # a restart asks every peer first
        wiped.poll_snapshot(
            lambda s: not s["lost_state"] and any(g["courier"] == holder.node_id for g in s["voter_grants"]), 30
        )
        assert "its store lost its state: the voter abstains" in wiped.stderr_tail(20000)
        assert_waits_for_the_holder(holder, late, "a wiped voter's")


def assert_waits_for_the_holder(holder, late, voter: str) -> None:
    """``late`` asks for A while ``holder`` holds it: it waits, blocked by the holder, and is granted A only after
    the holder's release (``voter`` names the voter whose forgotten vote must not have let it in)."""
    late_mark = late.mark()
    late.send("acquire l A")
    late.poll_snapshot(lambda s: any(holder.node_id in w["blocked_by"] for w in s["waiting"]), 20)
    assert not late.seen(granted, late_mark), f"{voter} forgotten vote let a second courier into A"
    released_at = holder.request("release A", "releasing", 10)["t"]
    answer = late.wait("granted", 20, late_mark)
    assert answer["areas"] == ["A"] and answer["t"] > released_at


def test_rolled_back_store_voter_abstains_and_no_area_is_granted_twice(tmp_path) -> None:
    """A backup of n01's store (SQLite's online backup, taken while it runs) is restored after n01 voted for n00's A
    (n02 is down): n01 restarts intact-looking but without that vote. Its start check finds that n00 counts a vote
    n01 does not hold: it recovers (abstains, learns n00 holds A), so n02 never gets A while n00 holds it."""
    with Fleet(3, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        holder, rolled, late = fleet.agents
        db = fleet.dir / f"{rolled.node_id}.sqlite"
        backup = tmp_path / "backup.sqlite"
        with contextlib.closing(sqlite3.connect(db)) as live, contextlib.closing(sqlite3.connect(backup)) as copy:
            live.backup(copy)
        late.stop()
        assert holder.request("acquire h A", "granted", 10)["areas"] == ["A"]  # on the votes of n00 and n01
        rolled.kill()
        for suffix in ("", "-wal", "-shm"):
            Path(f"{db}{suffix}").unlink(missing_ok=True)
        shutil.copy2(backup, db)  # the restore: n01's vote for A is gone, the file is intact
        mark = rolled.mark()
        rolled.start()
        rolled.wait("ready", 30, mark)
        late.start()  # n01's start check waits for every peer
        rolled.poll_snapshot(
            lambda s: not s["lost_state"] and not s["checking_state"]
            and any(g["courier"] == holder.node_id for g in s["voter_grants"]), 30
        )
        assert "the store was rolled back: the voter abstains" in rolled.stderr_tail(20000)
        late.poll_snapshot(lambda s: not s["checking_state"] and not s["lost_state"], 30)
        assert_waits_for_the_holder(holder, late, "a rolled-back voter's")


def run_agent(tmp_path: Path, db: Path, node: str = "n00") -> subprocess.CompletedProcess[str]:
    port = free_ports(1)[0]
    argv = protocol_agent_command("faults", node, ["n00", "n01"], port, [], db, ["A", "B"])
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL, cwd=tmp_path)


def stopped_store(tmp_path: Path) -> Path:
    """A store written by a protocol agent that held A for its request n00#0, then closed."""
    db = tmp_path / "n00.sqlite"
    with Fleet(1, areas=["A", "B"], workdir=tmp_path / "fleet") as fleet:
        agent = fleet.agents[0]
        agent.wait("ready", 30)
        agent.request("acquire a A", "granted", 10)
        agent.stop()
        (fleet.dir / "n00.sqlite").replace(db)
    return db


def test_truncated_store_refuses_to_start_naming_the_file(tmp_path) -> None:
    db = stopped_store(tmp_path)
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 2])
    done = run_agent(tmp_path, db)
    assert done.returncode == 2
    assert done.stderr.startswith(f"minifab protocol-agent: error: {db}: the reservation store is damaged")
    assert "Traceback" not in done.stderr and '"ready"' not in done.stdout


def test_corrupt_record_refuses_to_start_naming_the_file_and_the_damage(tmp_path) -> None:
    db = stopped_store(tmp_path)
    with contextlib.closing(sqlite3.connect(db)) as conn:
        conn.execute("""UPDATE own SET record = '{"seq": 0, "areas": ["A"]}'""")
        conn.commit()
    done = run_agent(tmp_path, db)
    assert done.returncode == 2
    assert done.stderr.strip() == (
        f"minifab protocol-agent: error: {db}: the reservation store is inconsistent: own request 'n00#0' has keys"
        " ['areas', 'seq'], expected ['areas', 'keep', 'seq', 'state', 'ts']; refusing to start"
    )


def test_same_store_twice_the_second_process_is_refused_naming_the_holder(tmp_path) -> None:
    with Fleet(2, areas=["A"], workdir=tmp_path) as fleet:
        first = fleet.agents[0]
        first.wait("ready", 30)
        db = fleet.dir / "n00.sqlite"
        done = run_agent(tmp_path, db)
        assert done.returncode == 2
        assert done.stderr.strip() == (
            f"minifab protocol-agent: error: {db}: the reservation store is in use by another process"
            f" (pid {first.proc.pid}, lock {db}.lock): one process per courier identity"
        )
        assert first.request("acquire a A", "granted", 10)["areas"] == ["A"]  # the first one is undisturbed


def test_tmpfs_disk_full_the_courier_stops_once_keeps_its_area_and_leaves_the_network(
        tmp_path, small_tmpfs, fill_disk) -> None:
    db = small_tmpfs / "n00.sqlite"
    fleet = Fleet(2, areas=["A", "B"], workdir=tmp_path / "fleet")
    cmd = fleet.agents[0].child.cmd
    cmd[cmd.index("--db") + 1] = str(db)
    error = f"{db}: cannot write the reservation store: database or disk is full"
    with fleet:
        fleet.wait_mesh(30)
        full, other = fleet.agents
        assert full.request("acquire a A", "granted", 10)["areas"] == ["A"]
        fill_disk(small_tmpfs)
        mark = full.mark()
        full.send("acquire b B")  # its grant needs a commit: the disk is full
        assert full.wait("store_failed", 20, mark)["error"] == error
        assert full.proc.wait(timeout=30) == 1
        other.wait(lambda e: e["event"] == "peer" and e["peer"] == full.node_id and not e["alive"], 20)
        snap = other.poll_snapshot(lambda s: any(g["courier"] == full.node_id for g in s["voter_grants"]), 10)
        # A stays granted (the courier is still there); the vote for the pending B lingers until it restarts
        assert ["A"] in [g["areas"] for g in snap["voter_grants"] if g["courier"] == full.node_id]
        log = full.stderr_tail(200_000)
        assert log.count("cannot write the reservation store") == 1 and "Traceback" not in log
        restart = full.mark()
        full.start()  # on the still-full disk: the same clear error, at once
        assert full.proc.wait(timeout=60) == 2
        assert not full.seen(lambda e: e["event"] == "ready", restart)
        assert full.stderr_tail(5000).strip().endswith(f"minifab protocol-agent: error: {error}")
