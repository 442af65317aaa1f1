"""What the 30,000-seed soak found in the lost-state paths (issue 13), kept as regression tests: the seeds
themselves, and hand-driven transitions for the rules they broke."""

from __future__ import annotations

import pytest

from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.outputs import Granted
from minifab.protocol.soak import run_seed, scenario_for

XYZ = ["x", "y", "z"]
RELATION = ConflictRelation(["A", "B"], [("A", "B")])

# (seed of `minifab soak protocol`, what it broke)
FOUND = [
    (6762, "a restart while a recovery was under way withdrew a pending record a quorum had granted (occupied)"),
    (9174, "the same, with four nodes"),
    (5023, "a contested maybe-held request nobody abandoned once the courier had stopped asking (workload)"),
    (8479, "the same, lazy held"),
    (12607, "a peer's maybe-held report from before that peer lost its store became a grant nobody releases"),
    (5025, "a delayed answer to the previous start's Sync ended a start check: the peer never learned the new boot"),
    (25689, "the same, lossy network"),
    (22796, "a voter's own request ignored while abstaining was heard in its old incarnation after a recovery"),
    (4724, "the same"),
]


@pytest.mark.parametrize(("seed", "what"), FOUND, ids=[str(seed) for seed, _ in FOUND])
def test_a_seed_the_soak_found_is_safe_and_live(seed: int, what: str) -> None:
    family, config = scenario_for("mixed", seed)
    result = run_seed(seed, config)
    assert result.violations == [], (family, what)
    assert result.liveness == [], (family, what)


def test_an_answer_to_the_previous_start_does_not_end_the_start_check(manual) -> None:
    """y restarts twice with the same store; x's answer to y's first check arrives after the second start. It is
    not an answer to this start (its ``boot`` is the old one): y keeps asking, and once x answered the new Sync x
    counts y's new votes (a check ended by the old answer left x counting only the old boot's: soak seed 5025)."""
    cluster = manual(XYZ, RELATION)
    cluster.crash("y")
    cluster.boot("y")
    cluster.take("y", cluster.nodes["y"].tick(cluster.now))  # the first check's Syncs
    for index in [i for i, w in enumerate(cluster.wire) if (w.sender, w.to) == ("y", "x")][::-1]:
        cluster.deliver(index)  # x answers; the answer waits on the wire
    old = [w for w in cluster.wire if (w.sender, w.to, w.message.TAG) == ("x", "y", "state")]
    assert old
    cluster.crash("y")
    cluster.boot("y")  # same store, new boot
    cluster.wire = [w for w in cluster.wire if w.to != "x" or w.sender != "y"] + old
    for wire in old:
        cluster.deliver(cluster.wire.index(wire))
    y = cluster.nodes["y"]
    assert y.checking_state and y.counters["ignored_old_sync_answer"] == len(old)
    cluster.settle(rounds=20)
    assert not y.checking_state
    cluster.crash("z")  # x can hold A on x's and y's votes only: y's vote (its new boot) must count
    rid = cluster.request("x", {"A"})
    cluster.settle(rounds=20)
    assert Granted(rid, frozenset({"A"})) in cluster.events["x"]


def test_a_recovery_counts_no_queued_of_its_own_voter_for_its_maybe_held_request(manual) -> None:
    """x holds A on a lazy grant (its record on disk still "pending"), then votes for z's C; its store is rolled back
    to before that vote. The check finds the lost vote number and x recovers: its voter forgot what it granted, so
    its own "queued" for A proves nothing (``forgot``), and A stays x's (review of the soak fixes, point A)."""
    from minifab.protocol.config import NodeConfig

    cluster = manual(XYZ, ConflictRelation(["A", "B", "C"], [("A", "B")]), NodeConfig(lazy_held=True))
    rid = cluster.request("x", {"A"})
    cluster.take("x", cluster.nodes["x"].flush(cluster.now))
    cluster.deliver_all()
    assert cluster.nodes["x"].held == {"A"}
    backup = cluster.stores["x"].snapshot()
    assert backup.own[rid]["state"] == "pending"  # lazy: "held" is not on disk yet
    cluster.request("z", {"C"})
    cluster.deliver_all()  # x votes for z's C: a vote number the backup does not have
    cluster.crash("x")
    cluster.stores["x"].restore(backup)
    cluster.boot("x", check=True)  # the check finds the lost vote and turns into a recovery
    x = cluster.nodes["x"]
    assert x.counters["lost_state"] == 1
    assert x.recovering == {rid: frozenset({"A"})} and x._requester.own[rid].forgot
    rival = cluster.request("y", {"B"})
    for _ in range(40):  # x is in A throughout: B is never y's
        cluster.deliver_all()
        assert rival not in {g.request_id for g in cluster.events["y"] if isinstance(g, Granted)}
        cluster.tick_all(0.05)
    assert "A" in x.held
