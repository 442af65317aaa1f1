"""The conflict relation between areas: which opaque area ids may not be held by two couriers at once.

Two areas conflict when their interiors intersect; the agents layer derives the pairs from the layout. The relation is
symmetric and reflexive (an area always conflicts with itself). Unknown areas conflict only with themselves.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from minifab.protocol.errors import ProtocolError


class ConflictRelation:
    """A symmetric, reflexive relation over area ids, given as pairs or as an adjacency mapping."""

    __slots__ = ("_areas", "_neighbours")

    def __init__(self, areas: Iterable[str] = (), pairs: Iterable[tuple[str, str]] = ()) -> None:
        neighbours: dict[str, set[str]] = {}
        for area in areas:
            _check_area(area)
            neighbours.setdefault(area, {area})
        for pair in pairs:
            if len(pair) != 2:
                raise ProtocolError(f"conflict pair {pair!r}: a pair names exactly two areas")
            a, b = pair
            _check_area(a)
            _check_area(b)
            neighbours.setdefault(a, {a}).add(b)
            neighbours.setdefault(b, {b}).add(a)
        self._neighbours: dict[str, frozenset[str]] = {k: frozenset(v) for k, v in neighbours.items()}
        self._areas = frozenset(self._neighbours)

    @classmethod
    def from_pairs(cls, pairs: Iterable[tuple[str, str]], areas: Iterable[str] = ()) -> ConflictRelation:
        return cls(areas=areas, pairs=pairs)

    @classmethod
    def from_adjacency(cls, adjacency: Mapping[str, Iterable[str]]) -> ConflictRelation:
        pairs = [(a, b) for a, others in adjacency.items() for b in others]
        return cls(areas=adjacency.keys(), pairs=pairs)

    @property
    def areas(self) -> frozenset[str]:
        """Every area the relation knows."""
        return self._areas

    def __contains__(self, area: object) -> bool:
        return area in self._neighbours

    def neighbours(self, area: str) -> frozenset[str]:
        """The areas conflicting with ``area`` (including itself)."""
        return self._neighbours.get(area, frozenset((area,)))

    def conflicts(self, a: str, b: str) -> bool:
        """Whether areas ``a`` and ``b`` conflict (always true when they are the same area)."""
        return a == b or b in self._neighbours.get(a, ())

    def sets_conflict(self, first: Iterable[str], second: Iterable[str]) -> bool:
        """Whether some area of ``first`` conflicts with some area of ``second``."""
        second_set = second if isinstance(second, (set, frozenset)) else frozenset(second)
        if not second_set:
            return False
        for area in first:
            near = self._neighbours.get(area)
            if near is None:
                if area in second_set:
                    return True
            elif not near.isdisjoint(second_set):
                return True
        return False

    def pairs(self) -> frozenset[tuple[str, str]]:
        """The distinct conflicting pairs (a < b), without the reflexive ones."""
        return frozenset((a, b) for a, near in self._neighbours.items() for b in near if a < b)

    def __repr__(self) -> str:
        return f"ConflictRelation(areas={len(self._areas)}, pairs={len(self.pairs())})"


def _check_area(area: object) -> None:
    if not isinstance(area, str) or not area:
        raise ProtocolError(f"area id {area!r}: an area id is a non-empty string")
