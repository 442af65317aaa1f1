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


def test_a_withdrawn_held_back_request_sends_nothing_the_running_courier_s_votes_stand(running) -> None:
    """The twin numbers its requests from x#0 again, as the running x did: nothing but its check leaves it, so its
    withdrawal of x#0 cannot release the running x's x#0 anywhere."""
    cluster = running
    twin = ReservationNode("x", XYZ, RELATION, MemoryStore())
    twin.start(cluster.now)
    rid, _ = twin.request(["B"], cluster.now)
    assert rid == next(iter(cluster.nodes["y"].voter_grants()))  # the same id as the running x's held request
    assert sends(twin.withdraw(rid, cluster.now)) == [] and twin.counters["held_back_sends"] >= 1
    assert all(rid in cluster.nodes[n].voter_grants() for n in XYZ)


def test_a_new_store_shown_a_past_by_a_peer_that_cannot_vouch_for_it_is_stopped(running) -> None:
    """y has no record of x's store (a store of the previous release): the twin's check reaches y first. y cannot
    vouch for the twin's store but shows it x's past; the twin stops instead of 'recovering' x's lineage."""
    cluster = running
    cluster.crash("y")
    state = cluster.stores["y"].snapshot()
    state.meta = {k: v for k, v in state.meta.items() if not k.startswith("peer_store:x:")}
    cluster.stores["y"].restore(state)
    cluster.boot("y")  # its own check still runs (a checking peer answers checks too)
    twin = ReservationNode("x", XYZ, RELATION, MemoryStore())
    with pytest.raises(ForeignStore, match="which this new store never had"):
        check_against(cluster, twin, peers=("y",))
    assert twin.lost_state is False and twin.voter_grants() == {}
    assert not any(k.startswith("peer_store:x:") for k in cluster.stores["y"].load().meta), "y learned the twin's"


def test_a_peer_that_missed_a_recovery_vouches_for_the_new_store_by_its_lineage(manual) -> None:
    """z is force-released and down while x recovers from a lost store, and the first answer to x's recovery is
    lost: x still learns its former store, sends it with its next check, and z (which knows only that one) accepts
    the new store instead of stopping x."""
    cluster = manual(XYZ, RELATION)
    cluster.crash("z")
    cluster.take("y", cluster.nodes["y"].force_release("z", cluster.now))
    cluster.settle(rounds=10)
    cluster.crash("x")
    cluster.stores["x"].wipe()
    cluster.boot("x")
    first = next(i for i, w in enumerate(cluster.wire) if (w.sender, w.to, w.message.TAG) == ("x", "y", "sync"))
    cluster.deliver(first)
    assert cluster.drop(lambda w: (w.sender, w.to, w.message.TAG) == ("y", "x", "state")) == 1  # lost
    cluster.settle(rounds=40)
    assert not cluster.nodes["x"].lost_state and cluster.nodes["x"]._resync.former_stores
    cluster.boot("z", check=True)
    cluster.settle(rounds=5)
    cluster.crash("x")
    cluster.boot("x", check=True)  # z knows x only by its former store: the lineage vouches for the new one
    assert not cluster.nodes["x"].checking_state


def test_a_recovered_peer_learns_the_running_store_before_a_twin_can_teach_it_another(running) -> None:
    """y lost its state and recovered from its peers' answers, which carry their stores: a twin's check afterwards
    is refused by y too, and the running x's next start passes."""
    cluster = running
    cluster.crash("y")
    cluster.stores["y"].wipe()
    cluster.boot("y")
    cluster.settle(rounds=10)
    twin = ReservationNode("x", XYZ, RELATION, MemoryStore())
    with pytest.raises(ForeignStore, match="knows node x by another store"):
        check_against(cluster, twin, peers=("y",))
    cluster.crash("x")
    cluster.boot("x", check=True)
    assert cluster.nodes["x"].held == {"A"} and not cluster.nodes["x"].checking_state


def test_a_held_back_request_s_own_vote_is_on_disk_when_it_leaves(manual) -> None:
    """Lazy held: a grant may leave once the pending record is durable. The held-back request's record was durable
    long before the check passed, so the node's own vote, given as the request leaves, is committed with it: a
    crash after the lazy grant cannot lose it (soak seed 7928, lazy_committee)."""
    from minifab.protocol.config import NodeConfig

    nodes = {n: ReservationNode(n, XYZ, RELATION, MemoryStore(), NodeConfig(lazy_held=True)) for n in XYZ}
    wire = [(n, o) for n, node in nodes.items() for o in [*node.start(0.0), *node.tick(0.0)] if isinstance(o, Send)]
    rid, out = nodes["x"].request(["A"], 0.0)
    assert sends(out) == []
    nodes["x"].flush(0.0)  # the pending record reaches the disk (lazy: flushed while the request is in flight)
    while wire:
        sender, item = wire.pop(0)
        for target in [item.to] if item.to else [p for p in XYZ if p != sender]:
            for o in nodes[target].receive(item.data, sender, 0.0):
                if isinstance(o, Send):
                    wire.append((target, o))
    assert not nodes["x"].checking_state
    assert rid in nodes["x"].store.load().grants, "x's own vote for its request is on disk once the request left"
