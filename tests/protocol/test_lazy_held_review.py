"""Review of ``NodeConfig(lazy_held=True)`` (docs/protocol.md "Lazy held"): adversarial, deterministic tests.

Hand-driven clusters (the ``manual`` fixture: we pick which message is delivered when, drop, crash and boot) and
seeded simulations (`protocol.soak.run_seed`) with lazy held. Passing tests document properties that hold; the
tests named after a bug are violations this review found, fixed since (their docstrings give the event sequence).
"""

from __future__ import annotations

import pytest

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.messages import Queued, encode
from minifab.protocol.outputs import Granted, Refused
from minifab.protocol.simnet import NetConfig
from minifab.protocol.soak import ScenarioConfig, WorkloadConfig, run_seed

X = ConflictRelation(["x", "y"])  # two independent areas
AB = ConflictRelation(["A", "B", "C"], [("A", "B")])
COMMITTEE = NodeConfig(lazy_held=True, voters=("u", "v", "w"))  # couriers p, q do not vote
LAZY = NodeConfig(lazy_held=True)
RESTARTED = "restarted before the grant; request again"


# --------------------------------------------------------------------------------------------------- helpers
def pick(cluster, sender: str, to: str, tag: str, inc: int | None = None):
    """Deliver the first message ``sender -> to`` of type ``tag`` (and, if given, with ``inc``) still on the wire."""
    for index, wire in enumerate(cluster.wire):
        kind = wire.message.TAG
        if (wire.sender, wire.to, kind) == (sender, to, tag) and inc in (None, getattr(wire.message, "inc", None)):
            return cluster.deliver(index)
    seen = [(w.sender, w.to, w.message.TAG) for w in cluster.wire]
    raise AssertionError(f"no {tag} {sender}->{to} on the wire: {seen}")


def granted(cluster, node: str) -> list[Granted]:
    return [e for e in cluster.events[node] if isinstance(e, Granted)]


def refused(cluster, node: str) -> list[Refused]:
    return [e for e in cluster.events[node] if isinstance(e, Refused)]


def flush(cluster, node: str) -> None:
    """What `NodeRunner.submit` does right after sending a request with lazy held."""
    cluster.take(node, cluster.nodes[node].flush(cluster.now))


def conflicting_holders(cluster, relation: ConflictRelation, physical: dict[str, frozenset[str]]) -> list[tuple]:
    """Pairs of distinct couriers whose holdings conflict; ``physical`` adds areas a crashed or recovering courier
    physically occupies (invariants 1 and 2)."""
    holdings = {n: node.held for n, node in cluster.nodes.items()}
    for n, areas in physical.items():
        holdings[n] = holdings.get(n, frozenset()) | areas
    names = sorted(holdings)
    return [
        (a, b)
        for i, a in enumerate(names)
        for b in names[i + 1 :]
        if holdings[a] and holdings[b] and relation.sets_conflict(holdings[a], holdings[b])
    ]


def voter_conflicts(cluster, relation: ConflictRelation) -> list[tuple]:
    """Invariant 3: a voter granting conflicting requests of two different couriers."""
    found = []
    for name, node in cluster.nodes.items():
        grants = list(node.voter_grants().items())
        for i, (rid_a, (courier_a, areas_a)) in enumerate(grants):
            for rid_b, (courier_b, areas_b) in grants[i + 1 :]:
                if courier_a != courier_b and relation.sets_conflict(areas_a, areas_b):
                    found.append((name, rid_a, rid_b))
    return found


# ------------------------------------------------------------------------ violations found (fixed since)
def test_stale_relinquish_from_before_the_crash_takes_back_a_vote_counted_by_the_recovery(manual) -> None:
    """Invariant 1 broken: two couriers hold x.

    Voters u, v, w (quorum 2); couriers p (older request) and q (lazy, record flushed).
      1. v grants q#0 (vote g); u grants p#0; u queues q#0.
      2. p#0 reaches v: v asks q to yield (Inquire g). q, pending, gives g back: Relinquish(inc=1, g) -- delayed.
      3. q crashes, restarts (inc 2): q#0 is recovered, Request(inc=2) to u, v, w.
      4. v still has g: Grant(g, inc echo 2); w grants: Grant(inc echo 2). q counts v and w: Granted(q#0), holds x.
      5. The delayed Relinquish(inc=1, g) reaches v: `_on_relinquish` sees ballot.grant == g and deletes the vote
         q just counted, then grants p#0. p counts u and v: Granted(p#0). Both p and q hold x.
    The `inc` echo protects the requester against old *grants* but nothing protects the voter against an old
    *relinquish*: before lazy held, the old incarnation's pending requests were withdrawn at restart, so a late
    relinquish was harmless. Fix: a voter ignores a `Relinquish` whose ``inc`` is older than the requester's
    incarnation it answered in (persist the incarnation on the ballot when a newer `Request` for it arrives, e.g.
    ``granted.inc = msg.inc; put_grant`` in `_on_request`, and in `_on_relinquish` return when
    ``msg.inc < ballot.inc``; comparing with `_max_inc` alone is not enough across a voter restart, since
    `_max_inc` is rebuilt from the grant records' ``inc``)."""
    cluster = manual(["p", "q", "u", "v", "w"], X, COMMITTEE)
    p_rid = cluster.request("p", {"x"})
    q_rid = cluster.request("q", {"x"})
    flush(cluster, "q")
    pick(cluster, "q", "v", "req")  # v grants q#0
    pick(cluster, "p", "u", "req")  # u grants p#0
    pick(cluster, "q", "u", "req")  # u queues q#0
    pick(cluster, "p", "v", "req")  # v: p#0 is older, Inquire to q
    pick(cluster, "v", "q", "grant")
    pick(cluster, "v", "q", "inquire")  # q relinquishes: Relinquish(inc=1) stays in flight
    assert [w.message.TAG for w in cluster.wire if w.sender == "q" and w.to == "v"] == ["relinquish"]
    cluster.crash("q")
    cluster.boot("q", check=True)
    assert cluster.nodes["q"].recovering == {q_rid: frozenset({"x"})}
    pick(cluster, "q", "v", "req", inc=2)
    pick(cluster, "q", "w", "req", inc=2)
    pick(cluster, "v", "q", "grant")
    pick(cluster, "w", "q", "grant")
    assert granted(cluster, "q") == [Granted(q_rid, frozenset({"x"}))]
    pick(cluster, "q", "v", "relinquish", inc=1)  # the delayed one, from the dead incarnation
    pick(cluster, "u", "p", "grant")
    if any(w.sender == "v" and w.to == "p" and w.message.TAG == "grant" for w in cluster.wire):
        pick(cluster, "v", "p", "grant")
    assert conflicting_holders(cluster, X, {}) == [], f"{p_rid} and {q_rid} both hold x"
    assert granted(cluster, "p") == []
    assert p_rid not in {rid for rid, _ in cluster.nodes["v"].voter_grants().items()}


def test_stale_relinquish_after_the_voter_restarted_too(manual) -> None:
    """As above, and v restarts after answering the new incarnation: v rebuilds `_max_inc[q]` from its grant record,
    whose ``inc`` is still 1, so a fix comparing ``msg.inc`` with `_max_inc` would apply the old Relinquish. p's
    retransmitted request waits at v (v inquires, q answers Held), the Relinquish(inc=1) arrives, v deletes the vote
    q counted and grants p: both hold x. The ballot must carry (durably) the newest incarnation it answered."""
    cluster = manual(["p", "q", "u", "v", "w"], X, COMMITTEE)
    cluster.request("p", {"x"})
    cluster.request("q", {"x"})
    flush(cluster, "q")
    pick(cluster, "q", "v", "req")
    pick(cluster, "p", "u", "req")
    pick(cluster, "q", "u", "req")
    pick(cluster, "p", "v", "req")
    pick(cluster, "v", "q", "grant")
    pick(cluster, "v", "q", "inquire")
    cluster.crash("q")
    cluster.boot("q", check=True)
    pick(cluster, "q", "v", "req", inc=2)
    pick(cluster, "q", "w", "req", inc=2)
    pick(cluster, "v", "q", "grant")
    pick(cluster, "w", "q", "grant")
    assert cluster.nodes["q"].held == {"x"}
    delayed = [w for w in cluster.wire if w.to == "v" and w.message.TAG == "relinquish"]
    cluster.crash("v")
    cluster.boot("v", check=True)
    cluster.wire.extend(delayed)  # still in flight
    cluster.tick_all(1.5)  # p retransmits
    pick(cluster, "p", "v", "req")
    pick(cluster, "q", "v", "relinquish", inc=1)
    pick(cluster, "u", "p", "grant")
    for _ in [w for w in cluster.wire if w.sender == "v" and w.to == "p" and w.message.TAG == "grant"]:
        pick(cluster, "v", "p", "grant")
    assert conflicting_holders(cluster, X, {}) == []


def test_simulator_finds_the_stale_relinquish() -> None:
    """Random run: lazy held, 12 crashes/s with 0.5–10 ms downtime, 1–400 ms delays, 30 % duplicates, 1–2 areas
    that mostly conflict. Seed 251: n2 (incarnation 3) and n0 hold conflicting areas at t=0.773; just before, voter n3
    applied a Relinquish of n2#0 sent by n2's incarnation 1 while it knew incarnation 3. With the fix above applied
    (as a patch of `_on_relinquish` ignoring ``msg.inc < _max_inc[sender]``) the seed is clean."""
    result = run_seed(251, STALE_RELINQUISH_HUNT)
    assert result.violations == []


def test_withdraw_of_a_recovering_request_is_refused(manual) -> None:
    """Found by this review, fixed: `withdraw` treated a recovering request as an ordinary pending one (Refused
    "withdrawn" and a full release), although the courier may physically be inside its areas; the agents layer may
    call it (a `Deadlock` naming the recovering request as yielder, or `WithdrawRequest` falling back to
    `pending_requests()`). Now `withdraw` is a no-op for it and `pending_requests` leaves it out."""
    cluster = manual(["x", "y", "z"], AB, LAZY)
    rid = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.deliver_all()
    assert granted(cluster, "x") == [Granted(rid, frozenset({"A"}))]  # the courier moves into A
    cluster.crash("x")
    cluster.boot("x", check=True)
    node = cluster.nodes["x"]
    assert node.recovering == {rid: frozenset({"A"})}
    assert rid not in node.pending_requests()
    assert node.withdraw(rid, cluster.now) == []
    rival = cluster.request("z", {"B"})
    cluster.settle(rounds=10)
    assert granted(cluster, "z") == [], f"z got B next to x's physically occupied A ({rival})"


# ------------------------------------------------------------------------------------------ properties that hold
def test_relinquish_delivered_before_the_restart_is_harmless(manual) -> None:
    """Same as the stale-relinquish case, but the relinquish arrives before the crash: v re-grants p, the recovery
    of q#0 counts only fresh votes and ends withdrawn; nobody ever shares x."""
    cluster = manual(["p", "q", "u", "v", "w"], X, COMMITTEE)
    p_rid = cluster.request("p", {"x"})
    q_rid = cluster.request("q", {"x"})
    flush(cluster, "q")
    pick(cluster, "q", "v", "req")
    pick(cluster, "p", "u", "req")
    pick(cluster, "q", "u", "req")
    pick(cluster, "p", "v", "req")
    pick(cluster, "v", "q", "grant")
    pick(cluster, "v", "q", "inquire")
    pick(cluster, "q", "v", "relinquish")
    cluster.crash("q")
    cluster.boot("q", check=True)
    for _ in range(40):
        cluster.deliver_all()
        assert conflicting_holders(cluster, X, {}) == [] and voter_conflicts(cluster, X) == []
        cluster.tick_all(0.05)
    assert [g.request_id for g in granted(cluster, "p")] == [p_rid]
    assert Refused(q_rid, frozenset({"x"}), RESTARTED) in refused(cluster, "q")


def test_old_queued_answers_do_not_withdraw_a_request_held_before_the_crash(manual) -> None:
    """q#0 is held (votes of v and w) when q crashes; "queued" answers u and v sent to incarnation 1, delayed, arrive
    after the restart: without the ``inc`` echo they would be 2 > K - quorum denials. They are ignored."""
    cluster = manual(["p", "q", "u", "v", "w"], X, COMMITTEE)
    p_rid = cluster.request("p", {"x"})
    cluster.deliver_all()
    assert granted(cluster, "p") == [Granted(p_rid, frozenset({"x"}))]
    q_rid = cluster.request("q", {"x"})
    flush(cluster, "q")
    for voter in ("u", "v", "w"):
        pick(cluster, "q", voter, "req")  # u and v queue (p holds), w: queued too
    cluster.take("p", cluster.nodes["p"].release({"x"}, cluster.now))
    for voter in ("u", "v", "w"):
        pick(cluster, "p", voter, "release")
    # u, v, w now grant q#0; q hears v and w first, the queued answers are still in flight.
    pick(cluster, "v", "q", "grant")
    pick(cluster, "w", "q", "grant")
    assert granted(cluster, "q") == [Granted(q_rid, frozenset({"x"}))]
    assert cluster.stores["q"].load().own[q_rid]["state"] == "pending"  # "held" not on disk yet
    cluster.crash("q")  # drops what was addressed to q: re-inject the old "queued" answers as delayed copies
    cluster.boot("q", check=True)
    node = cluster.nodes["q"]
    for voter in ("u", "v"):
        old = Queued(voter, 99, q_rid, (), 1)
        cluster.take("q", node.receive(encode(old), voter, cluster.now))
    assert node.counters["ignored_old_answer"] == 2 and node.recovering == {q_rid: frozenset({"x"})}
    rival = cluster.request("p", {"x"})
    for _ in range(20):
        cluster.deliver_all()
        assert conflicting_holders(cluster, X, {"q": frozenset({"x"})}) == []
        cluster.tick_all(0.05)
    assert node.held == {"x"} and node.recovering == {} and refused(cluster, "q") == []
    assert granted(cluster, "p") == [Granted(p_rid, frozenset({"x"}))]  # only the first one, not `rival`
    assert rival in cluster.nodes["p"].pending_requests()


def test_old_grant_of_a_relinquished_vote_is_not_counted(manual) -> None:
    """Before the crash q gave v's vote g back (delivered); v's Grant(g) delayed from before arrives after the
    restart, before v's answer to the new incarnation: ignored, so q#0 is not held on a vote v no longer gives."""
    cluster = manual(["p", "q", "u", "v", "w"], X, COMMITTEE)
    cluster.request("p", {"x"})
    cluster.request("q", {"x"})
    flush(cluster, "q")
    pick(cluster, "q", "v", "req")  # v grants g to q#0 (Grant stays on the wire: "delayed")
    pick(cluster, "p", "u", "req")
    pick(cluster, "p", "v", "req")  # v asks q to yield
    grant_g = next(w for w in cluster.wire if w.sender == "v" and w.to == "q" and w.message.TAG == "grant")
    pick(cluster, "v", "q", "inquire")
    pick(cluster, "q", "v", "relinquish")  # v takes g back and grants p#0
    cluster.crash("q")
    cluster.boot("q", check=True)
    node = cluster.nodes["q"]
    cluster.take("q", node.receive(grant_g.data, "v", cluster.now))  # the old copy of Grant(g)
    pick(cluster, "q", "w", "req", inc=2)
    pick(cluster, "w", "q", "grant")  # one fresh vote: no quorum with the stale one ignored
    assert node.held == frozenset() and node.counters["ignored_old_answer"] >= 1
    for _ in range(20):
        cluster.deliver_all()
        assert conflicting_holders(cluster, X, {}) == [] and voter_conflicts(cluster, X) == []
        cluster.tick_all(0.05)


def test_requester_voter_and_another_voter_crash_together(manual) -> None:
    """Committee x, y, z; x requests (lazy), is granted by its own vote and y's, holds A; x and y crash together.
    p's conflicting B must wait (z alone has not granted x, the others are down), and the restarts re-hold A."""
    cluster = manual(["p", "x", "y", "z"], AB, NodeConfig(lazy_held=True, voters=("x", "y", "z")))
    rid = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.drop(lambda w: w.to == "z")  # z never heard of it
    cluster.deliver_all()
    assert granted(cluster, "x") == [Granted(rid, frozenset({"A"}))]
    cluster.crash("x")
    cluster.crash("y")
    rival = cluster.request("p", {"B"})
    for _ in range(10):
        cluster.deliver_all()
        cluster.tick_all(0.05)
    assert granted(cluster, "p") == []
    cluster.boot("y")  # its start check waits for x (down): y abstains meanwhile
    for _ in range(10):
        cluster.deliver_all()
        assert conflicting_holders(cluster, AB, {"x": frozenset({"A"})}) == []
        cluster.tick_all(0.05)
    cluster.boot("x", check=True)
    for _ in range(20):
        cluster.deliver_all()
        assert conflicting_holders(cluster, AB, {"x": frozenset({"A"})}) == [] and voter_conflicts(cluster, AB) == []
        cluster.tick_all(0.05)
    assert cluster.nodes["x"].held == {"A"} and refused(cluster, "x") == []
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.settle(rounds=10)
    assert [g.request_id for g in granted(cluster, "p")] == [rival]


def test_repeated_crashes_during_recovery_with_answers_of_every_incarnation(manual) -> None:
    """x holds A lazily, then crashes three times while recovering; answers of every incarnation are kept and
    delivered at the end in reverse order. A is never free for z, and x ends holding A."""
    cluster = manual(["x", "y", "z"], AB, LAZY)
    rid = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.deliver_all()
    assert cluster.nodes["x"].held == {"A"}
    rival = cluster.request("z", {"B"})
    late = []
    for _ in range(3):
        cluster.crash("x")
        cluster.boot("x", check=True)
        assert cluster.nodes["x"].recovering == {rid: frozenset({"A"})}
        for voter in ("y", "z"):
            pick(cluster, "x", voter, "req")
        late.extend(w for w in cluster.wire if w.to == "x")  # answers addressed to this incarnation
        cluster.wire = [w for w in cluster.wire if w.to != "x"]
    node = cluster.nodes["x"]
    for wire in reversed(late):
        cluster.take("x", node.receive(wire.data, wire.sender, cluster.now))
        assert conflicting_holders(cluster, AB, {"x": frozenset({"A"})}) == []
    for _ in range(20):
        cluster.deliver_all()
        assert conflicting_holders(cluster, AB, {"x": frozenset({"A"})}) == [] and voter_conflicts(cluster, AB) == []
        cluster.tick_all(0.05)
    assert node.held == {"A"} and node.recovering == {} and refused(cluster, "x") == []
    assert rival not in {g.request_id for g in granted(cluster, "z")}


def test_partial_release_before_the_crash_is_durable(manual) -> None:
    """A lazily held request, then a partial release (keep): the release commits the held state with it, so the
    restart keeps exactly the kept area held (no recovery), and the released one is free."""
    cluster = manual(["x", "y", "z"], ConflictRelation(["A", "B", "C"]), LAZY)
    rid = cluster.request("x", {"A", "C"})
    flush(cluster, "x")
    cluster.deliver_all()
    assert cluster.stores["x"].load().own[rid]["state"] == "pending"
    cluster.take("x", cluster.nodes["x"].release({"C"}, cluster.now))
    assert cluster.stores["x"].load().own[rid] == {
        "seq": 0, "ts": 1, "areas": ["A", "C"], "state": "held", "keep": ["A"], "lazy": True
    }
    cluster.crash("x")
    cluster.boot("x", check=True)
    assert cluster.nodes["x"].held == {"A"} and cluster.nodes["x"].recovering == {}
    other = cluster.request("z", {"C"})
    blocked = cluster.request("y", {"A"})
    cluster.settle(rounds=10)
    assert [g.request_id for g in granted(cluster, "z")] == [other]
    assert granted(cluster, "y") == [] and blocked in cluster.nodes["y"].pending_requests()


def test_deferred_held_is_committed_with_the_next_request(manual) -> None:
    """Hold-and-wait: A held lazily, then a request for C: the flush after it commits A's "held"; a crash then
    restores A as held at once (no recovery needed) and recovers only the new request."""
    cluster = manual(["x", "y", "z"], AB, LAZY)
    first = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.deliver_all()
    cluster.request("z", {"C"})
    cluster.deliver_all()
    second = cluster.request("x", {"C"})
    flush(cluster, "x")
    own = cluster.stores["x"].load().own
    assert own[first]["state"] == "held" and own[second]["state"] == "pending"
    cluster.crash("x")
    cluster.boot("x", check=True)
    assert cluster.nodes["x"].held == {"A"} and set(cluster.nodes["x"].recovering) == {second}


def test_ghost_request_next_to_a_recovering_one(manual) -> None:
    """A lazily held request on disk as "pending" and a later request sent but never flushed (a ghost): the restart
    recovers the first; the ghost, which y granted, could also be a request a rolled-back store lost (issue 13), so
    it is asked of the voters again rather than released blindly. Nothing conflicts, no voter keeps a vote for the
    ghost once x releases what it does not occupy, and A stays x's."""
    cluster = manual(["x", "y", "z"], AB, LAZY)
    rid = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.deliver_all()
    assert cluster.nodes["x"].held == {"A"}
    ghost = cluster.request("x", {"C"})  # not flushed: its record is only in memory
    pick(cluster, "x", "y", "req")  # y votes for the ghost (its Grant to x is lost in the crash)
    cluster.crash("x")
    assert ghost not in cluster.stores["x"].load().own
    assert cluster.stores["x"].load().own[rid]["state"] == "pending"
    cluster.boot("x", check=True)
    node = cluster.nodes["x"]
    assert ghost in node.ghost_requests and node.recovering == {rid: frozenset({"A"}), ghost: frozenset({"C"})}
    rival = cluster.request("z", {"B"})
    for _ in range(20):
        cluster.deliver_all()
        assert conflicting_holders(cluster, AB, {"x": frozenset({"A"})}) == [] and voter_conflicts(cluster, AB) == []
        cluster.tick_all(0.05)
    assert "A" in node.held and node.recovering == {}
    cluster.take("x", node.release(node.held - {"A"}, cluster.now))  # the agents layer: x is not in C
    cluster.settle(rounds=10)
    assert node.held == {"A"}
    assert all(ghost not in n.voter_grants() for n in cluster.nodes.values())
    assert rival not in {g.request_id for g in granted(cluster, "z")}


def test_force_release_of_a_recovering_courier_refuses_and_frees(manual) -> None:
    """Operator force-release (the courier was removed physically) during a recovery: the recovery ends Refused and
    the areas go to others; the force semantics are unchanged by lazy held."""
    cluster = manual(["x", "y", "z"], AB, LAZY)
    rid = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.deliver_all()
    cluster.crash("x")
    cluster.boot("x", check=True)
    cluster.wire.clear()  # the recovery's requests are lost
    cluster.take("z", cluster.nodes["z"].force_release("x", cluster.now))
    cluster.settle(rounds=20)
    node = cluster.nodes["x"]
    assert node.recovering == {} and node.held == frozenset()
    assert [r.request_id for r in refused(cluster, "x")] == [rid]
    rival = cluster.request("z", {"B"})
    cluster.settle(rounds=10)
    assert [g.request_id for g in granted(cluster, "z")] == [rival]


def test_force_release_of_another_courier_during_a_recovery_keeps_the_recovered_area(manual) -> None:
    """y waits for B (blocked by x's A); x crashes and recovers; meanwhile the operator force-releases y. x's
    recovery still ends held and y's request never slips in."""
    cluster = manual(["x", "y", "z"], AB, LAZY)
    rid = cluster.request("x", {"A"})
    flush(cluster, "x")
    cluster.deliver_all()
    cluster.request("y", {"B"})
    cluster.deliver_all()
    cluster.crash("x")
    cluster.boot("x", check=True)
    cluster.take("z", cluster.nodes["z"].force_release("y", cluster.now))
    for _ in range(20):
        cluster.deliver_all()
        assert conflicting_holders(cluster, AB, {"x": frozenset({"A"})}) == [] and voter_conflicts(cluster, AB) == []
        cluster.tick_all(0.05)
    assert cluster.nodes["x"].held == {"A"} and Granted(rid, frozenset({"A"})) in cluster.events["x"]


# ----------------------------------------------------------------------------------------------- simulations
STALE_RELINQUISH_HUNT = ScenarioConfig(
    nodes=(4, 7), areas=(1, 2), conflict_probability=0.8, node=NodeConfig(lazy_held=True),
    crash_rate=12.0, removal_probability=0.0, partition_rate=0.5,
    net=NetConfig(drop=0.05, duplicate=0.3, delay_min=0.001, delay_max=0.4), downtime=(0.0005, 0.01),
    fault_until=3.0, settle=30.0, workload=WorkloadConfig(chain=0.5, requests_per_courier=6, hold=(0.005, 0.03)),
)

FAMILIES = {
    # very frequent crashes, short downtimes: old messages of the dead incarnation are still in flight
    "crashy": ScenarioConfig(
        node=LAZY, crash_rate=10.0, removal_probability=0.0, fault_until=2.0, downtime=(0.001, 0.05),
        net=NetConfig(drop=0.1, duplicate=0.2, delay_max=0.1),
    ),
    # committees (requesters often not voters, sometimes a committee of one or two), lossy
    "committee": ScenarioConfig(
        nodes=(4, 8), committee=(1, 5), node=LAZY, crash_rate=8.0, removal_probability=0.0, fault_until=2.0,
        net=NetConfig(drop=0.25, duplicate=0.2, delay_max=0.1), downtime=(0.001, 0.05),
    ),
    # contended hold-and-wait (deadlocks, yields) with crashes
    "contended": ScenarioConfig(
        nodes=(4, 6), areas=(1, 3), node=LAZY, crash_rate=6.0, removal_probability=0.0, fault_until=2.0,
        workload=WorkloadConfig(chain=0.7, requests_per_courier=5),
    ),
}
SEEDS = {"crashy": range(1000, 1060), "committee": range(2000, 2060), "contended": range(3000, 3060)}


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_lazy_simulations_are_safe(family: str) -> None:
    """Safety after every event (simnet checks invariants 1-3 including recovering couriers' physical areas).
    These seeds do not happen to hit the stale relinquish; liveness is not asserted (not the point here)."""
    results = [run_seed(seed, FAMILIES[family]) for seed in SEEDS[family]]
    assert [(r.seed, r.violations[:1]) for r in results if r.violations] == []
    assert sum(r.recovered for r in results) > 0
