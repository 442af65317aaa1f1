"""What the 50-courier runs rely on besides the brain: the voter committee of the fleet simulation
(`FleetConfig.voters`, ``--voters``, the real agents' `default_committee`), the occupancy view a non-voter plans with
(its own node's, published by the committee over the simulated network), the area index of the voter queues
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

from minifab.agents.brain.occupancy import occupancy_from_snapshot, occupancy_from_view
from minifab.agents.cli import main
from minifab.agents.errors import InputError
from minifab.agents.fleet.simulation import FleetConfig, FleetSim, committee
from minifab.agents.runtime.occupancy_feed import OccupancyFeed
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.protocol.config import default_committee
from minifab.protocol.conflicts import ConflictIndex, ConflictRelation
from minifab.protocol.messages import MAX_PATH, Blocker
from minifab.protocol.node import ReservationNode
from minifab.protocol.soak import run_seed, scenario_for
from minifab.protocol.store import MemoryStore
from minifab.protocol.voter import Voter


# --- the committee of a simulated fleet ---------------------------------------------------------------------------
def test_committee_is_the_real_agents_draw_from_the_roster():
    ids = [f"C{i + 1}" for i in range(50)]
    assert committee(ids, 5) == default_committee(ids) == ("C1", "C19", "C28", "C37", "C46")  # the sorted roster
    assert committee(ids, 3) == default_committee(ids, 3)
    assert committee(ids, None) is None
    assert committee(ids, 50) is None  # K ≥ N: every courier votes
    assert committee(ids, ("C7", "C2")) == ("C7", "C2")
    assert FleetConfig(couriers=50, sim_seconds=1.0).voters == 5  # the default, as `minifab run`'s
    assert FleetConfig(couriers=50, sim_seconds=1.0).node.lazy_held and FleetConfig(1, 1.0).node.thrifty
    for bad in (0, ("C51",), ()):
        with pytest.raises(InputError):
            committee(ids, bad)


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


def test_fleet_with_a_committee_is_safe_and_every_brain_reads_its_own_node(grid):
    sim = FleetSim(grid, FleetConfig(couriers=4, sim_seconds=20.0, seed=1, voters=3))
    summary = sim.run()
    assert summary["voters"] == ["C1", "C2", "C3"]
    assert all(u.node.voters == ("C1", "C2", "C3") for u in sim.units.values())
    assert not sim.units["C4"].node.is_voter
    assert all(sim.feeds[c].node is u.node for c, u in sim.units.items())  # never another courier's memory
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
            assert OccupancyFeed(node, me).refresh() == occupancy_from_snapshot(snapshot, me)
        assert node.voter_view() is node.voter_view()  # cached until the voter's tables change
        assert node.occupancy_view() is node.voter_view()  # a committee voter plans with its own view


def test_a_non_members_occupancy_comes_from_its_own_node_over_the_network(grid):
    """The non-member's brain plans with its own node's `occupancy_view`, which only the committee's messages (over
    the simulated network) fill: empty before any message, then what the committee granted and queued."""
    sim = FleetSim(grid, FleetConfig(couriers=4, sim_seconds=20.0, seed=3, voters=3))
    outsider = sim.units["C4"]
    assert not outsider.node.is_voter
    views: list = []  # the outsider's view after each message it received, and who sent it
    receive = outsider.node.receive

    def spy(data, sender, now):
        out = receive(data, sender, now)
        views.append((sender, outsider.node.occupancy_view()))
        return out

    outsider.node.receive = spy
    assert outsider.brain.occupancy_source.__self__ is sim.feeds["C4"]
    summary = sim.run()
    assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
    changes = [(sender, view) for (sender, view), (_, before) in zip(views[1:], views, strict=False)
               if view is not before]
    assert changes and {sender for sender, _ in changes} <= {"C1", "C2", "C3"}  # only committee messages change it
    feed = sim.feeds["C4"]
    assert feed.stats["nonempty"] > 0 and feed.stats["most"] == 3  # it saw all three others at once
    assert summary["occupancy"]["non_members"]["nonempty"] == feed.stats["nonempty"]
    assert outsider.brain.occupancy_source() == occupancy_from_view(outsider.node.occupancy_view(), "C4")
    # its own copy, decoded from messages, never a voter's object (which may be newer by a message in flight)
    assert all(outsider.node.occupancy_view() is not sim.units[v].node.voter_view() for v in ("C1", "C2", "C3"))
    assert set(feed.read().held) | set(feed.read().wanted) <= {"C1", "C2", "C3"}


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
