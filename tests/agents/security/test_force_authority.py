"""Sans-I/O: a node with a force authority applies a `ForceRelease` only with an operator's signed authorization of
that courier (otherwise it drops it, counts it and persists nothing), and a recorded authorization replayed after
the courier came back takes nothing from it."""

from __future__ import annotations

import pytest

from minifab.agents.pki.authority import init_ca, issue
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import ForceRelease, encode
from minifab.protocol.node import ReservationNode
from minifab.protocol.operator_auth import ForceAuthority, sign_force
from minifab.protocol.outputs import Send
from minifab.protocol.store import MemoryStore

ROSTER = ["x", "y", "z"]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    root = tmp_path_factory.mktemp("pki") / "f"
    init_ca(root, "f")
    issue(root, "op", "operator")
    issue(root, "x", "courier")
    return root


def cluster(pki):
    authority = ForceAuthority.from_file(pki / "ca" / "ca.pem", "f").check_force
    stores = {n: MemoryStore() for n in ROSTER}

    def boot(n: str) -> ReservationNode:
        return ReservationNode(n, ROSTER, ConflictRelation(["A"]), stores[n], force_authority=authority)

    nodes = {n: boot(n) for n in ROSTER}
    wire: list[tuple[str, str, bytes]] = []

    def take(node: str, out) -> None:
        for item in out:
            if isinstance(item, Send):
                targets = [item.to] if item.to else [p for p in ROSTER if p != node]
                wire.extend((node, to, item.data) for to in targets)

    def settle(alive: set[str]) -> None:
        while wire:
            sender, to, data = wire.pop(0)
            if to in alive and sender in alive | {"z"}:
                take(to, nodes[to].receive(data, sender, 0.0))

    for n in ROSTER:
        take(n, nodes[n].start(0.0))
    settle(set(ROSTER))
    return nodes, stores, take, settle, boot


def test_a_force_release_without_an_operators_signature_changes_nothing(pki):
    nodes, stores, take, settle, boot = cluster(pki)
    _, out = nodes["x"].request(["A"], 0.0)
    take("x", out)
    settle(set(ROSTER))
    assert nodes["x"].held == frozenset({"A"})
    alive = {"y", "z"}  # x is taken off the platen
    with pytest.raises(ProtocolError, match="no operator authorization"):
        nodes["z"].force_release("x", 0.0)
    with pytest.raises(ProtocolError, match="not operator"):
        sign_force(pki / "x", "f", "x", 1)
    before = stores["y"].snapshot()
    wrong = sign_force(pki / "op", "f", "z", 1)  # an operator's token, but for another courier
    for auth in ("", wrong, "a.b.c"):
        take("z", [Send("y", encode(ForceRelease("z", 9, "x", "z.1.1", auth)))])
    settle(alive)
    assert nodes["y"].counters["refused_force"] == 3
    assert stores["y"].snapshot() == before
    assert [g["courier"] for g in nodes["y"].snapshot()["voter_grants"]] == ["x"]

    incarnation = nodes["y"].snapshot()["incarnations"]["x"]
    token = sign_force(pki / "op", "f", "x", incarnation)
    take("z", nodes["z"].force_release("x", 0.0, token))
    settle(alive)
    assert nodes["y"].snapshot()["voter_grants"] == [] and nodes["z"].snapshot()["voter_grants"] == []
    assert nodes["y"].counters["refused_force"] == 3

    # x comes back: it learns from z's repetition that it was removed, then acquires A again in a newer incarnation
    nodes["x"] = boot("x")
    take("x", nodes["x"].start(1.0))
    take("x", nodes["x"].tick(1.0))  # its start check's Sync leaves with the first tick (docs/protocol.md)
    take("z", nodes["z"].tick(100.0))
    settle(set(ROSTER))
    assert nodes["x"].held == frozenset() and nodes["x"].counters.get("stale_force", 0) == 0
    _, out = nodes["x"].request(["A"], 101.0)
    take("x", out)
    settle(set(ROSTER))
    assert nodes["x"].held == frozenset({"A"})
    # a replay of the recorded token, under another node's name, takes nothing away
    for target in ("x", "z"):
        take("y", [Send(target, encode(ForceRelease("y", 200, "x", "y.1.1", token)))])
    settle(set(ROSTER))
    assert nodes["x"].held == frozenset({"A"})
    assert [g["courier"] for g in nodes["y"].snapshot()["voter_grants"]] == ["x"]
    assert [g["courier"] for g in nodes["z"].snapshot()["voter_grants"]] == ["x"]
    assert [nodes[n].counters.get("stale_force", 0) for n in ROSTER] == [1, 0, 1]
