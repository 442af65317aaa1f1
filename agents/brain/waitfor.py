"""Wait-for analysis over explicit inputs: cycles of couriers and who should break one (docs/fleet-sim.md).

Courier x *waits for* courier y when an area x wants conflicts with an area y holds. A wait-for cycle is a deadlock
that only a member's own action ends. Which action helps depends on why the member's predecessor on the cycle waits:

* behind the member's *request* (the predecessor wants an area conflicting with the one the member waits for):
  withdrawing that request is enough;
* behind an area the member *holds*: only a move helps, into a free neighbouring area (held by nobody else, out of
  the predecessor's way) — possible only for a member known to rest in one area.

`WaitFor.breaker` is the member that should act, computed by every member alike: from the same knowledge they all
name the same one. Everything here is pure: no clock, no randomness, no brain state; `CourierBrain` builds a
`WaitFor` from what it knows (`WaitFor.seen_by`) each time it asks.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from minifab.agents.brain.occupancy import Occupancy
from minifab.layouts.model import Transition
from minifab.protocol.conflicts import ConflictRelation

__all__ = ["Claims", "WaitFor", "claims"]

#: courier → areas (held, or waited for).
Claims = Mapping[str, frozenset[str]]


def claims(occupancy: Occupancy, me: str, held: Iterable[str], pending: str | None
           ) -> tuple[dict[str, frozenset[str]], dict[str, frozenset[str]]]:
    """Held and wanted areas of every courier known: the others' non-empty ones from ``occupancy`` (in its order),
    then ``me``'s own, ``held`` and (if any) its ``pending`` request, which replace what ``occupancy`` says of it."""
    held_by = {c: frozenset(a) for c, a in occupancy.held.items() if a and c != me}
    wanted_by = {c: frozenset(a) for c, a in occupancy.wanted.items() if a and c != me}
    held_by[me] = frozenset(held)
    if pending is not None:
        wanted_by[me] = frozenset({pending})
    return held_by, wanted_by


@dataclass(frozen=True, eq=False)
class WaitFor:
    """Who holds (``held``) and waits for (``wanted``) what, over the layout's ``conflicts`` and its transitions
    (``outgoing``: area → transitions out of it, `RoutePlanner.outgoing`).

    ``located`` gives the area of couriers known beyond their holdings (the asking courier's active area; None:
    unknown); any other courier is taken to rest in its only held area, and its area is unknown if it holds several.
    """

    held: Claims
    wanted: Claims
    conflicts: ConflictRelation
    outgoing: Mapping[str, Sequence[Transition]]
    located: Mapping[str, str | None] = field(default_factory=dict)

    @classmethod
    def seen_by(cls, me: str, area: str | None, held: Iterable[str], pending: str | None, occupancy: Occupancy,
                conflicts: ConflictRelation, outgoing: Mapping[str, Sequence[Transition]],
                block: Iterable[str] = ()) -> WaitFor:
        """What courier ``me`` (active in ``area``, holding ``held``, waiting for ``pending``, requested with the
        rest of ``block`` if any) knows, the others' part from ``occupancy`` (see `claims`)."""
        held_by, wanted_by = claims(occupancy, me, held, pending)
        block = frozenset(block)
        if pending is not None and block:
            wanted_by[me] = block | {pending}  # as the voters see the request
        return cls(held_by, wanted_by, conflicts, outgoing, {me: area})

    def cycle_through(self, me: str) -> tuple[str, ...] | None:
        """The shortest cycle of couriers through ``me``, starting with it, each waiting for an area that conflicts
        with an area the next one holds (the last waits for ``me``), else None. Breadth first, successors in id
        order, so the cycle found does not depend on the order of the mappings."""
        held, wanted = self.held, self.wanted
        parents: dict[str, str | None] = {me: None}
        frontier = [me]
        while frontier:
            following = []
            for x in frontier:
                for y in sorted(held):
                    if y == x or not self.conflicts.sets_conflict(wanted.get(x, ()), held[y]):
                        continue
                    if y == me:
                        path = [x]
                        while parents[path[-1]] is not None:
                            path.append(parents[path[-1]])
                        return tuple(reversed(path))
                    if y not in parents:
                        parents[y] = x
                        following.append(y)
            frontier = following
        return None

    def area_of(self, member: str) -> str | None:
        """The area ``member`` rests in, as far as known (see the class docstring)."""
        if member in self.located:
            return self.located[member]
        mine = self.held.get(member, frozenset())
        return next(iter(mine)) if len(mine) == 1 else None

    def escapes(self, member: str, blocked_for: Iterable[str]) -> list[str]:
        """Free neighbouring areas ``member`` could step into, out of the way of ``blocked_for`` (the areas its
        predecessor on a cycle waits for): reached by a certified transition out of its area, not held by it, and
        conflicting with no area another courier holds, nor with ``blocked_for``. Empty when its area is unknown."""
        area = self.area_of(member)
        if area is None or area not in self.outgoing:
            return []
        others: set[str] = set()
        for courier, areas in self.held.items():
            if courier != member:
                others |= areas
        found = []
        for tr in self.outgoing[area]:
            into = tr.target
            if tr.certificate is None or into in self.held.get(member, ()):
                continue
            if self.conflicts.sets_conflict((into,), others) or self.conflicts.sets_conflict((into,), blocked_for):
                continue
            found.append(into)
        return found

    def break_options(self, cycle: Sequence[str]) -> dict[str, tuple[int, int]]:
        """Members of ``cycle`` (each waits for the next, the last for the first) that can break it by themselves,
        in cycle order, with a score: (1, n) when the member's predecessor waits for an area conflicting with the
        member's *waiting* request (withdrawing is enough; n free neighbouring areas), (0, n) when it conflicts with
        an area the member holds and the member has n ≥ 1 free neighbouring areas out of the predecessor's way."""
        held, wanted = self.held, self.wanted
        options: dict[str, tuple[int, int]] = {}
        for index, member in enumerate(cycle):
            pred = cycle[index - 1]
            want = wanted.get(pred, frozenset())
            if not want or member not in held:
                continue
            if self.conflicts.sets_conflict(want, held[member]):
                escapes = self.escapes(member, want)
                if escapes:
                    options[member] = (0, len(escapes))
            elif self.conflicts.sets_conflict(want, wanted.get(member, ())):
                options[member] = (1, len(self.escapes(member, want)))
        return options

    def breaks(self, cycle: Sequence[str], member: str) -> bool:
        """Whether ``member`` can break ``cycle`` by itself (`break_options`)."""
        return member in self.break_options(cycle)

    def breaker(self, cycle: Sequence[str], yielder: str | None) -> str | None:
        """Who should break ``cycle``: ``yielder`` (the protocol's, the youngest request) if it can, else the member
        that can most easily (a withdrawal before a move, then the most ways out; ties by a crc32 of the sorted
        cycle and the id, so no courier always loses); None if nobody can by itself."""
        options = self.break_options(cycle)
        if not options:
            return None
        if yielder in options:
            return yielder
        salt = ",".join(sorted(cycle))
        return max(options, key=lambda m: (options[m], zlib.crc32(f"{salt}/{m}".encode())))
