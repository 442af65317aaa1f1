"""The seeded simulation: ≥ 2,000 seeds with loss, duplication, reordering, delay, partitions, crash/restart and
operator removal; safety is checked after every event and liveness at the end of every run."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.protocol import simnet, soak
from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.context import Membership
from minifab.protocol.soak import SCENARIOS, run_seed, run_seeds, scenario_for, uncontended_messages

CHUNK = 100
DEFAULT_SEEDS = 2000
#: Worker processes for the seeded runs (the machine's 2 cores; the results do not depend on it, `run_seeds`).
JOBS = 2

FAMILY_SEEDS = [
    ("clean", 40),
    ("lossy", 40),
    ("faulty", 60),
    ("contended", 25),
    ("committee", 120),
    ("committee_contended", 30),
    ("lazy", 100),
    ("lazy_committee", 60),
    ("thrifty", 60),
    ("thrifty_committee", 60),
    ("defaults", 60),
]


@pytest.fixture(scope="module")
def seeded() -> dict[str, list]:
    """Every seeded run of this module, at once in `JOBS` worker processes: family → results in seed order
    (``default``: seeds 0…1999; the others: 10,000 on)."""
    tasks = [("default", seed) for seed in range(DEFAULT_SEEDS)]
    tasks += [(family, seed) for family, count in FAMILY_SEEDS for seed in range(10_000, 10_000 + count)]
    results = run_seeds([(seed, SCENARIOS[family]) for family, seed in tasks], jobs=JOBS)
    by_family: dict[str, list] = {}
    for (family, _), result in zip(tasks, results, strict=True):
        by_family.setdefault(family, []).append(result)
    return by_family


def _bad(results):
    return [(r.seed, r.violations[:2], r.liveness[:2]) for r in results if not r.ok]


@pytest.mark.parametrize("start", range(0, DEFAULT_SEEDS, CHUNK))
def test_default_scenario_is_safe_and_live(seeded, start: int) -> None:
    results = seeded["default"][start:start + CHUNK]
    assert [r.seed for r in results] == list(range(start, start + CHUNK))
    assert _bad(results) == []
    assert sum(r.grants for r in results) > CHUNK  # the runs do real work...
    assert sum(r.crashes for r in results) > 0 and sum(r.partitions for r in results) > 0  # ...under faults


@pytest.mark.parametrize(("family", "seeds"), FAMILY_SEEDS)
def test_other_scenario_families_are_safe_and_live(seeded, family: str, seeds: int) -> None:
    results = seeded[family]
    assert [r.seed for r in results] == list(range(10_000, 10_000 + seeds))
    assert _bad(results) == []
    if family in ("contended", "committee_contended"):
        assert sum(r.deadlocks for r in results) > 0  # hold-and-wait cycles happen and get resolved
    if family.startswith("committee"):
        sizes = {(r.voters, r.nodes) for r in results}
        assert any(v < n for v, n in sizes)  # real committees (non-voters present), of several sizes
        assert len({v for v, _ in sizes}) >= 3
        assert sum(r.crashes for r in results) > 0 and sum(len(r.removed) for r in results) > 0
    if family.startswith("lazy"):
        assert sum(r.recovered for r in results) > 0  # restarts found lazily held requests and recovered them
    if family == "defaults":  # what the agents run: default_committee, lazy held, thrifty; every fault
        assert {r.voters for r in results if r.nodes > 5} == {5} and all(r.voters == r.nodes for r in results
                                                                         if r.nodes <= 5)
        assert sum(r.recovered for r in results) > 0 and sum(r.view_messages for r in results) > 0
        assert sum(r.storage_faults.get("amnesia", 0) + r.storage_faults.get("rollback", 0) for r in results) > 0
        assert sum(r.crashes for r in results) > 0 and sum(r.partitions for r in results) > 0


def test_worker_processes_give_the_same_runs_as_one_process() -> None:
    tasks = [(seed, SCENARIOS[family]) for seed, family in ((1, "default"), (10_003, "lazy"), (10_004, "faulty"))]
    assert list(run_seeds(tasks, jobs=2)) == [run_seed(*task) for task in tasks]


def test_ci_runs_at_least_2000_seeds() -> None:
    assert DEFAULT_SEEDS + sum(seeds for _, seeds in FAMILY_SEEDS) >= 2000 and DEFAULT_SEEDS >= 2000


def test_runs_are_deterministic() -> None:
    assert run_seed(123) == run_seed(123)


def test_checker_catches_a_broken_protocol(monkeypatch) -> None:
    """Sanity of the harness: a node that grants on a single vote must be caught violating safety."""
    monkeypatch.setattr(Membership, "quorum", property(lambda self: 1))
    results = [run_seed(seed, SCENARIOS["contended"]) for seed in range(5)]
    assert any(r.violations for r in results)


def test_uncontended_cost_is_two_messages_per_peer() -> None:
    for nodes in (3, 5, 10):
        acquire, cycle = uncontended_messages(nodes)
        assert acquire == 2 * (nodes - 1)
        assert cycle == 4 * (nodes - 1)  # with the release and its acknowledgements


def test_uncontended_cost_with_a_committee_is_two_messages_per_voter() -> None:
    for nodes, voters in ((10, 3), (10, 5), (30, 5), (30, 7)):
        acquire, cycle = uncontended_messages(nodes, voters=voters)  # the requester is not a voter
        assert acquire == 2 * voters and cycle == 4 * voters
    assert uncontended_messages(10, voters=10) == (18.0, 36.0)


def test_mixed_profile_rotates_families() -> None:
    assert {scenario_for("mixed", s)[0] for s in range(len(SCENARIOS))} == set(SCENARIOS)


# ------------------------------------------------------------------------------------- adversarial scheduling
ACTIONS = st.lists(
    st.tuples(
        st.sampled_from(
            ["deliver", "deliver", "deliver", "dup", "drop", "tick", "request", "release", "crash", "withdraw"]
        ),
        st.integers(0, 50),
        st.sampled_from(["x", "y", "z"]),
        st.sampled_from([frozenset({"A"}), frozenset({"B"}), frozenset({"A", "C"}), frozenset({"C"})]),
    ),
    max_size=120,
)
ADV_RELATION = ConflictRelation(["A", "B", "C"], [("A", "B")])


def run_adversary(cluster, actions, relation, *, node_of=lambda node, index: node, after_each=lambda: None) -> None:
    """Play hypothesis' schedule (deliver, duplicate, drop, tick, request, release, withdraw, crash/restart) on
    `cluster`, checking the courier-level safety invariant after every action, then `after_each()`."""
    crashed: dict[str, frozenset[str]] = {}
    for action, index, node, areas in actions:
        node = node_of(node, index)
        live = node in cluster.nodes
        if action in ("deliver", "dup", "drop") and cluster.wire:
            i = index % len(cluster.wire)
            if action == "dup":
                cluster.wire.append(cluster.wire[i])
            elif action == "drop":
                cluster.wire.pop(i)
            else:
                cluster.deliver(i)
        elif action == "tick":
            cluster.tick_all(0.03 * (index % 5))
        elif action == "request" and live:
            cluster.request(node, set(areas))
        elif action == "release" and live:
            cluster.take(node, cluster.nodes[node].release(cluster.nodes[node].held, cluster.now))
        elif action == "withdraw" and live:
            for rid in list(cluster.nodes[node].pending_requests()):
                cluster.take(node, cluster.nodes[node].withdraw(rid, cluster.now))
        elif action == "crash":
            if live:
                crashed[node] = cluster.nodes[node].held
                cluster.crash(node)
            else:
                cluster.boot(node)
                assert cluster.nodes[node].held == crashed.pop(node)
        holdings = {n: inst.held for n, inst in cluster.nodes.items()} | crashed
        for a, held_a in holdings.items():
            for b, held_b in holdings.items():
                assert a == b or not relation.sets_conflict(held_a, held_b), (a, held_a, b, held_b)
        after_each()


@settings(max_examples=150, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ACTIONS)
def test_adversarial_schedules_never_break_safety(manual, actions) -> None:
    """Hypothesis picks which message arrives next, duplicates, drops, crashes and restarts nodes."""
    cluster = manual(["x", "y", "z"], ADV_RELATION)

    def voter_invariant() -> None:
        for inst in cluster.nodes.values():
            grants = list(inst.voter_grants().values())
            for i, (courier_a, areas_a) in enumerate(grants):
                for courier_b, areas_b in grants[i + 1 :]:
                    assert courier_a == courier_b or not ADV_RELATION.sets_conflict(areas_a, areas_b)

    run_adversary(cluster, actions, ADV_RELATION, after_each=voter_invariant)


COMMITTEE_RELATION = ConflictRelation(["A", "B", "C"], [("A", "B")])


@settings(max_examples=80, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ACTIONS)
def test_adversarial_schedules_never_break_safety_with_a_committee(manual, actions) -> None:
    """Same adversary, four couriers, committee {x, y, z}: w only requests."""
    cluster = manual(["w", "x", "y", "z"], COMMITTEE_RELATION, NodeConfig(voters=("x", "y", "z")))

    def non_voter_has_no_grants() -> None:
        assert cluster.nodes.get("w") is None or cluster.nodes["w"].voter_grants() == {}

    run_adversary(cluster, actions, COMMITTEE_RELATION, node_of=lambda node, index: "w" if index % 4 == 0 else node,
                  after_each=non_voter_has_no_grants)


def test_simnet_is_library_code() -> None:
    assert simnet.Cluster and simnet.EventLoop and simnet.SimNetwork and soak.RandomCourier
