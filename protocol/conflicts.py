"""The conflict relation between areas: which opaque area ids may not be held by two couriers at once.

Two areas conflict when their interiors intersect; the agents layer derives the pairs from the layout. The relation is
symmetric and reflexive (an area always conflicts with itself). Unknown areas conflict only with themselves.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Mapping
from typing import Any

from minifab.protocol.errors import ProtocolError

__all__ = ["ConflictIndex", "ConflictRelation"]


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
        """The relation of ``pairs`` (areas named only in ``areas`` conflict with nothing but themselves)."""
        return cls(areas=areas, pairs=pairs)

    @classmethod
    def from_adjacency(cls, adjacency: Mapping[str, Iterable[str]]) -> ConflictRelation:
        """The relation of an adjacency map: area → the areas it conflicts with."""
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


class ConflictIndex(dict):
    """A dict ``key -> item`` (each item has a frozenset ``areas``) that also indexes its items by area, so that
    `conflicting` finds the items whose areas conflict with given areas without scanning them all.

    It is an ordinary dict for every read; every write goes through the overridden mutators, which keep the index in
    step and then call ``on_change(key, areas)`` (if given) with the areas of the item added, removed or re-indexed
    (old and new). An item's ``areas`` must not change while it is in the table unless `reindex` is called right
    after. `conflicting` returns items in the dict's own (insertion) order, exactly as a scan of ``values()`` would.
    Copies (`copy.copy`, pickling) are indexed again, without ``on_change``.
    """

    __slots__ = ("_by_area", "_indexed", "_next_rank", "_on_change", "_rank", "_relation")

    def __init__(self, relation: ConflictRelation,
                 on_change: Callable[[Hashable, frozenset[str]], None] | None = None) -> None:
        super().__init__()
        self._relation = relation
        self._on_change = on_change
        self._by_area: dict[str, set[Hashable]] = {}  # area -> keys of the items naming it
        self._indexed: dict[Hashable, frozenset[str]] = {}  # key -> the areas it is indexed under
        self._rank: dict[Hashable, int] = {}  # key -> position in insertion order (increasing)
        self._next_rank = 0

    # --- index maintenance -------------------------------------------------------------------------------------
    def _index(self, key: Hashable, areas: frozenset[str]) -> None:
        self._indexed[key] = areas
        for area in areas:
            self._by_area.setdefault(area, set()).add(key)

    def _unindex(self, key: Hashable) -> frozenset[str]:
        areas = self._indexed.pop(key, frozenset())
        for area in areas:
            bucket = self._by_area[area]
            bucket.discard(key)
            if not bucket:
                del self._by_area[area]
        return areas

    def _changed(self, key: Hashable, areas: frozenset[str]) -> None:
        if self._on_change is not None:
            self._on_change(key, areas)

    def reindex(self, key: Hashable) -> None:
        """Index the item under ``key`` again after its ``areas`` changed."""
        old = self._unindex(key)
        new = frozenset(dict.__getitem__(self, key).areas)
        self._index(key, new)
        self._changed(key, old | new)

    # --- dict mutators -----------------------------------------------------------------------------------------
    def __setitem__(self, key: Hashable, item: Any) -> None:
        old: frozenset[str] = frozenset()
        if key in self:
            old = self._unindex(key)  # a dict keeps the position of a key assigned again
        else:
            self._rank[key] = self._next_rank
            self._next_rank += 1
        dict.__setitem__(self, key, item)
        new = frozenset(item.areas)
        self._index(key, new)
        self._changed(key, old | new)

    def __delitem__(self, key: Hashable) -> None:
        dict.__delitem__(self, key)
        del self._rank[key]
        self._changed(key, self._unindex(key))

    _MISSING = object()

    def pop(self, key: Hashable, default: Any = _MISSING) -> Any:
        """Remove ``key`` and return its item (``default`` if absent), keeping the index."""
        if key in self:
            item = dict.__getitem__(self, key)
            del self[key]
            return item
        if default is ConflictIndex._MISSING:
            raise KeyError(key)
        return default

    def popitem(self) -> tuple[Hashable, Any]:
        """Remove and return the last inserted (key, item), keeping the index."""
        key, item = dict.popitem(self)
        del self._rank[key]
        self._changed(key, self._unindex(key))
        return key, item

    def setdefault(self, key: Hashable, default: Any = None) -> Any:
        """The item of ``key``, inserting ``default`` first if absent."""
        if key not in self:
            self[key] = default
        return dict.__getitem__(self, key)

    def update(self, *args: Any, **kwargs: Any) -> None:
        """Insert or replace every (key, item), indexing each."""
        for key, item in dict(*args, **kwargs).items():
            self[key] = item

    def __ior__(self, other: Any) -> ConflictIndex:
        self.update(other)
        return self

    def clear(self) -> None:
        """Remove every item (each removal is reported to the change callback)."""
        while self:
            self.popitem()

    def copy(self) -> ConflictIndex:
        """A new index with the same items (and no change callback)."""
        return _rebuild_index(self._relation, list(self.items()))

    def __reduce__(self):  # copies and pickles rebuild the index through __setitem__
        return (_rebuild_index, (self._relation, list(self.items())))

    # --- queries -----------------------------------------------------------------------------------------------
    def conflicting_keys(self, areas: Iterable[str]) -> set[Hashable]:
        """The keys of the items some of whose areas conflict with some area of ``areas`` (the relation is
        symmetric: item area b conflicts with a exactly when b is among a's neighbours), in no particular order."""
        by_area = self._by_area
        keys: set[Hashable] = set()
        if not by_area:
            return keys
        neighbours = self._relation.neighbours
        for area in areas:
            for near in neighbours(area):
                bucket = by_area.get(near)
                if bucket:
                    keys.update(bucket)
        return keys

    def conflicting(self, areas: Iterable[str]) -> list[Any]:
        """The items some of whose areas conflict with some area of ``areas``, in insertion order."""
        keys = self.conflicting_keys(areas)
        if not keys:
            return []
        get = dict.__getitem__
        if len(keys) == 1:
            return [get(self, next(iter(keys)))]
        return [get(self, key) for key in sorted(keys, key=self._rank.__getitem__)]


def _rebuild_index(relation: ConflictRelation, items: list[tuple[Hashable, Any]]) -> ConflictIndex:
    table = ConflictIndex(relation)
    table.update(items)
    return table


def _check_area(area: object) -> None:
    if not isinstance(area, str) or not area:
        raise ProtocolError(f"area id {area!r}: an area id is a non-empty string")
