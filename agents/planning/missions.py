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
that cannot seat the fleet is refused with an `InputError` naming the largest fleet it seats.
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


def start_places(layout: Layout, count: int, conflicts: ConflictRelation, seed: int = 0) -> list[StartPlace]:
    """``count`` start places with pairwise non-conflicting areas (stations first), or InputError."""
    rng = random.Random(seed)
    stations = [StartPlace(s.area, s.pose, s.id) for s in layout.stations]
    goals = [StartPlace(t.source, t.goal) for t in layout.transitions]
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
