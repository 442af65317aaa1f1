from __future__ import annotations

import pytest

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import Grant, Inquire, Relinquish, Request, decode, encode
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Deadlock, Granted, Refused, Released, Send
from minifab.protocol.store import MemoryStore

RELATION = ConflictRelation(["A", "B", "C"], [("A", "B")])
XYZ = ["x", "y", "z"]
LAZY = NodeConfig(lazy_held=True)


def granted(cluster, node):
    return [e for e in cluster.events[node] if isinstance(e, Granted)]


def test_uncontended_grant_costs_two_messages_per_peer(manual) -> None:
    cluster = manual(["a", "b", "c", "d", "e"], RELATION)
    rid = cluster.request("a", {"A"})
    assert cluster.tags() == ["req"] * 4
    cluster.deliver_all()
    assert granted(cluster, "a") == [Granted(rid, frozenset({"A"}))]
    sent = sum(n.counters["sent"] for n in cluster.nodes.values())
    assert sent == 2 * (5 - 1)
    assert cluster.nodes["a"].held == {"A"}


def test_majority_is_enough_and_minority_never_grants(manual) -> None:
    cluster = manual(XYZ, RELATION)
    rid = cluster.request("x", {"A"})
    cluster.drop(lambda w: w.to == "z")  # z is partitioned away
    cluster.deliver_all()
    assert [g.request_id for g in granted(cluster, "x")] == [rid]
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    for _ in range(20):  # x alone (a minority): retransmits forever, never grants
        cluster.drop(lambda w: True)
        cluster.tick_all(0.5)
    assert granted(cluster, "x") == [] and cluster.nodes["x"].held == frozenset()
    assert cluster.nodes["x"].counters["retransmits"] > 0


def test_voter_never_grants_conflicting_requests_and_reports_blockers(manual) -> None:
    cluster = manual(XYZ, RELATION)
    first = cluster.request("x", {"A"})
    cluster.deliver_all()
    second = cluster.request("y", {"B"})
    cluster.deliver_all()
    assert granted(cluster, "y") == []
    snap = cluster.nodes["y"].snapshot()
    assert snap["waiting"][0]["request_id"] == second and snap["waiting"][0]["blocked_by"] == ["x"]
    for node in cluster.nodes.values():
        assert first in node.voter_grants() and second not in node.voter_grants()
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    assert cluster.events["x"][-1] == Released(frozenset({"A"}))
    cluster.deliver_all()
    assert [g.request_id for g in granted(cluster, "y")] == [second]
    assert all(first not in n.voter_grants() for n in cluster.nodes.values())


def test_same_courier_never_conflicts_with_itself(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    cluster.request("x", {"B"})  # moving on from A into the overlapping B while still in A
    cluster.deliver_all()
    assert cluster.nodes["x"].held == {"A", "B"}


def test_duplicate_request_is_idempotent(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    request_wire = cluster.wire[0]
    cluster.deliver_all()
    for _ in range(3):
        out = cluster.nodes[request_wire.to].receive(request_wire.data, "x", cluster.now)
        grants = [decode(o.data) for o in out if isinstance(o, Send)]
        assert len(grants) == 1 and isinstance(grants[0], Grant) and grants[0].grant == 0
    assert cluster.nodes[request_wire.to].counters["votes_granted"] == 1


def test_older_request_makes_younger_partial_grant_yield(manual) -> None:
    cluster = manual(XYZ, RELATION)
    older = cluster.request("x", {"A"})
    younger = cluster.request("y", {"A"})
    # z hears y first and grants it; x's request is then queued at z.
    cluster.wire.sort(key=lambda w: (w.to != "z", w.sender != "y"))
    cluster.deliver()  # y's request reaches z: grant for y
    assert cluster.tags()[-1] == "grant"
    cluster.deliver()  # x's request reaches z: queued, z asks y to yield
    tags = cluster.tags()
    assert "inquire" in tags and "queued" in tags
    cluster.deliver_all()
    cluster.settle(rounds=10)
    assert [g.request_id for g in granted(cluster, "x")] == [older]
    assert cluster.nodes["y"].counters["yielded"] >= 1 or granted(cluster, "y") == []
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.settle(rounds=10)
    assert [g.request_id for g in granted(cluster, "y")] == [younger]


def test_relinquished_vote_is_never_counted_again(manual) -> None:
    cluster = manual(["v", "w", "x", "y", "z"], RELATION)  # quorum 3
    rid = cluster.request("y", {"A"})
    cluster.wire.clear()
    node = cluster.nodes["y"]
    stale = encode(Grant("z", 5, rid, 3))
    node.receive(encode(Inquire("z", 5, rid, 3)), "z", 0.0)  # inquiry overtakes its grant: y gives vote 3 back
    out = node.receive(stale, "z", 0.0)
    replies = [decode(o.data) for o in out if isinstance(o, Send)]
    assert replies == [Relinquish("y", replies[0].lc, node.incarnation, rid, 3)]
    node.receive(encode(Grant("x", 5, rid, 9)), "x", 0.0)
    assert node.held == frozenset()  # own vote + x's; z's vote 3 does not count
    assert node.snapshot()["waiting"][0]["votes"] == ["x", "y"]
    node.receive(encode(Grant("z", 6, rid, 4)), "z", 0.0)  # a fresh vote of z counts
    assert node.held == {"A"}


def test_held_request_answers_inquiry_with_held(manual) -> None:
    cluster = manual(XYZ, RELATION)
    rid = cluster.request("x", {"A"})
    cluster.deliver_all()
    out = cluster.nodes["x"].receive(encode(Inquire("y", 1, rid, 0)), "y", 0.0)
    assert [decode(o.data).TAG for o in out] == ["held"]
    assert cluster.nodes["x"].held == {"A"}


def test_partial_release_shrinks_every_grant(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A", "C"})
    cluster.deliver_all()
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.deliver_all()
    assert cluster.nodes["x"].held == {"C"}
    for node in cluster.nodes.values():
        assert [areas for _, areas in node.voter_grants().values()] == [frozenset({"C"})]
    rid = cluster.request("y", {"B"})
    cluster.deliver_all()
    assert [g.request_id for g in granted(cluster, "y")] == [rid]


def test_withdraw_refuses_and_frees_votes(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    waiting = cluster.request("y", {"A"})
    cluster.deliver_all()
    cluster.take("y", cluster.nodes["y"].withdraw(waiting, cluster.now))
    assert cluster.events["y"][-1] == Refused(waiting, frozenset({"A"}), "withdrawn")
    cluster.settle(rounds=5)
    assert all(not n.snapshot()["voter_queue"] for n in cluster.nodes.values())
    assert cluster.nodes["y"].withdraw(waiting, cluster.now) == []


def test_restart_keeps_holdings_and_voter_grants_and_withdraws_pending(manual) -> None:
    cluster = manual(XYZ, RELATION)
    held = cluster.request("x", {"A"})
    cluster.deliver_all()
    pending = cluster.request("x", {"C"})
    cluster.wire.clear()  # lost before anyone heard it
    assert pending not in cluster.stores["x"].load().own  # its record is written lazily...
    cluster.take("x", cluster.nodes["x"].flush(cluster.now))
    assert cluster.stores["x"].load().own[pending]["state"] == "pending"  # ...or on flush
    votes_before = cluster.nodes["y"].voter_grants()
    cluster.crash("x")
    cluster.crash("y")
    cluster.boot("y")
    assert cluster.nodes["y"].voter_grants() == votes_before
    cluster.boot("x")
    node = cluster.nodes["x"]
    assert node.held == {"A"} and node.incarnation == 2
    assert node.recovering == {pending: frozenset({"C"})}  # kept, maybe held, until the start check ends ...
    cluster.settle(rounds=5)
    assert Refused(pending, frozenset({"C"}), "restarted before the grant; request again") in cluster.events["x"]
    assert node.recovering == {}  # ... which shows that no voter granted it: withdrawn
    blocked = cluster.request("z", {"B"})
    cluster.settle(rounds=5)
    assert granted(cluster, "z") == []  # A is still held by x after both restarts
    cluster.take("x", node.release({"A"}, cluster.now))
    cluster.settle(rounds=5)
    assert [g.request_id for g in granted(cluster, "z")] == [blocked]
    assert held.startswith("x#")


def test_grant_of_a_durable_request_commits_nothing_and_a_crash_recovers_it(manual) -> None:
    """The "held" of a request whose record is on disk is written lazily: the restart asks the voters again, and
    the area (which the courier may physically occupy) is never free for anybody else in between."""
    cluster = manual(XYZ, RELATION, LAZY)
    rid = cluster.request("x", {"A"})
    cluster.take("x", cluster.nodes["x"].flush(cluster.now))  # what NodeRunner does right after sending
    commits = cluster.stores["x"].commits
    cluster.deliver_all()
    assert granted(cluster, "x") == [Granted(rid, frozenset({"A"}))]
    assert cluster.stores["x"].commits == commits  # Granted without waiting for the disk
    assert cluster.stores["x"].load().own[rid]["state"] == "pending"
    cluster.crash("x")
    rival = cluster.request("z", {"B"})
    cluster.settle(rounds=5)
    assert granted(cluster, "z") == []
    cluster.boot("x")
    node = cluster.nodes["x"]
    assert node.held == frozenset() and node.recovering == {rid: frozenset({"A"})}
    cluster.settle(rounds=5)
    assert node.held == {"A"} and node.recovering == {}
    assert granted(cluster, "z") == []
    cluster.take("x", node.release({"A"}, cluster.now))
    cluster.settle(rounds=5)
    assert [g.request_id for g in granted(cluster, "z")] == [rival]


def test_recovery_withdraws_a_request_that_cannot_have_been_held(manual) -> None:
    cluster = manual(XYZ, RELATION, LAZY)
    cluster.request("z", {"B"})
    cluster.deliver_all()
    waiting = cluster.request("x", {"A"})  # conflicts with z's B: queued everywhere
    cluster.take("x", cluster.nodes["x"].flush(cluster.now))
    cluster.deliver_all()
    assert granted(cluster, "x") == []
    cluster.crash("x")
    cluster.boot("x")
    node = cluster.nodes["x"]
    assert node.recovering == {waiting: frozenset({"A"})}
    cluster.settle(rounds=5)
    assert node.recovering == {} and node.held == frozenset()
    assert Refused(waiting, frozenset({"A"}), "restarted before the grant; request again") in cluster.events["x"]
    assert node.counters["recovered_refused"] == 1


def test_recovery_ignores_answers_sent_before_the_crash(manual) -> None:
    """A grant delayed from before the crash may have been given back since (relinquished): only answers to the new
    incarnation count while recovering."""
    cluster = manual(XYZ, RELATION, LAZY)
    rid = cluster.request("x", {"A"})
    cluster.take("x", cluster.nodes["x"].flush(cluster.now))
    old = Grant("y", 50, rid, 0, 1)  # as y would have answered incarnation 1
    cluster.crash("x")
    cluster.boot("x", check=True)
    node = cluster.nodes["x"]
    before = node.counters["ignored_old_answer"]
    cluster.take("x", node.receive(encode(old), "y", cluster.now))
    assert node.counters["ignored_old_answer"] == before + 1 and node.recovering == {rid: frozenset({"A"})}


def test_recovery_of_a_lazy_pending_request_free_area_ends_granted(manual) -> None:
    """Recovering is conservative: a pending request whose area is free is granted (the agent then releases what it
    does not occupy), and a request of the default (not lazy) kind is withdrawn at restart as before."""
    cluster = manual(XYZ, RELATION, LAZY)
    rid = cluster.request("x", {"C"})
    cluster.take("x", cluster.nodes["x"].flush(cluster.now))
    cluster.wire.clear()  # lost before anyone heard it
    cluster.crash("x")
    cluster.boot("x")
    cluster.settle(rounds=5)
    assert Granted(rid, frozenset({"C"})) in cluster.events["x"] and cluster.nodes["x"].held == {"C"}


def test_thrifty_request_asks_a_quorum_first_and_the_rest_on_retransmission(manual) -> None:
    five = ["a", "b", "c", "d", "e"]
    cluster = manual(five, RELATION, NodeConfig(thrifty=True))
    rid = cluster.request("a", {"A"})
    assert sorted(w.to for w in cluster.wire) == ["b", "c"]  # a's own vote + 2 others = a quorum of 3
    cluster.deliver_all()
    assert granted(cluster, "a") == [Granted(rid, frozenset({"A"}))]
    assert cluster.nodes["a"].counters["sent_req"] == 2
    second = cluster.request("a", {"C"})
    targets = sorted(w.to for w in cluster.wire)
    assert len(targets) == 2 and targets != ["b", "c"]  # the choice rotates with the request number
    cluster.drop(lambda w: w.to == targets[0])  # one of them is lost: the others are asked after the timeout
    cluster.deliver_all()
    assert [g.request_id for g in granted(cluster, "a")] == [rid]
    cluster.tick_all(0.06)
    assert sorted(w.to for w in cluster.wire) == sorted(set(five) - {"a", targets[1]})
    cluster.deliver_all()
    assert [g.request_id for g in granted(cluster, "a")] == [rid, second]


def test_lost_messages_are_retransmitted(manual) -> None:
    cluster = manual(XYZ, RELATION)
    rid = cluster.request("x", {"A"})
    cluster.wire.clear()
    assert cluster.nodes["x"].next_deadline() == pytest.approx(0.05)
    cluster.tick_all(0.05)
    assert cluster.tags() == ["req", "req"]
    cluster.deliver_all()
    assert [g.request_id for g in granted(cluster, "x")] == [rid]
    assert cluster.nodes["x"].next_deadline() is None


def test_release_is_retransmitted_until_every_voter_acks(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.drop(lambda w: w.to == "z")
    cluster.deliver_all()
    assert cluster.nodes["x"].snapshot()["releasing"]
    cluster.settle(rounds=5)
    assert not cluster.nodes["x"].snapshot()["releasing"] and not cluster.nodes["z"].voter_grants()


def test_late_duplicate_request_after_release_is_not_granted(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    late = next(w for w in cluster.wire if w.to == "z")
    cluster.deliver_all()
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.deliver_all()
    out = cluster.nodes["z"].receive(late.data, "x", cluster.now)
    assert [decode(o.data).TAG for o in out] == ["queued"]  # "not granted here" (a recovering request learns it)
    assert decode(out[0].data).blockers == () and not cluster.nodes["z"].voter_grants()


def test_malformed_and_forged_input_is_counted_and_changes_nothing(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    node = cluster.nodes["y"]
    before = node.snapshot()
    forged = encode(Request("x", 1, 1, 9, 1, frozenset({"B"}), 0))
    for data, sender in [(b"\x00junk", "x"), (b'{"v":99}', "x"), (forged, "z"), (forged, "intruder")]:
        assert node.receive(data, sender, 1.0) == []
    after = node.snapshot()
    assert after["counters"]["malformed"] == 3 and after["counters"]["unknown_sender"] == 1
    before.pop("counters"), after.pop("counters")
    assert after == before


def test_invalid_requests_are_refused_with_a_reason(manual) -> None:
    cluster = manual(XYZ, RELATION)
    node = cluster.nodes["x"]
    rid, out = node.request([], 0.0)
    assert out == [Refused(rid, frozenset(), "empty request: name at least one area")]
    rid, out = node.request(["Z"], 0.0)
    assert isinstance(out[0], Refused) and "unknown area 'Z'" in out[0].reason
    rid2, _ = node.request(["A"], 0.0)
    assert rid2 != rid  # ids are never reused


def test_construction_and_lifecycle_errors() -> None:
    with pytest.raises(ProtocolError, match="not in the roster"):
        ReservationNode("q", XYZ, RELATION, MemoryStore())
    with pytest.raises(ProtocolError, match="appears twice"):
        ReservationNode("x", ["x", "x"], RELATION, MemoryStore())
    node = ReservationNode("x", XYZ, RELATION, MemoryStore())
    with pytest.raises(ProtocolError, match="start"):
        node.request(["A"], 0.0)
    node.start(0.0)
    with pytest.raises(ProtocolError, match="already started"):
        node.start(0.0)
    with pytest.raises(ProtocolError, match="not in the roster"):
        node.force_release("nobody", 0.0)


def test_single_node_roster_grants_locally() -> None:
    node = ReservationNode("solo", ["solo"], RELATION, MemoryStore())
    node.start(0.0)
    rid, out = node.request(["A"], 0.0)
    assert out == [Granted(rid, frozenset({"A"}))]
    assert node.release(["A"], 0.0) == [Released(frozenset({"A"}))]
    assert node.snapshot()["voter_grants"] == [] and node.next_deadline() is None


def test_force_release_frees_a_removed_couriers_areas(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    cluster.crash("x")  # x is taken off the platen for good
    blocked = cluster.request("y", {"A"})
    cluster.settle(rounds=3)
    assert granted(cluster, "y") == []
    cluster.take("z", cluster.nodes["z"].force_release("x", cluster.now))
    cluster.settle(rounds=10)
    assert [g.request_id for g in granted(cluster, "y")] == [blocked]
    assert cluster.nodes["z"].next_deadline() is None or cluster.nodes["z"].snapshot()["waiting"] == []


def test_force_released_courier_learns_it_on_restart(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    cluster.take("y", cluster.nodes["y"].force_release("x", cluster.now))
    cluster.deliver_all()
    assert Released(frozenset({"A"})) in cluster.events["x"] and cluster.nodes["x"].held == frozenset()
    rid = cluster.request("x", {"A"})  # a new incarnation may request again
    cluster.deliver_all()
    assert granted(cluster, "x")[-1].request_id == rid


def test_hold_and_wait_deadlock_is_reported_with_the_youngest_as_yielder(manual) -> None:
    relation = ConflictRelation(["P", "Q"])
    cluster = manual(XYZ, relation, NodeConfig(deadlock_after=0.2))
    cluster.request("x", {"P"})
    cluster.deliver_all()
    cluster.request("y", {"Q"})
    cluster.deliver_all()
    first = cluster.request("x", {"Q"})  # x holds P, waits for Q
    cluster.deliver_all()
    second = cluster.request("y", {"P"})  # y holds Q, waits for P: a cycle, y's request is the youngest
    cluster.settle(rounds=20)
    reports = [e for n in XYZ for e in cluster.events[n] if isinstance(e, Deadlock)]
    assert reports, "deadlock not detected"
    assert {r.yielder for r in reports} == {"y"} and {r.request_id for r in reports} == {second}
    assert set(reports[0].cycle) == {"x", "y"}
    cluster.take("y", cluster.nodes["y"].withdraw(second, cluster.now))
    cluster.take("y", cluster.nodes["y"].release({"Q"}, cluster.now))
    cluster.settle(rounds=10)
    assert granted(cluster, "x")[-1].request_id == first


def test_peer_liveliness_is_telemetry_and_speeds_retransmission(manual) -> None:
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.wire.clear()
    node = cluster.nodes["x"]
    assert node.peer_liveliness("y", False, 0.01) == []
    out = node.peer_liveliness("y", True, 0.02)
    assert [o.to for o in out if isinstance(o, Send)] == ["y"]
    assert node.held == frozenset() and node.snapshot()["peers_alive"] == {"y": True}
    assert node.peer_liveliness("stranger", True, 0.03) == []


def test_snapshot_is_json_able(manual) -> None:
    import json

    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.deliver_all()
    cluster.request("y", {"A"})
    cluster.deliver_all()
    for node in cluster.nodes.values():
        snap = json.loads(json.dumps(node.snapshot()))
        assert {"node", "held", "waiting", "voter_grants", "counters"} <= set(snap)


def test_sqlite_backed_node_restores_votes_and_holdings(tmp_path) -> None:
    from minifab.protocol.store import SqliteStore

    stores = {n: SqliteStore(tmp_path / f"{n}.sqlite") for n in XYZ}
    nodes = {n: ReservationNode(n, XYZ, RELATION, stores[n]) for n in XYZ}
    for node in nodes.values():
        node.start(0.0)
    rid, out = nodes["x"].request(["A"], 0.0)
    for target in ("y", "z"):
        for reply in nodes[target].receive(out[0].data, "x", 0.0):
            nodes["x"].receive(reply.data, target, 0.0)
    assert nodes["x"].held == {"A"}
    for n in XYZ:
        stores[n].close()
    reopened = {n: ReservationNode(n, XYZ, RELATION, SqliteStore(tmp_path / f"{n}.sqlite")) for n in XYZ}
    started = {n: node.start(1.0) for n, node in reopened.items()}
    assert reopened["x"].held == {"A"} and reopened["x"].incarnation == 2
    assert all(rid in node.voter_grants() for node in reopened.values())
    assert all(node.checking_state for node in reopened.values())  # each abstains until its peers answered
    first = [decode(o.data) for n in ("y", "z") for o in started[n]]
    # nothing before the check: no vote, and not even the release of the last reserved, never persisted request id
    # (a ghost: released once the check shows no rollback hides it)
    assert first == []
    wire = [(n, o) for n, outs in started.items() for o in outs if isinstance(o, Send)]
    ticked = {n: node.tick(1.0) for n, node in reopened.items()}  # the start check's Sync leaves with the first tick
    assert all({decode(o.data).TAG for o in out} == {"sync"} for out in ticked.values())
    wire += [(n, o) for n, out in ticked.items() for o in out if isinstance(o, Send)]
    echoed = []
    while wire:
        sender, item = wire.pop(0)
        for target in ([item.to] if item.to else [p for p in XYZ if p != sender]):
            message = decode(item.data)
            if sender in ("y", "z") and message.TAG == "grant":
                echoed.append(message)
            replies = reopened[target].receive(item.data, sender, 1.0)
            wire += [(target, o) for o in replies if isinstance(o, Send)]
    assert not any(node.checking_state or node.lost_state for node in reopened.values())
    assert [m.rid for m in echoed] == [rid, rid]  # the reconciliation echo, once the check passed
    for node in reopened.values():
        node.store.close()


class FailingStore(MemoryStore):
    def apply(self, batch) -> None:
        if batch:
            raise OSError("disk full")


def test_no_output_escapes_an_uncommitted_event() -> None:
    node = ReservationNode("x", XYZ, RELATION, MemoryStore())
    node.start(0.0)
    node.store = FailingStore()
    _, out = node.request(["A"], 0.0)  # only a Request leaves: its record's commit is deferred
    assert {decode(o.data).TAG for o in out} == {"req"}
    with pytest.raises(OSError, match="disk full"):  # a vote for y must be on disk before it leaves: it fails
        node.receive(encode(Request("y", 1, 1, 0, 1, frozenset({"C"}), 0)), "y", 0.0)
    with pytest.raises(ProtocolError, match="store failure"):
        node.tick(1.0)


# ------------------------------------------------------------------------------------------------ committee
ROSTER5 = ["a", "b", "c", "d", "e"]
COMMITTEE = ("b", "c", "d")


def test_committee_of_voters_grants_a_non_voter_with_two_messages_per_voter(manual) -> None:
    cluster = manual(ROSTER5, RELATION, NodeConfig(voters=COMMITTEE))
    # the committee's occupancy views to the nodes outside it (a, e) are planning only: counted apart
    assert sorted(w.to for w in cluster.wire if w.message.TAG == "view") == ["a"] * 3 + ["e"] * 3
    cluster.wire.clear()
    rid = cluster.request("a", {"A"})  # a is not a voter
    assert sorted(w.to for w in cluster.wire) == list(COMMITTEE)  # only the committee hears the request
    cluster.deliver_all()
    assert granted(cluster, "a") == [Granted(rid, frozenset({"A"}))]
    protocol = sum(n.counters["sent"] - n.counters["sent_view"] for n in cluster.nodes.values())
    assert protocol == 2 * len(COMMITTEE)
    assert cluster.nodes["a"].quorum == 2 and cluster.nodes["a"].voter_grants() == {}
    rid_b = cluster.request("b", {"C"})  # a voter requests: its own vote is local
    cluster.deliver_all()
    assert granted(cluster, "b")[-1].request_id == rid_b
    cluster.take("a", cluster.nodes["a"].release({"A"}, cluster.now))
    cluster.deliver_all()
    assert all(rid not in cluster.nodes[v].voter_grants() for v in COMMITTEE)
    assert cluster.nodes["a"].snapshot()["releasing"] == []  # every voter acknowledged, non-voters not needed


def test_committee_minority_never_grants_even_with_every_non_voter_connected(manual) -> None:
    cluster = manual(ROSTER5, RELATION, NodeConfig(voters=COMMITTEE))
    cluster.request("a", {"A"})
    for _ in range(20):
        cluster.drop(lambda w: w.to in ("c", "d") or w.sender in ("c", "d"))  # only voter b is reachable
        cluster.deliver_all()
        cluster.tick_all(0.5)
    assert granted(cluster, "a") == [] and cluster.nodes["a"].held == frozenset()


def test_votes_of_non_voters_are_never_counted(manual) -> None:
    cluster = manual(ROSTER5, RELATION, NodeConfig(voters=COMMITTEE))
    rid = cluster.request("a", {"A"})
    cluster.wire.clear()
    node = cluster.nodes["a"]
    for fake in ("e", "b"):  # e is not in the committee; one real vote of b is not a majority either
        node.receive(encode(Grant(fake, 1, rid, 0)), fake, cluster.now)
    assert node.held == frozenset() and node.counters["ignored_not_a_voter"] == 1
    out = cluster.nodes["e"].receive(encode(Request("a", 1, 1, 0, 1, frozenset({"A"}), 0)), "a", cluster.now)
    assert out == [] and cluster.nodes["e"].counters["ignored_not_a_voter"] == 1  # a non-voter never votes


def test_voters_argument_and_committee_validation() -> None:
    node = ReservationNode("a", ROSTER5, RELATION, MemoryStore(), voters=["c", "b", "d"])
    assert node.voters == COMMITTEE and node.quorum == 2 and not node.is_voter
    with pytest.raises(ProtocolError, match="not in the roster"):
        ReservationNode("a", ROSTER5, RELATION, MemoryStore(), NodeConfig(voters=("b", "zz")))
    with pytest.raises(ProtocolError, match="at least one"):
        ReservationNode("a", ROSTER5, RELATION, MemoryStore(), voters=[])
    with pytest.raises(ProtocolError, match="not one string"):
        ReservationNode("a", ROSTER5, RELATION, MemoryStore(), voters="bcd")


# ---------------------------------------------------------------------------------------- probes, timeouts
def test_waiting_without_holding_never_probes(manual) -> None:
    """Many couriers waiting for one area, none holding while it waits: no deadlock is possible, no probe sent."""
    roster = [f"p{i}" for i in range(7)]
    cluster = manual(roster, ConflictRelation(["X"]), NodeConfig(deadlock_after=0.1))
    cluster.request("p0", {"X"})
    cluster.deliver_all()
    for name in roster[1:]:
        cluster.request(name, {"X"})
    cluster.settle(rounds=40)
    assert sum(n.counters["sent_probe"] for n in cluster.nodes.values()) == 0
    assert [e for n in roster for e in cluster.events[n] if isinstance(e, Deadlock)] == []


def test_retransmission_timeout_adapts_to_the_round_trip(manual) -> None:
    cluster = manual(XYZ, ConflictRelation(["A", "B"]))
    node = cluster.nodes["x"]
    assert node.snapshot()["retransmit_timeout_s"] == pytest.approx(0.05)
    for _ in range(5):  # every answer takes 0.2 s to come back
        cluster.request("x", {"A"})
        for _ in range(len(cluster.wire)):
            cluster.deliver()  # requests reach the voters
        cluster.now += 0.2
        cluster.deliver_all()
        cluster.take("x", node.release({"A"}, cluster.now))
        cluster.now += 0.2
        cluster.deliver_all()
    timeout = node.snapshot()["retransmit_timeout_s"]
    assert 0.2 <= timeout <= NodeConfig().max_backoff
    cluster.request("x", {"B"})
    cluster.wire.clear()
    cluster.tick_all(0.19)
    assert cluster.wire == []  # no early retransmission under a slow round trip
    fixed = ReservationNode("q", ["q"], RELATION, MemoryStore(), NodeConfig(adaptive_retransmit=False))
    assert fixed.snapshot()["retransmit_timeout_s"] == NodeConfig().retransmit_after


def test_request_lost_before_persisting_is_released_at_restart(manual) -> None:
    """The own record of a pending request is written lazily: a crash before that loses it. A ghost that no quorum
    granted is released everywhere; this one was granted by y and z — a quorum — which a rolled-back store could
    also show for a request it held, so the start check holds it again (the courier then releases what it does not
    occupy)."""
    cluster = manual(XYZ, RELATION)
    rid = cluster.request("x", {"A"})
    assert rid not in cluster.stores["x"].load().own  # not yet on disk: the Request left without a commit
    assert rid in cluster.nodes["x"].voter_grants()  # nor x's own vote for it (no message depends on it)
    for _ in range(2):
        cluster.deliver()  # y and z grant; the grants are lost with x
    cluster.crash("x")
    assert all(rid in cluster.nodes[v].voter_grants() for v in ("y", "z"))
    cluster.boot("x")
    assert rid in cluster.nodes["x"].ghost_requests and cluster.nodes["x"].held == frozenset()
    cluster.settle(rounds=5)
    assert Granted(rid, frozenset({"A"})) in cluster.events["x"]
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.settle(rounds=5)
    assert all(cluster.nodes[v].voter_grants() == {} for v in XYZ)
    rid2 = cluster.request("x", {"A"})
    assert rid2 != rid and int(rid2.rpartition("#")[2]) > int(rid.rpartition("#")[2])  # ids never reused
    cluster.deliver_all()
    assert granted(cluster, "x")[-1].request_id == rid2
    assert cluster.stores["x"].load().own[rid2]["state"] == "held"  # held is on disk before Granted
