"""Hostile input against protocol agents in separate processes: a rogue Zenoh session on loopback publishes on the
agents' keys (forged senders, out-of-bounds numbers, unknown ids, oversized payloads, floods, another wire version,
a second process with the same id). Every test asserts the exact counter or error and that the victim's SQLite
store did not change; every wait is on a counter, an event line or a process exit, never a sleep."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from minifab.agents.runtime.protocol_fleet import Fleet, protocol_agent_command
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.messages import MAX_MESSAGE_BYTES, VERSION, Blocker, ForceRelease, Probe, Request, encode
from minifab.protocol.zenoh_config import SessionSettings, build_config, free_ports, loopback_endpoint

pytestmark = pytest.mark.integration

KEYS = FactoryKeys("bench")


def store_rows(db: Path) -> dict[str, list[tuple]]:
    """Every row of every table of a node's store, read-only while the node runs (WAL readers do not block)."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
        return {t: sorted(con.execute(f"SELECT * FROM {t}").fetchall()) for t in tables}


@contextmanager
def rogue(port: int, victim: str) -> Iterator[zenoh.Session]:
    """A Zenoh session linked to ``victim``'s listener only; yields once it sees the victim's liveliness token."""
    session = zenoh.open(build_config(SessionSettings(connect=(loopback_endpoint(port),))))
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(KEYS.alive(victim), lambda s: seen.set(), history=True)
    try:
        assert seen.wait(10), "the rogue session never reached the victim"
        yield session
    finally:
        sub.undeclare()
        session.close()


def publish(session: zenoh.Session, key: str, payloads: list[bytes]) -> None:
    """Reliable, blocking puts (the flood must arrive, not be dropped by congestion control)."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    for data in payloads:
        pub.put(data)
    pub.undeclare()


def request(sender: str = "n01", lc: int = 1, seq: int = 0, areas: tuple[str, ...] = ("A",)) -> bytes:
    """A well-formed request (through the codec, so new optional fields of other messages never break it)."""
    return encode(Request(sender, lc, 1, seq, lc, frozenset(areas), 0))


def counters(agent) -> dict[str, int]:
    return agent.request("snapshot", "snapshot")["snapshot"]["counters"]


def test_a_forged_sender_is_dropped_by_the_node_and_nothing_is_persisted(tmp_path):
    """The key says n01, the message says n00: the node drops it as malformed; its store is unchanged."""
    with Fleet(2, areas=["A", "B"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        victim = fleet.agents[0]
        before = store_rows(fleet.dir / "n00.sqlite")
        with rogue(fleet.ports[0], "n00") as session:
            forged = {**json.loads(request()), "s": "n00"}
            publish(session, KEYS.directed("n00", "n01"), [json.dumps(forged).encode()])
            snap = victim.poll_snapshot(lambda s: s["counters"].get("malformed", 0) >= 1)
        assert snap["counters"]["malformed"] == 1
        assert snap["voter_grants"] == {} or snap["voter_grants"] == [], snap["voter_grants"]
        assert "received_req" not in snap["counters"]
        assert store_rows(fleet.dir / "n00.sqlite") == before
        assert "claims sender 'n00' but came from 'n01'" in victim.stderr_tail(20_000)


def test_out_of_bounds_messages_are_dropped_before_anything_is_persisted_and_lock_nobody_out(tmp_path):
    """A huge clock, a huge seq, an unknown area, unknown couriers: each dropped and counted by kind; the store is
    unchanged; afterwards the sender's real requests are granted (a huge clock did not lock it out)."""
    hostile = [
        request(lc=2**53 - 1),  # clock far beyond the victim's own + window
        request(seq=2**40),  # seq far beyond the sender's last accepted + window
        request(areas=("NOWHERE",)),  # not in the conflict relation
        encode(ForceRelease("n01", 1, "ghost", "n01-op1")),  # force-release of an unknown courier
        encode(Probe("n01", 1, "ghost", (Blocker("ghost", "ghost#1", 1),), "n00#0")),  # a probe path of one
    ]
    with Fleet(2, areas=["A", "B"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        victim, sender = fleet.agents
        before = store_rows(fleet.dir / "n00.sqlite")
        with rogue(fleet.ports[0], "n00") as session:
            publish(session, KEYS.directed("n00", "n01"), hostile)
            snap = victim.poll_snapshot(lambda s: s["counters"].get("out_of_bounds", 0) >= len(hostile))
        c = snap["counters"]
        assert c["out_of_bounds"] == 5
        assert (c["out_of_bounds_clock"], c["out_of_bounds_seq"], c["out_of_bounds_area"]) == (1, 1, 1)
        assert c["out_of_bounds_courier"] == 2
        assert c.get("malformed", 0) == 0
        assert store_rows(fleet.dir / "n00.sqlite") == before
        assert sender.request("acquire s A", "granted", 10)["areas"] == ["A"]
        assert victim.request("acquire v B", "granted", 10)["areas"] == ["B"]


def test_oversized_payloads_are_dropped_in_the_zenoh_thread_without_being_kept(tmp_path):
    """Forty 10 MB payloads: counted as oversize, never decoded (no malformed count), resident memory stays put."""
    with Fleet(2, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        victim = fleet.agents[0]
        pid = victim.proc.pid

        def rss_mb() -> float:
            status = Path(f"/proc/{pid}/status").read_text()
            return int(next(line for line in status.splitlines() if line.startswith("VmRSS")).split()[1]) / 1024

        rss_before = rss_mb()
        big = b"x" * (10 * 1024 * 1024)
        with rogue(fleet.ports[0], "n00") as session:
            publish(session, KEYS.broadcast("n01"), [big] * 40)
            snap = victim.poll_snapshot(lambda s: s["transport"]["dropped_oversize"] >= 40, timeout=60)
        assert snap["transport"]["dropped_oversize"] == 40
        assert snap["counters"].get("malformed", 0) == 0, "an oversized payload reached the decoder"
        assert rss_mb() - rss_before < 40, f"RSS grew from {rss_before:.0f} MB to {rss_mb():.0f} MB"
        log = victim.stderr_tail(50_000)
        assert log.count("dropped a message from 'n01' (oversize)") == 1, log
        assert f"{len(big)} bytes > {MAX_MESSAGE_BYTES}" in log


def test_a_flood_of_malformed_messages_gives_one_warning_line_per_interval(tmp_path):
    """5,000 malformed messages: every one counted, one warning line (the next would summarise the count)."""
    with Fleet(2, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        victim = fleet.agents[0]
        with rogue(fleet.ports[0], "n00") as session:
            publish(session, KEYS.broadcast("n01"), [b"\x00junk %d" % i for i in range(5000)])
            snap = victim.poll_snapshot(lambda s: s["counters"].get("malformed", 0) >= 5000, timeout=60)
        assert snap["counters"]["malformed"] == 5000
        log = victim.stderr_tail(1_000_000)
        assert log.count("dropped a message from 'n01' (malformed)") == 1, log[-3000:]
        assert "further malformed drops are summarised every 10 s" in log


def test_a_peer_of_another_protocol_version_is_refused_naming_both_versions_once(tmp_path):
    with Fleet(2, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        victim = fleet.agents[0]
        before = store_rows(fleet.dir / "n00.sqlite")
        other = {**json.loads(request()), "v": VERSION + 1}
        with rogue(fleet.ports[0], "n00") as session:
            publish(session, KEYS.broadcast("n01"), [json.dumps(other).encode()] * 3)
            snap = victim.poll_snapshot(lambda s: s["counters"].get("wrong_version", 0) >= 3)
        assert snap["counters"]["wrong_version"] == 3
        log = victim.stderr_tail(20_000)
        line = (f"refused the messages of peer 'n01': unknown protocol version {VERSION + 1}: the peer speaks "
                f"version {VERSION + 1}, this node speaks version {VERSION}")
        assert log.count(line) == 1, log
        assert store_rows(fleet.dir / "n00.sqlite") == before


def test_a_second_process_with_the_same_id_reachable_on_the_network_is_refused_at_start(tmp_path):
    """n00 runs; another n00 (its own store, its own port) linked to it exits 2 naming the id; n00 carries on."""
    with Fleet(2, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        (port,) = free_ports(1)
        cmd = protocol_agent_command("bench", "n00", fleet.names, port, fleet.ports, tmp_path / "dup.sqlite", ["A"])
        done = subprocess.run(cmd, input="", capture_output=True, text=True, timeout=60, check=False)
        assert done.returncode == 2, done.stderr
        assert "another process with node id 'n00' is reachable on the network" in done.stderr
        assert "Traceback" not in done.stderr
        assert fleet.agents[0].request("acquire a A", "granted", 10)["areas"] == ["A"]
        assert fleet.agents[0].request("snapshot", "snapshot")["snapshot"]["transport"]["identity_conflicts"] == 0


async def test_two_processes_that_claimed_one_id_unseen_learn_it_when_they_meet_and_the_newer_must_stop():
    """Two transports with one id, the second opened without the start-up check (as if the link came up only
    later, e.g. after a partition): each sees the other's claim; only the newer one is told to stop."""
    import asyncio

    from minifab.protocol.transport import Handlers, ZenohTransport
    from minifab.protocol.zenoh_config import loopback_mesh

    loop = asyncio.get_running_loop()
    ports = free_ports(2)
    told: dict[str, asyncio.Queue] = {"old": asyncio.Queue(), "new": asyncio.Queue()}

    def handlers(who: str) -> Handlers:
        return Handlers(on_message=lambda d, s: None, on_identity=lambda claim, newer: told[who].put_nowait(newer))

    old = ZenohTransport("hostile", "a", ("a", "b"), loopback_mesh(ports, 0))
    new = ZenohTransport("hostile", "a", ("a", "b"), loopback_mesh(ports, 1), identity_wait=0)
    old.open(loop, handlers("old"))
    new.open(loop, handlers("new"))
    try:
        assert await asyncio.wait_for(told["new"].get(), 10) is True
        assert await asyncio.wait_for(told["old"].get(), 10) is False
        assert old.stats.identity_conflicts == new.stats.identity_conflicts == 1
        assert old.claim < new.claim
    finally:
        new.close()
        old.close()


def test_a_claim_left_behind_by_a_dead_process_of_this_host_never_blocks_a_restart():
    """A SIGKILLed agent's identity token outlives it on peers until they see its links drop: a claim made on this
    host by a pid that is gone (or by this pid before this process started) is stale; other claims are not."""
    import os

    from minifab.protocol import transport

    gone = subprocess.Popen(["true"])
    gone.wait()
    host, now = transport._HOST, transport._PROCESS_START_NS
    assert transport._stale(f"{now - 1:020d}-{host}-{gone.pid}-abcd")
    assert transport._stale(f"{now - 1:020d}-{host}-{os.getpid()}-abcd")  # this pid's former owner
    assert not transport._stale(f"{now + 1:020d}-{host}-{os.getpid()}-abcd")  # another node of this process
    assert not transport._stale(f"{now - 1:020d}-{host}-{os.getppid()}-abcd")  # alive
    assert not transport._stale(f"{now - 1:020d}-otherhost-{gone.pid}-abcd")  # another host: cannot tell
    assert not transport._stale("garbage")


def test_identity_keys_round_trip():
    key = KEYS.identity("n00", "00000000000000000001-vm-12-ab")
    assert key == "minifab/bench/identity/n00/00000000000000000001-vm-12-ab"
    assert KEYS.claim_of(key) == "00000000000000000001-vm-12-ab"
    assert KEYS.identities("n00") == "minifab/bench/identity/n00/*"
    assert KEYS.claim_of("minifab/bench/alive/n00") is None
    assert KEYS.claim_of("minifab/other/identity/n00/x") is None
