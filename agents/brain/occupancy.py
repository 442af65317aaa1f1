"""What the other couriers hold and wait for (`Occupancy`), as the courier's own node knows it, and what that rules out.

The brain uses it for liveness only (planning around the others, make-way, hold-back, its own wait-for checks);
safety never depends on it. It comes from the node: `occupancy_from_view` of `ReservationNode.occupancy_view()` (a
committee voter's own grants and queue, or for a node outside the committee the views the committee publishes to
it), or `occupancy_from_snapshot` of `ReservationNode.snapshot()` (a voter's tables, the same mappings).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from minifab.protocol.conflicts import ConflictRelation

__all__ = ["Occupancy", "occupancy_from_snapshot", "occupancy_from_view"]


@dataclass(frozen=True)
class Occupancy:
    """What other couriers hold and wait for, as this node (a voter) knows it: courier → areas."""

    held: Mapping[str, frozenset[str]] = field(default_factory=dict)
    wanted: Mapping[str, frozenset[str]] = field(default_factory=dict)
    #: The couriers with a waiting request, oldest request first, this node's own courier included (the voters'
    #: seniority: the priority of the priority push, `minifab.agents.brain.priority`).
    queue: tuple[str, ...] = ()

    def blocked(self, conflicts: ConflictRelation, *, wanted: bool) -> set[str]:
        """Areas conflicting with what the others hold (and, with ``wanted``, wait for)."""
        blocked: set[str] = set()
        maps = (self.held, self.wanted) if wanted else (self.held,)
        for table in maps:
            for areas in table.values():
                for area in areas:
                    blocked |= conflicts.neighbours(area)
        return blocked

    def in_waiters_way(self, conflicts: ConflictRelation, mine: Iterable[str]) -> set[str]:
        """Areas conflicting with what the couriers waiting for an area next to ``mine`` want: moving into them
        frees nothing for those couriers."""
        found: set[str] = set()
        for areas in self.wanted.values():
            if conflicts.sets_conflict(areas, mine):
                for area in areas:
                    found |= conflicts.neighbours(area)
        return found


def occupancy_from_snapshot(snapshot: Mapping, me: str) -> Occupancy:
    """`Occupancy` from `ReservationNode.snapshot()`: its voter grants (held) and voter queue (wanted)."""
    maps: list[dict[str, set[str]]] = [{}, {}]
    for index, key in enumerate(("voter_grants", "voter_queue")):
        for item in snapshot.get(key, ()):
            if item["courier"] != me:
                maps[index].setdefault(item["courier"], set()).update(item["areas"])
    queue = tuple(item["courier"] for item in snapshot.get("voter_queue", ()))
    return Occupancy(*({c: frozenset(a) for c, a in m.items()} for m in maps), queue=queue)


def occupancy_from_view(view, me: str) -> Occupancy:
    """`occupancy_from_snapshot(node.snapshot(), me)` (the same mappings, in the same order) from the node's
    `ReservationNode.voter_view()`, without building the whole snapshot."""
    maps: list[dict[str, set[str]]] = [{}, {}]
    for index, pairs in enumerate(view):
        for courier, areas in pairs:
            if courier != me:
                maps[index].setdefault(courier, set()).update(areas)
    queue = tuple(courier for courier, _ in view[1]) if len(view) > 1 else ()
    return Occupancy(*({c: frozenset(a) for c, a in m.items()} for m in maps), queue=queue)
