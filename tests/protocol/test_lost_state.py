"""Lost state (issue 13, storage half): a voter whose store was wiped or rolled back abstains until it is safe, the
records of a store are checked at start, the simulator's amnesia fault keeps the invariant."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.messages import request_seq
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Granted, Refused, Released
from minifab.protocol.recovery import check_state
from minifab.protocol.soak import SCENARIOS, run_seed
from minifab.protocol.store import Batch, MemoryStore, StoreDamaged

XYZ = ["x", "y", "z"]
RELATION = ConflictRelation(["A", "B"], [("A", "B")])


def granted(cluster, node):
    return [e for e in cluster.events[node] if isinstance(e, Granted)]


def hold_a_with_x_and_y(cluster) -> str:
    """x holds A on the votes of x and y only (z never heard the request)."""
    rid = cluster.request("x", {"A"})
    cluster.drop(lambda w: w.to == "z")
    cluster.deliver_all()
    assert cluster.nodes["x"].held == {"A"}
    assert rid not in cluster.nodes["z"].voter_grants()
    return rid


def test_wiped_voter_abstains_until_every_peer_answered_and_never_grants_against_a_forgotten_vote(manual) -> None:
    cluster = manual(XYZ, RELATION)
    hold_a_with_x_and_y(cluster)
    cluster.crash("y")
    cluster.stores["y"].wipe()  # amnesia: y forgot its vote for x's request
    cluster.boot("y")
    assert cluster.nodes["y"].lost_state
    assert any(w.message.TAG == "sync" for w in cluster.wire)
    early = cluster.request("z", {"B"})  # B conflicts with A: only y's forgotten vote stands in the way
    cluster.settle(rounds=20)
    assert not cluster.nodes["y"].lost_state  # x and z answered: y votes again, holding a grant for x's A
    assert cluster.nodes["y"].counters["ignored_abstaining"] >= 1
    assert Refused(early, frozenset({"B"}), "voter y lost its state; request again") in cluster.events["z"]
    assert any(courier == "x" for courier, _ in cluster.nodes["y"].voter_grants().values())
    blocked = cluster.request("z", {"B"})
    cluster.settle(rounds=20)
    assert granted(cluster, "z") == []  # without the recovery, y (wiped) and z would have granted B
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.settle(rounds=20)
    assert [g.request_id for g in granted(cluster, "z")] == [blocked]


def test_a_pending_request_that_may_count_a_forgotten_vote_is_withdrawn(manual) -> None:
    cluster = manual(XYZ, RELATION)
    pending = cluster.request("x", {"A"})
    cluster.drop(lambda w: w.to == "z")
    cluster.deliver()  # y votes (on disk) ...
    cluster.drop(lambda w: w.sender == "y")  # ... and its grant is lost on the way
    assert pending in cluster.nodes["y"].voter_grants()
    cluster.crash("y")
    cluster.stores["y"].wipe()
    cluster.boot("y")
    cluster.settle(rounds=20)
    refusals = [e for e in cluster.events["x"] if isinstance(e, Refused)]
    assert [(r.request_id, r.reason) for r in refusals] == [(pending, "voter y lost its state; request again")]
    assert not cluster.nodes["x"].held and not cluster.nodes["y"].lost_state


def test_wiped_node_never_reuses_a_request_id_and_adopts_what_it_held(manual) -> None:
    cluster = manual(XYZ, RELATION)
    first = hold_a_with_x_and_y(cluster)
    cluster.crash("x")
    cluster.stores["x"].wipe()
    cluster.boot("x")
    _, out = cluster.nodes["x"].request({"B"}, cluster.now)  # while recovering: refused, never sent
    assert [type(o).__name__ for o in out] == ["Refused"] and out[0].reason == "recovering lost state; request again"
    cluster.settle(rounds=20)
    node = cluster.nodes["x"]
    assert not node.lost_state
    assert node.held == {"A"}  # y (and x's own forgotten vote) granted it: held again, the courier is still in A
    assert Granted(first, frozenset({"A"})) in cluster.events["x"]
    cluster.take("x", node.release({"A"}, cluster.now))
    new = cluster.request("x", {"A"})
    assert request_seq(new) > request_seq(first)
    cluster.settle(rounds=20)
    assert node.held == {"A"}


def test_rolled_back_store_is_detected_by_the_start_check(manual) -> None:
    cluster = manual(XYZ, RELATION)
    snapshot = cluster.stores["y"].snapshot()
    for _ in range(3):
        rid = cluster.request("x", {"A"})
        cluster.settle(rounds=5)
        cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
        cluster.settle(rounds=5)
    assert request_seq(rid) >= 2
    cluster.crash("y")
    cluster.stores["y"].restore(snapshot)  # y's votes of the last three requests are gone
    cluster.boot("y")
    assert not cluster.nodes["y"].lost_state  # the file looks intact ...
    cluster.settle(rounds=20)
    assert cluster.nodes["y"].counters["lost_state"] == 1  # ... the peers knew vote numbers beyond it
    assert not cluster.nodes["y"].lost_state  # and it recovered


def test_rolled_back_voter_never_votes_before_its_check_and_learns_the_vote_it_lost(manual) -> None:
    """y's store goes back to a backup taken before y voted for x's A (z never heard of it): the file looks intact,
    so y starts an ordinary start check — and abstains until every peer answered. x's answer says it counts y's vote
    for A, which y does not hold: y recovers, keeps a grant for x's A, and z's conflicting B is never granted."""
    cluster = manual(XYZ, RELATION)
    backup = cluster.stores["y"].snapshot()
    hold_a_with_x_and_y(cluster)
    cluster.crash("y")
    cluster.stores["y"].restore(backup)
    cluster.boot("y")
    y = cluster.nodes["y"]
    assert y.checking_state and not y.lost_state
    early = cluster.request("z", {"B"})
    cluster.deliver_all()  # z's request reaches y before any answer: y abstains (no vote, no queue report)
    assert y.counters["ignored_abstaining"] >= 1 and granted(cluster, "z") == []
    cluster.settle(rounds=20)
    assert y.counters["lost_state"] == 1 and not y.lost_state and not y.checking_state
    assert any(courier == "x" for courier, _ in y.voter_grants().values())
    assert Refused(early, frozenset({"B"}), "voter y lost its state; request again") in cluster.events["z"]
    blocked = cluster.request("z", {"B"})
    cluster.settle(rounds=20)
    assert granted(cluster, "z") == []
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.settle(rounds=20)
    assert [g.request_id for g in granted(cluster, "z")] == [blocked]


def test_a_vote_of_an_older_boot_is_never_counted_once_the_voter_restarted(manual) -> None:
    """A Grant y sent before it crashed (and before a rollback could make it forget it) arrives after x answered
    y's start check: x ignores it (``ignored_old_boot``); y's own echo, stamped with its new boot, counts."""
    cluster = manual(XYZ, RELATION)
    rid = cluster.request("x", {"A"})
    cluster.drop(lambda w: w.to == "z")
    pick = next(i for i, w in enumerate(cluster.wire) if (w.sender, w.to) == ("x", "y"))
    cluster.deliver(pick)  # y votes; its Grant waits on the wire
    stale = [w for w in cluster.wire if (w.sender, w.to, w.message.TAG) == ("y", "x", "grant")]
    cluster.wire = [w for w in cluster.wire if w not in stale]
    cluster.crash("y")
    cluster.boot("y", check=True)  # x answered y's Sync: from now on only y's new boot counts
    cluster.wire.extend(stale)  # the old Grant, delayed
    cluster.deliver_all()
    assert cluster.nodes["x"].counters["ignored_old_boot"] == 1
    cluster.settle(rounds=20)  # y's echo (new boot): x holds A on x's and y's votes
    assert cluster.nodes["x"].held == {"A"} and Granted(rid, frozenset({"A"})) in cluster.events["x"]


def test_a_rolled_back_holding_that_was_released_since_is_released_again(manual) -> None:
    """x's store goes back to when it held A; x released A since, and z holds B (conflicting) now. At restart x's
    records say "held A", but too few voters grant it: x releases it (`Released`) instead of claiming A."""
    cluster = manual(XYZ, RELATION)
    cluster.request("x", {"A"})
    cluster.settle(rounds=5)
    backup = cluster.stores["x"].snapshot()
    cluster.take("x", cluster.nodes["x"].release({"A"}, cluster.now))
    cluster.settle(rounds=5)
    cluster.request("z", {"B"})
    cluster.settle(rounds=5)
    assert cluster.nodes["z"].held == {"B"}
    cluster.crash("x")
    cluster.stores["x"].restore(backup)
    cluster.boot("x")
    assert cluster.nodes["x"].held == {"A"}  # the stale record, until the check ends
    cluster.settle(rounds=20)
    assert cluster.nodes["x"].held == frozenset() and Released(frozenset({"A"})) in cluster.events["x"]
    assert cluster.nodes["z"].held == {"B"}


def _state(**changes):
    store = MemoryStore()
    batch = Batch()
    batch.set_meta("incarnation", 1)
    batch.put_grant("x#0", {"requester": "x", "inc": 1, "seq": 0, "ts": 3, "areas": ["A"], "grant": 0})
    batch.put_own("y#0", {"seq": 0, "ts": 2, "areas": ["B"], "state": "held", "keep": ["B"]})
    store.apply(batch)
    state = store.load()
    for name, value in changes.items():
        table, _, key = name.partition("__")
        getattr(state, table)[key.replace("_", "#")] = value
    return state


@pytest.mark.parametrize(
    ("change", "damage"),
    [
        ({"grants__x_0": {"requester": "x", "areas": ["A"]}}, "grant 'x#0' has keys"),
        ({"own__y_0": {"seq": 0, "ts": 2, "areas": ["B"], "state": "granted?", "keep": []}}, "unknown state"),
        ({"meta__lamport": "abc"}, "meta 'lamport' = 'abc' is not an integer"),
        ({"meta__lamport": 2**60}, "meta 'lamport' = 1152921504606846976 is not an integer in 0..2^53-1"),
        ({"own__y_0": {"seq": 0, "ts": 2, "areas": ["Z"], "state": "held", "keep": ["Z"]}},
         "area(s) ['Z'] not in the layout's conflict relation"),
        ({"grants__z_0": {"requester": "z", "inc": 1, "seq": 0, "ts": 4, "areas": ["B"], "grant": 1}},
         "grants 'x#0' and 'z#0' of different couriers conflict"),
    ],
)
def test_inconsistent_records_refuse_to_start_naming_the_store_and_the_damage(change, damage) -> None:
    node = ReservationNode("y", XYZ, RELATION, MemoryStore())
    state = _state(**change)
    state.where = "/var/lib/minifab/y.sqlite"
    with pytest.raises(StoreDamaged) as caught:
        check_state(state, node.membership, RELATION)
    assert str(caught.value).startswith("/var/lib/minifab/y.sqlite: the reservation store is inconsistent: ")
    assert damage in str(caught.value) and str(caught.value).endswith("refusing to start")


def test_consistent_records_pass() -> None:
    node = ReservationNode("y", XYZ, RELATION, MemoryStore())
    check_state(_state(), node.membership, RELATION)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.integers(0, 10**6), st.sampled_from(["default", "contended", "committee", "faulty", "lazy", "lazy_committee"])
)
def test_every_crash_wiping_its_store_keeps_the_invariant(seed, family) -> None:
    """The abstention rule under the simulator's faults, with amnesia at every crash (one node at a time)."""
    config = dataclasses.replace(SCENARIOS[family], amnesia_probability=1.0)
    result = run_seed(seed, config)
    assert result.violations == [] and result.liveness == [], (result.violations or result.liveness)[:3]


def test_the_soak_families_inject_amnesia_and_rollback_and_stay_safe_and_live() -> None:
    results = [run_seed(seed, SCENARIOS["default"]) for seed in range(40)]
    assert sum(r.storage_faults.get("amnesia", 0) for r in results) >= 5
    assert sum(r.storage_faults.get("rollback", 0) for r in results) >= 5
    assert [r.seed for r in results if not r.ok] == []
    for family, config in SCENARIOS.items():  # every family with crashes has both storage faults
        if config.crash_rate > 0:
            assert config.amnesia_probability > 0 and config.rollback_probability > 0, family


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.sampled_from(["default", "contended", "committee", "lazy", "thrifty_committee"]))
def test_every_crash_rolling_its_store_back_keeps_the_invariant(seed, family) -> None:
    """The start check under the simulator's faults, with a rollback (to a snapshot of the node's own past) at every
    crash that does not wipe the store (one faulty store at a time)."""
    config = dataclasses.replace(SCENARIOS[family], rollback_probability=1.0)
    result = run_seed(seed, config)
    assert result.violations == [] and result.liveness == [], (result.violations or result.liveness)[:3]
