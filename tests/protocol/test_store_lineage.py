"""One identity, one store (issue 13, duplicate identities): every start — a new store's too — is checked against
the peers, which remember the stores each node spoke from. A second process with the id of a running courier and a
store of its own (or a courier whose store was replaced) is told to stop by its check before it sends a request or
a vote, and nothing at the peers changes; a store that lost its state and recovered keeps speaking for its id."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.messages import Grant, Inquire, ReleaseAck, decode, encode
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Granted, Send
from minifab.protocol.store import ForeignStore, MemoryStore

XYZ = ["x", "y", "z"]
RELATION = ConflictRelation(["A", "B"], [("A", "B")])


def sends(out) -> list[tuple[str | None, object]]:
    return [(o.to, decode(o.data)) for o in out if isinstance(o, Send)]


def check_against(cluster, twin: ReservationNode, peers=("y", "z")) -> list:
    """Run ``twin``'s start check against ``peers`` of ``cluster`` by hand; every message ``twin`` sent."""
    sent = sends([*twin.start(cluster.now), *twin.tick(cluster.now)])
    out = list(sent)
    for to, message in sent:
        if message.TAG != "sync" or to not in peers:
            continue
        for answer in cluster.nodes[to].receive(encode(message), "x", cluster.now):
            out += sends(twin.receive(answer.data, to, cluster.now))
    return out


@pytest.fixture
def running(manual):
    """x holds A (granted by x, y, z); the peers know x's store."""
    cluster = manual(XYZ, RELATION)
    rid = cluster.request("x", {"A"})
    cluster.deliver_all()
    assert cluster.events["x"] == [Granted(rid, frozenset({"A"}))]
    return cluster


def test_a_second_process_with_its_own_new_store_is_stopped_by_its_start_check(running) -> None:
    cluster = running
    twin = ReservationNode("x", XYZ, RELATION, MemoryStore())  # the same id, a store of its own
    before = {n: cluster.stores[n].load() for n in ("y", "z")}
    with pytest.raises(ForeignStore, match=r"peer [yz] knows node x by another store .*another process runs with id"):
        check_against(cluster, twin)
    assert twin.checking_state and twin.voter_grants() == {}
    assert {n: cluster.stores[n].load() for n in ("y", "z")} == before, "the peers learned nothing from the twin"
    assert sum(cluster.nodes[n].counters["foreign_store"] for n in ("y", "z")) >= 1
    # the running x is untouched: its grant stands everywhere, and it acquires more as before
    assert all(any(r.startswith("x#") for r in cluster.nodes[n].voter_grants()) for n in XYZ)
    rid = cluster.request("x", {"B"})
    cluster.deliver_all()
    assert cluster.events["x"][-1] == Granted(rid, frozenset({"B"}))


def test_requests_made_during_a_new_store_s_check_never_leave_before_it_passes(running) -> None:
    cluster = running
    twin = ReservationNode("x", XYZ, RELATION, MemoryStore())
    out = sends([*twin.start(cluster.now), *twin.tick(cluster.now)])
    _, requested = twin.request(["B"], cluster.now)  # the courier asks at once: the request waits for the check
    assert [m.TAG for _, m in out] == ["sync", "sync"] and sends(requested) == []
    assert twin.snapshot()["waiting"] and twin.held == frozenset()
    # the messages to x reach the twin too: until its check passed it acts on none of them (only Sync, SyncState)
    held_rid = next(iter(cluster.nodes["y"].voter_grants()))
    aimed_at_x = (Grant("y", 50, held_rid, 0), Inquire("y", 50, held_rid, 0),
                  ReleaseAck("y", 50, held_rid, frozenset()))
    for message in aimed_at_x:
        assert twin.receive(encode(message), "y", cluster.now) == []
    assert twin.snapshot()["counters"]["ignored_unchecked_store"] == 3


def test_two_new_stores_of_one_id_starting_together_cannot_both_pass(manual) -> None:
    """Each peer learns the store of the first check it answers: the other check is told to stop by it."""
    first, second = (ReservationNode("x", XYZ, RELATION, MemoryStore()) for _ in range(2))
    peers = {n: ReservationNode(n, XYZ, RELATION, MemoryStore()) for n in ("y", "z")}
    syncs = {}
    for name, node in (("first", first), ("second", second), *peers.items()):
        syncs[name] = sends([*node.start(0.0), *node.tick(0.0)])
    outcomes = {}
    order = {"y": ("first", "second"), "z": ("second", "first")}  # y hears the first one first, z the second
    answers: dict[str, list] = {"first": [], "second": []}
    for peer, names in order.items():
        for name in names:
            sync = next(m for to, m in syncs[name] if to == peer)
            answers[name] += [(peer, o.data) for o in peers[peer].receive(encode(sync), "x", 0.0)
                              if isinstance(o, Send)]
    for name, node in (("first", first), ("second", second)):
        try:
            for peer, data in answers[name]:
                node.receive(data, peer, 0.0)
            outcomes[name] = "passed" if not node.checking_state else "waiting"
        except ForeignStore:
            outcomes[name] = "stopped"
    assert outcomes == {"first": "stopped", "second": "stopped"}


def test_a_replaced_store_is_refused_and_a_recovered_one_keeps_its_id(running) -> None:
    cluster = running
    cluster.crash("x")
    cluster.stores["x"] = MemoryStore()  # the file deleted: a new, empty store
    with pytest.raises(ForeignStore, match=r"a deleted store starts a new one.*--lost-store"):
        cluster.boot("x", check=True)
    cluster.stores["x"].declare_lost()  # the operator says so (--lost-store): recover it from the peers
    cluster.boot("x")
    cluster.settle(rounds=10)
    node = cluster.nodes["x"]
    assert not node.lost_state and not node.checking_state and node.held == {"A"}  # x still stands in A
    cluster.crash("x")
    cluster.boot("x", check=True)  # the recovered store speaks for x from now on: its next start passes
    assert cluster.nodes["x"].held == {"A"}


@settings(max_examples=150, deadline=None, derandomize=True)
@given(peers=st.integers(2, 4), order=st.randoms(use_true_random=False))
def test_two_new_stores_of_one_id_never_both_pass_their_checks_in_any_delivery_order(peers, order) -> None:
    """Both twins' Syncs and every answer, delivered in a random order: at most one of them ends its check."""
    roster = ["x", *(f"p{i}" for i in range(peers))]
    relation = ConflictRelation(["A"])
    twins = [ReservationNode("x", roster, relation, MemoryStore()) for _ in range(2)]
    nodes = {n: ReservationNode(n, roster, relation, MemoryStore()) for n in roster[1:]}
    wire = []  # (receiver: a peer name or a twin index, sender, bytes)
    for twin in twins:
        wire += [(o.to, "x", o.data) for o in [*twin.start(0.0), *twin.tick(0.0)] if isinstance(o, Send)]
    for name, node in nodes.items():
        wire += [(o.to, name, o.data) for o in [*node.start(0.0), *node.tick(0.0)] if isinstance(o, Send)
                 if o.to != "x"]  # the peers' own checks among themselves (x's answers are not needed here)
    stopped = [False, False]
    while wire:
        to, sender, data = wire.pop(order.randrange(len(wire)))
        if to == "x":  # delivered to both processes of id x, as Zenoh does
            for index, twin in enumerate(twins):
                if not stopped[index]:
                    try:
                        twin.receive(data, sender, 0.0)
                    except ForeignStore:
                        stopped[index] = True
        elif to in nodes:
            wire += [(o.to, to, o.data) for o in nodes[to].receive(data, sender, 0.0) if isinstance(o, Send)]
    passed = [not stopped[i] and not twin.checking_state for i, twin in enumerate(twins)]
    assert sum(passed) <= 1
