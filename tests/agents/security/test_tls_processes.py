"""Mutual TLS and the generated access control against protocol agents in separate processes (loopback).

A rogue session without a certificate, or with a rogue CA's, never reaches an agent; a *legitimate* courier's
certificate cannot speak for another courier (0 delivered, store unchanged) nor force-release; only an operator's
signed request force-releases. Every wait is on an event, a counter or a bounded query, never a sleep."""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from minifab.agents.pki.authority import init_ca, issue
from minifab.agents.runtime.protocol_fleet import Fleet, count_overlaps
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.messages import Blocker, ForceAck, ForceRelease, Grant, Probe, Release, Request, encode
from minifab.protocol.tls import TlsIdentity, TlsSession
from minifab.protocol.transport import decode_json_replies, query_blocking
from minifab.protocol.zenoh_config import SessionSettings, build_config

pytestmark = pytest.mark.integration

FACTORY = "sec"
KEYS = FactoryKeys(FACTORY)
NAMES = ("n00", "n01", "n02")


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pki") / "factory"
    init_ca(root, FACTORY)
    issue(root, "op", "operator")
    return root


@pytest.fixture(scope="module")
def rogue_folder(tmp_path_factory, pki) -> Path:
    """An identity of a rogue CA named n01, next to the factory CA's certificate (so it trusts the agents)."""
    root = tmp_path_factory.mktemp("rogue") / "factory"
    init_ca(root, FACTORY)
    folder = issue(root, "n01", "courier").folder
    shutil.copy(pki / "ca" / "ca.pem", folder / "ca.pem")
    return folder


def store_rows(db: Path) -> dict[str, list[tuple]]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
        return {t: sorted(con.execute(f"SELECT * FROM {t}").fetchall()) for t in tables}


def endpoint(fleet: Fleet, index: int = 0) -> str:
    return f"tls/127.0.0.1:{fleet.ports[index]}"


@contextmanager
def session_as(folder: Path, fleet: Fleet) -> Iterator[zenoh.Session]:
    """A TLS session with identity ``folder`` and no access control of its own (an attacker configures its session
    as it likes), linked to n00; yields once it sees n00's token."""
    tls = TlsSession(TlsIdentity.load(folder), FACTORY, NAMES)
    config = build_config(SessionSettings(connect=(endpoint(fleet),), tls=tls))
    config.insert_json5("access_control/enabled", "false")
    session = zenoh.open(config)
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(KEYS.alive("n00"), lambda s: seen.set(), history=True)
    try:
        assert seen.wait(10), "a legitimate identity never reached n00"
        yield session
    finally:
        sub.undeclare()
        session.close()


def reaching(configs: dict[str, zenoh.Config], timeout: float = 2.0) -> list[str]:
    """The names of the ``configs`` whose session saw n00's liveliness token or linked to a peer, all waiting
    together for at most ``timeout`` seconds."""
    sessions = {name: zenoh.open(config) for name, config in configs.items()}
    seen = {name: threading.Event() for name in configs}
    subs = [session.liveliness().declare_subscriber(KEYS.alive("n00"), lambda s, e=seen[name]: e.set(), history=True)
            for name, session in sessions.items()]
    try:
        deadline = time.monotonic() + timeout
        for event in seen.values():
            event.wait(max(0.0, deadline - time.monotonic()))
        return [name for name, session in sessions.items()
                if seen[name].is_set() or list(session.info.peers_zid())]
    finally:
        for sub in subs:
            sub.undeclare()
        for session in sessions.values():
            session.close()


@pytest.fixture(scope="module")
def fleet(pki, tmp_path_factory) -> Iterator[Fleet]:
    with Fleet(3, areas=["A", "B"], factory=FACTORY, tls=pki, workdir=tmp_path_factory.mktemp("fleet")) as fleet:
        fleet.wait_mesh(30)
        yield fleet


def publish(session: zenoh.Session, key: str, messages: list) -> None:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    for message in messages:
        pub.put(encode(message))
    pub.undeclare()


def test_sessions_without_a_factory_certificate_cannot_connect(fleet, pki, rogue_folder):
    plain = SessionSettings(connect=(endpoint(fleet),))
    no_cert = build_config(plain)
    no_cert.insert_json5("transport/link/tls/root_ca_certificate", f'"{pki / "ca" / "ca.pem"}"')
    rogue = build_config(plain)
    for key, name in (("root_ca_certificate", "ca.pem"), ("connect_certificate", "cert.pem"),
                      ("connect_private_key", "key.pem")):
        rogue.insert_json5(f"transport/link/tls/{key}", f'"{rogue_folder / name}"')
    rogue.insert_json5("transport/link/tls/enable_mtls", "true")
    tcp = build_config(SessionSettings(connect=(f"tcp/127.0.0.1:{fleet.ports[0]}",)))
    assert reaching({"no certificate": no_cert, "a rogue CA's certificate": rogue, "plain TCP": tcp}) == []
    with session_as(pki / "n01", fleet) as legitimate:  # the same wait succeeds with a factory certificate
        assert list(legitimate.info.peers_zid())


def test_a_courier_certificate_cannot_speak_for_another_courier_even_during_a_run(fleet, pki):
    """n01's certificate forges Request, Grant, Release, ForceRelease and Probe from n02: the ACL drops all of them
    (n00 counts none; its store does not change); then, with the attacker flooding forged grants, the three agents
    loop on area A and never hold it together."""
    victim = fleet.agents[0]
    db = fleet.dir / "n00.sqlite"
    before, rows = victim.request("snapshot", "snapshot")["snapshot"]["counters"], store_rows(db)
    forged = [
        Request("n02", 50, 1, 0, 50, frozenset({"A"}), 0),
        Grant("n02", 51, "n00#0", 7, 1),
        Release("n02", 52, 1, "n02#0", frozenset(), 0),
        ForceRelease("n02", 53, "n00", "n02.1.1"),
        Probe("n02", 54, "n02", (Blocker("n02", "n02#0", 50),), "n00#0"),
    ]
    with session_as(pki / "n01", fleet) as attacker:
        publish(attacker, KEYS.directed("n00", "n02"), forged)
        publish(attacker, KEYS.broadcast("n02"), forged)
        publish(attacker, KEYS.directed("n00", "n01"), [ForceAck("n01", 55, "n02", "none.1.1")])  # allowed: last
        after = victim.poll_snapshot(lambda s: s["counters"].get("received_force_ack", 0) >= 1)["counters"]
        assert {k: v for k, v in after.items() if k != "received_force_ack"} == {
            **{k: v for k, v in before.items() if k != "received_force_ack"}, "received": before.get("received", 0) + 1}
        assert store_rows(db) == rows

        marks = fleet.marks()
        stop = threading.Event()

        def flood() -> None:
            k = 0
            while not stop.is_set():
                k += 1
                for target in ("n00", "n01"):
                    publish(attacker, KEYS.directed(target, "n02"), [Grant("n02", 60 + k, f"{target}#{k % 8}", k, 1)])
                publish(attacker, KEYS.broadcast("n02"), [Release("n02", 60 + k, 1, f"n02#{k % 8}", frozenset(), 0)])

        thread = threading.Thread(target=flood, daemon=True)
        thread.start()
        try:
            for agent in fleet.agents:
                agent.send("loop c A 4 2")
            done = [agent.wait("loop_done", 60, marks[agent.node_id]) for agent in fleet.agents]
        finally:
            stop.set()
            thread.join(10)
    intervals = [tuple(iv) for d in done for iv in d["intervals"]]
    assert all(d["failures"] == 0 for d in done) and len(intervals) == 12
    assert count_overlaps(intervals) == 0, "two agents held area A at the same time"
    assert victim.request("snapshot", "snapshot")["snapshot"]["counters"].get("malformed", 0) == 0


def minifab(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "minifab.agents", *args], capture_output=True, text=True,
                          timeout=60, check=False)


def test_force_release_needs_an_operator_certificate_and_signature(fleet, pki):
    """A courier's certificate gets no answer from the force-release queryable and its own ForceRelease is refused
    unpersisted; an operator's query without a signature is refused; `minifab release` with the operator's folder
    force-releases a stopped courier and every agent applies it."""
    victim, peer, removed = fleet.agents
    db = fleet.dir / "n00.sqlite"
    rows = store_rows(db)
    request = b'{"courier": "n02"}'
    with session_as(pki / "n01", fleet) as courier:
        assert query_blocking(courier, KEYS.force_release("n00"), request, timeout=2.0) == []
        publish(courier, KEYS.broadcast("n01"), [ForceRelease("n01", 90, "n02", "n01.9.1", "")])
        snap = victim.poll_snapshot(lambda s: s["counters"].get("refused_force", 0) >= 1)
    assert snap["counters"]["refused_force"] == 1 and store_rows(db) == rows
    with session_as(pki / "op", fleet) as operator:
        answers = decode_json_replies(query_blocking(operator, KEYS.force_release("n00"), request, timeout=5.0))
    assert len(answers) == 1 and "no operator authorization" in answers[0]["error"] and store_rows(db) == rows

    connect = ["--factory", FACTORY, "--courier", "n02", "--force", "--connect", endpoint(fleet)]
    wrong = minifab("release", *connect, "--tls", str(pki / "n01"))
    assert wrong.returncode == 2 and "certificate of courier 'n01'" in wrong.stderr
    removed.kill()
    victim.wait(lambda e: e["event"] == "peer" and e["peer"] == "n02" and not e["alive"], 15)
    done = minifab("release", *connect, "--tls", str(pki / "op"))
    assert done.returncode == 0, done.stderr
    assert "force-released courier n02" in done.stdout
    peer.poll_snapshot(lambda s: s["counters"].get("sent_force_ack", 0) >= 1, 15)
    assert "by operator 'op'" in peer.stderr_tail(20_000)
