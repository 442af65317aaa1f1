"""Random lifelong missions between stations, and start places for a fleet, both from a seeded RNG.

Missions (docs/fleet-sim.md): every courier has its own `random.Random` seeded from ``(seed, courier id)``. Each
next mission goes to a station drawn uniformly among the stations other than the one the courier is at and, with
``exclusive`` (the default), other than the stations the other couriers are sent to (the dispatcher knows them: it
hands them out), so no two couriers queue for one station and nobody is sent where another one will stand; parking
stations ("park…") are never drawn. If every station is taken, any other station is drawn. Without ``exclusive``
a courier's mission sequence does not depend on how the others fare. `ScriptedMissions` gives fixed sequences
(tests: crossing missions).

Start places: stations first, then the transition goals, in layout order shuffled by the seed; a place is taken only
if its area conflicts with no area already taken (each courier must hold its start area before moving). A layout
that cannot seat the fleet is refused with an `InputError` naming the largest fleet it seats. A seating from which
some courier can never move, whatever the others do (`trapped`: every configuration reachable by single moves into
free areas is known and in none of them that courier has moved — e.g. 5 couriers on the 4 × 4 grid in the stations
C03, C12, C21, C30 and the cell C10: only the last can ever move), is drawn again from every place alike (stations
and goals shuffled together, at most ``SEATING_TRIES`` draws): no coordination policy can get such a fleet going.
"""

from __future__ import annotations

import random
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from minifab.agents.errors import InputError
from minifab.layouts.model import Layout
from minifab.protocol.conflicts import ConflictRelation


def courier_ids(count: int) -> list[str]:
    """C1, C2, … (sorted by number, which the protocol's roster sorting keeps for ≤ 9; ids are opaque anyway)."""
    return [f"C{i + 1}" for i in range(count)]


class RandomMissions:
    """Lifelong random missions: ``next(courier, here)`` → the next station id."""

    def __init__(self, layout: Layout, seed: int, exclusive: bool = True) -> None:
        self.stations = [s.id for s in layout.stations if not s.id.startswith("park")]
        if len(self.stations) < 2:
            raise InputError(f"{layout.path}: random missions need at least two (non-parking) stations")
        self.seed = seed
        self.exclusive = exclusive
        self._rngs: dict[str, random.Random] = {}
        self._targets: dict[str, str] = {}  # courier -> station it was last sent to

    def rng(self, courier: str) -> random.Random:
        rng = self._rngs.get(courier)
        if rng is None:
            rng = random.Random((self.seed << 32) ^ zlib.crc32(courier.encode()))
            self._rngs[courier] = rng
        return rng

    def next(self, courier: str, here: str | None) -> str:
        choices = [s for s in self.stations if s != here]
        if self.exclusive:
            taken = {s for c, s in self._targets.items() if c != courier}
            free = [s for s in choices if s not in taken]
            choices = free or choices
        choice = self.rng(courier).choice(choices)
        self._targets[courier] = choice
        return choice


class ScriptedMissions:
    """Fixed mission lists per courier; after the last one the courier stays where it is (``None``)."""

    def __init__(self, script: Mapping[str, Sequence[str]]) -> None:
        self._left = {c: list(s) for c, s in script.items()}

    def next(self, courier: str, here: str | None) -> str | None:
        left = self._left.get(courier)
        return left.pop(0) if left else None


@dataclass(frozen=True)
class StartPlace:
    """Where a courier starts: a pose in ``area`` (``station`` if it is a station's pose)."""

    area: str
    pose: tuple[float, float, float]
    station: str | None = None


#: Seatings drawn at most before a trapped one is kept (`start_places`).
SEATING_TRIES = 50
#: Configurations expanded at most by `trapped` (beyond it the seating counts as not trapped).
TRAP_BUDGET = 400


def trapped(layout: Layout, areas: Sequence[str], conflicts: ConflictRelation, budget: int = TRAP_BUDGET) -> bool:
    """Whether some courier of a fleet resting in ``areas`` (one each, pairwise non-conflicting) can never move.

    A move takes one courier along a certified transition into an area that conflicts with no other courier's.
    Breadth first over the configurations reachable by moves; True only when all of them are known (at most
    ``budget`` expanded) and some courier moved in none: physically gridlocked, whatever the policy. False when
    every courier has moved somewhere, or the budget ran out first.
    """
    outgoing: dict[str, list[str]] = {}
    for t in layout.transitions:
        if t.certificate is not None:
            outgoing.setdefault(t.source, []).append(t.target)
    start = tuple(areas)
    moved: set[int] = set()
    seen, frontier = {start}, [start]
    while frontier:
        following = []
        for config in frontier:
            budget -= 1
            if budget < 0:
                return False
            for index, area in enumerate(config):
                others = config[:index] + config[index + 1:]
                for into in outgoing.get(area, ()):
                    if into in others or conflicts.sets_conflict((into,), others):
                        continue
                    moved.add(index)
                    nxt = (*config[:index], into, *config[index + 1:])
                    if nxt not in seen:
                        seen.add(nxt)
                        following.append(nxt)
            if len(moved) == len(config):
                return False
        frontier = following
    return True


def start_places(layout: Layout, count: int, conflicts: ConflictRelation, seed: int = 0) -> list[StartPlace]:
    """``count`` start places with pairwise non-conflicting areas (stations first), none `trapped` if a shuffle
    finds such a seating within ``SEATING_TRIES`` draws, or InputError."""
    rng = random.Random(seed)
    stations = [StartPlace(s.area, s.pose, s.id) for s in layout.stations]
    goals = [StartPlace(t.source, t.goal) for t in layout.transitions]
    first = _seating(stations, goals, count, conflicts, rng, layout)
    if not trapped(layout, [p.area for p in first], conflicts):
        return first
    places = stations + goals  # stations first seated a trapped fleet: draw from every place alike
    for _ in range(SEATING_TRIES - 1):
        try:
            seating = _seating(places, [], count, conflicts, rng, layout)
        except InputError:  # this draw seats fewer: draw again
            continue
        if not trapped(layout, [p.area for p in seating], conflicts):
            return seating
    return first


def _seating(stations: list[StartPlace], goals: list[StartPlace], count: int, conflicts: ConflictRelation,
             rng: random.Random, layout: Layout) -> list[StartPlace]:
    """One greedy seating in a fresh shuffle of ``stations`` then ``goals`` (shuffled in place), or InputError."""
    rng.shuffle(stations)
    rng.shuffle(goals)
    chosen: list[StartPlace] = []
    taken: set[str] = set()
    for place in stations + goals:
        if len(chosen) == count:
            break
        if place.area in taken or conflicts.sets_conflict({place.area}, taken):
            continue
        chosen.append(place)
        taken.add(place.area)
    if len(chosen) < count:
        raise InputError(
            f"{layout.path}: cannot seat {count} couriers: every courier must hold its start area and no two may "
            f"hold conflicting (overlapping) areas; this layout seats at most {len(chosen)}"
        )
    return chosen
