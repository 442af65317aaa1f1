"""Priority push of `CourierBrain` (`BrainConfig.push`): a blocked courier that waits for an older request gives way.

A PIBT-like rule (Okumura et al., "Priority inheritance with backtracking", 2019) on the reservation protocol's own
seniority, decided peer to peer from what a courier knows (`Occupancy`, its voter view):

* **Priority** of a waiting courier is the age of its waiting request: the voters' queue, oldest first
  (`Occupancy.queue`). Every courier reading the same view ranks the same way, and the ranking is the one the
  voters grant by (an older conflicting request is served first). A courier that advances makes a new request and
  drops to the youngest: priority grows while a courier does not progress, as in PIBT.
* **Inheritance**: a courier inherits the best priority of the couriers that wait for it, transitively (x waits
  for y when an area x wants conflicts with one y holds, `waits_for`): a courier boxed in and asking for a way out
  carries the priority of the courier it makes room for, so the ones in that way out give way to it in turn.
* **The rule** (`outranked_by`): a courier at rest whose own waiting request is blocked (it conflicts with what
  another courier holds) gives way to the couriers waiting for an area it holds whose inherited priority
  (inherited not through itself) is older than its own request. Its request is then no use to it for now, and
  its area is in the way of an older one: it withdraws, and steps aside (`Liveness.give_way`).

Why it makes progress: take the oldest waiting request X, with its blockers at rest. Every blocker that is itself
blocked is outranked by X and gives way if it has somewhere to go (a free neighbouring area out of X's way, or a
way out whose couriers can step aside — they inherit X's priority); a blocker that is not blocked moves on by
itself; a dwelling blocker leaves after its dwell. Nobody takes X's place ahead of it (the voters serve the older
request first), so X's area frees and X advances. In a wait-for cycle every member but the oldest is outranked:
the cycle opens without a detection, where anyone in it can move. It is not a proof: views may be stale, a blocker
may have no way out at all (a corridor), and a courier that gives way starts again as the youngest. The deadlock
rules stay as the safety net (`minifab.agents.brain.liveness`). Pure functions: no clock, no randomness.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

from minifab.protocol.conflicts import ConflictRelation

__all__ = ["inherited", "outranked_by", "ranks", "waits_for"]


def ranks(queue: Sequence[str]) -> dict[str, int]:
    """Each waiting courier's priority: its place in the voters' queue, 0 for the oldest request (first place
    counts when a courier is listed twice)."""
    found: dict[str, int] = {}
    for index, courier in enumerate(queue):
        found.setdefault(courier, index)
    return found


def waits_for(held: Mapping[str, frozenset[str]], wanted: Mapping[str, frozenset[str]],
              conflicts: ConflictRelation) -> dict[str, set[str]]:
    """Who waits for whom: courier → the couriers holding an area that conflicts with one it wants."""
    edges: dict[str, set[str]] = {}
    for x, want in wanted.items():
        if want:
            edges[x] = {y for y, areas in held.items() if y != x and areas and conflicts.sets_conflict(want, areas)}
    return edges


def inherited(courier: str, edges: Mapping[str, Iterable[str]], rank: Mapping[str, int],
              without: str | None = None) -> float:
    """The best (lowest) rank of ``courier`` and of every courier that waits for it, transitively, along wait-for
    ``edges`` that do not pass through ``without``; ``math.inf`` when none of them is ranked."""
    waiters: dict[str, list[str]] = {}
    for x, ys in edges.items():
        for y in ys:
            waiters.setdefault(y, []).append(x)
    best = rank.get(courier, math.inf)
    seen, frontier = {courier}, [courier]
    while frontier:
        following = []
        for y in frontier:
            for x in waiters.get(y, ()):
                if x not in seen and x != without:
                    seen.add(x)
                    best = min(best, rank.get(x, math.inf))
                    following.append(x)
        frontier = following
    return best


def outranked_by(me: str, held: Mapping[str, frozenset[str]], wanted: Mapping[str, frozenset[str]],
                 queue: Sequence[str], conflicts: ConflictRelation) -> tuple[str, ...]:
    """The couriers ``me`` must give way to (the module docstring's rule), in queue order; empty if none.

    Parameters
    ----------
    me : str
        The deciding courier; ``held[me]`` and ``wanted[me]`` are its own (`waitfor.claims`).
    held, wanted : mapping of str to frozenset of str
        What every known courier holds and waits for.
    queue : sequence of str
        The couriers with a waiting request, oldest request first (`Occupancy.queue`); ``me`` must be in it, else
        its rank is unknown and nobody is returned.
    conflicts : ConflictRelation
        The layout's conflict relation.

    Returns
    -------
    tuple of str
        The couriers waiting for an area ``me`` holds whose priority, inherited not through ``me``, is older than
        ``me``'s own request — when that request is blocked by what another courier holds.
    """
    rank = ranks(queue)
    mine = rank.get(me)
    edges = waits_for(held, wanted, conflicts)
    if mine is None or not edges.get(me):
        return ()
    found = [x for x, ys in edges.items() if x != me and me in ys and inherited(x, edges, rank, without=me) < mine]
    return tuple(sorted(found, key=lambda x: (rank.get(x, math.inf), x)))
