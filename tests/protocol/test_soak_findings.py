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
