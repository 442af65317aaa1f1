"""What the 50-courier runs rely on besides the brain: the voter committee of the fleet simulation
(`FleetConfig.voters`, ``--voters``), the occupancy view a non-voter reads, the area index of the voter queues
(`ConflictIndex`) and the indexed voter scheduling, checked against the original linear scan on seeded protocol
simulations."""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import pickle
import random

import pytest

from minifab.agents.brain.occupancy import occupancy_from_snapshot
from minifab.agents.cli import main
from minifab.agents.errors import InputError
from minifab.agents.fleet.simulation import FleetConfig, FleetSim, committee, voter_occupancy
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.protocol.conflicts import ConflictIndex, ConflictRelation
from minifab.protocol.messages import MAX_PATH, Blocker
from minifab.protocol.node import ReservationNode
from minifab.protocol.soak import run_seed, scenario_for
from minifab.protocol.store import MemoryStore
from minifab.protocol.voter import Voter


# --- the committee of a simulated fleet ---------------------------------------------------------------------------
def test_committee_is_spread_over_the_roster():
    ids = [f"C{i + 1}" for i in range(50)]
    assert committee(ids, 5) == ("C1", "C11", "C21", "C31", "C41")
    assert committee(ids, 3) == ("C1", "C17", "C34")
    assert committee(ids, None) is None
    assert committee(ids, 50) is None  # K ≥ N: every courier votes
    with pytest.raises(InputError):
        committee(ids, 0)


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


def test_fleet_with_a_committee_is_safe_and_non_voters_read_a_voters_view(grid):
    sim = FleetSim(grid, FleetConfig(couriers=4, sim_seconds=20.0, seed=1, voters=3))
    summary = sim.run()
    assert summary["voters"] == ["C1", "C2", "C3"]
    assert all(u.node.voters == ("C1", "C2", "C3") for u in sim.units.values())
    assert not sim.units["C4"].node.is_voter
    assert sim._views["C4"].is_voter and sim._views["C1"] is sim.units["C1"].node
    assert summary["collisions"] == 0 and summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0 and summary["checks"]["node_reservation_overlaps"] == 0
    assert summary["brain"]["handovers"] > 0
    # Only the committee votes: no non-voter ever sent a grant.
    assert sim.units["C4"].node.counters["votes_granted"] == 0
    assert all(sim.units[v].node.counters["votes_granted"] > 0 for v in ("C1", "C2", "C3"))


def test_committee_and_all_voter_runs_are_deterministic(grid):
    def run(voters):
        return FleetSim(grid, FleetConfig(couriers=3, sim_seconds=6.0, seed=2, voters=voters)).run()

    first, again = run(3), run(3)
    for key in ("missions_completed", "messages_delivered", "events", "handovers"):
        assert first[key] == again[key]
    assert run(None)["voters"] == ["C1", "C2", "C3"]  # None: the whole roster votes


def test_cli_voters_flag(tmp_path, capsys):
    out = tmp_path / "summary.json"
    status = main(["simulate-fleet", "grid", "--couriers", "4", "--sim-seconds", "4", "--voters", "3", "--quiet",
                   "--json", str(out)])
    assert status == 0
    assert json.loads(out.read_text())["voters"] == ["C1", "C2", "C3"]
    assert "voters=3" in capsys.readouterr().out
    assert main(["simulate-fleet", "grid", "--couriers", "4", "--sim-seconds", "4", "--voters", "0", "--quiet"]) == 2


def test_voter_occupancy_matches_the_snapshot():
    relation = ConflictRelation(["a", "b", "c", "d"], [("a", "b"), ("b", "c")])
    roster = ["n1", "n2", "n3"]
    nodes = {n: ReservationNode(n, roster, relation, MemoryStore()) for n in roster}
    wire: list[tuple[str, str, bytes]] = []

    def handle(sender, outs):
        for item in outs:
            if hasattr(item, "data"):
                targets = [p for p in roster if p != sender] if item.to is None else [item.to]
                wire.extend((sender, t, item.data) for t in targets)

    for n, node in nodes.items():
        handle(n, node.start(0.0))
    for n, areas in (("n1", {"a"}), ("n2", {"b"}), ("n3", {"c", "d"}), ("n1", {"d"})):
        handle(n, nodes[n].request(areas, 0.1)[1])
    while wire:
        sender, to, data = wire.pop(0)
        handle(to, nodes[to].receive(data, sender, 0.2))
    for node in nodes.values():
        snapshot = node.snapshot()
        assert snapshot["voter_grants"] and snapshot["voter_queue"]
        for me in roster:
            assert voter_occupancy(node, me) == occupancy_from_snapshot(snapshot, me)
        assert node.voter_view() is node.voter_view()  # cached until the voter's tables change


# --- ConflictIndex ----------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Item:
    areas: frozenset[str]


def random_relation(rng: random.Random) -> ConflictRelation:
    areas = [f"A{i}" for i in range(rng.randint(1, 12))]
    pairs = [(a, b) for i, a in enumerate(areas) for b in areas[i + 1:] if rng.random() < 0.3]
    return ConflictRelation(areas, pairs)


@pytest.mark.parametrize("seed", range(40))
def test_conflict_index_agrees_with_a_scan(seed):
    rng = random.Random(seed)
    relation = random_relation(rng)
    names = [*sorted(relation.areas), "unknown"]  # an area the relation does not know conflicts only with itself
    changes: list[tuple[str, frozenset[str]]] = []
    table = ConflictIndex(relation, lambda key, areas: changes.append((key, areas)))
    plain: dict[str, Item] = {}
    for _ in range(300):
        op = rng.random()
        key = f"k{rng.randint(0, 15)}"
        if op < 0.45:
            item = Item(frozenset(rng.sample(names, rng.randint(1, min(3, len(names))))))
            old = plain[key].areas if key in plain else frozenset()
            table[key] = plain[key] = item
            assert changes.pop() == (key, old | item.areas)
        elif op < 0.65 and key in plain:
            old = plain.pop(key).areas
            del table[key]
            assert changes.pop() == (key, old)
        elif op < 0.75 and key in plain:
            old = plain[key].areas
            plain[key].areas = frozenset(rng.sample(sorted(old), rng.randint(1, len(old))))
            table.reindex(key)
            assert changes.pop() == (key, old)
        elif op < 0.8:
            assert table.pop(key, None) is plain.pop(key, None)
        assert list(table.items()) == list(plain.items())
        query = frozenset(rng.sample(names, rng.randint(1, min(3, len(names)))))
        expected = [item for item in plain.values() if relation.sets_conflict(item.areas, query)]
        assert table.conflicting(query) == expected
        assert table.conflicting_keys(query) == {k for k, item in plain.items() if item in expected}
    for clone in (copy.copy(table), table.copy(), pickle.loads(pickle.dumps(table)), copy.deepcopy(table)):
        assert isinstance(clone, ConflictIndex) and dict(clone) == dict(table)
        query = frozenset(names[:2])
        assert [i.areas for i in clone.conflicting(query)] == [i.areas for i in table.conflicting(query)]
    table.clear()
    assert not table and table.conflicting(frozenset(names)) == []


# --- the indexed voter scheduling is the original linear scan ----------------------------------------------------
def _scan(node, ballot, others):
    conflict = node.conflicts.sets_conflict
    return [o for o in others if o.requester != ballot.requester and conflict(o.areas, ballot.areas)]


def reference_blockers(self, ballot):
    older = [w for w in self._waiting.values() if w.priority < ballot.priority]
    hard = [g for g in self._grants.values() if g.held or g.priority < ballot.priority]
    found = _scan(self, ballot, hard) + _scan(self, ballot, older)
    return tuple(Blocker(b.requester, b.rid, b.ts) for b in found[:MAX_PATH])


def reference_schedule(self, now):
    """`ReservationNode._schedule` as it was before the area index: a scan of every waiting request against every
    grant and every older waiting request, oldest first."""
    still_waiting = []
    for ballot in sorted(self._waiting.values(), key=lambda b: b.priority):
        if _scan(self, ballot, self._grants.values()) or _scan(self, ballot, still_waiting):
            still_waiting.append(ballot)
            continue
        del self._waiting[ballot.rid]
        ballot.grant = self._next_grant
        self._next_grant += 1
        self._grants[ballot.rid] = ballot
        self._batch.set_meta("next_grant", self._next_grant)
        self._batch.put_grant(ballot.rid, ballot.record())
        self.counters["votes_granted"] += 1
        self._send(ballot.requester, self._grant_message(ballot))
    wanted = set()
    for index, ballot in enumerate(still_waiting):
        if _scan(self, ballot, still_waiting[:index]):
            continue
        in_way = _scan(self, ballot, self._grants.values())
        if in_way and all(g.priority > ballot.priority and not g.held for g in in_way):
            wanted.update(g.rid for g in in_way)
    self._inquire(wanted, now)  # the shared tail: inquiries do not depend on how the queue is searched


@pytest.mark.parametrize("first", range(0, 120, 20))
def test_indexed_scheduling_runs_exactly_like_the_linear_scan(first, monkeypatch):
    """Seeded fault simulations (every scenario family: crashes, partitions, removals, committees) give identical
    results message for message with the indexed `_schedule`/`_blockers` and with the reference scan."""
    logging.getLogger("minifab.protocol").setLevel(logging.ERROR)
    for seed in range(first, first + 20):
        _, config = scenario_for("mixed", seed)
        indexed = dataclasses.asdict(run_seed(seed, config))
        with monkeypatch.context() as patch:
            patch.setattr(Voter, "_schedule", reference_schedule)
            patch.setattr(Voter, "_blockers", reference_blockers)
            reference = dataclasses.asdict(run_seed(seed, config))
        assert indexed == reference, f"seed {seed}"
