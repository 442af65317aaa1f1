from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.errors import ProtocolError

AREAS = st.sampled_from(["a", "b", "c", "d", "e"])


def test_reflexive_and_symmetric_from_pairs() -> None:
    relation = ConflictRelation.from_pairs([("a", "b")], areas=["c"])
    assert relation.areas == {"a", "b", "c"}
    assert relation.conflicts("a", "a") and relation.conflicts("c", "c")
    assert relation.conflicts("a", "b") and relation.conflicts("b", "a")
    assert not relation.conflicts("a", "c")
    assert relation.pairs() == {("a", "b")}


def test_from_adjacency_and_unknown_areas() -> None:
    relation = ConflictRelation.from_adjacency({"a": ["b"], "b": [], "x": []})
    assert relation.conflicts("b", "a")
    assert "zzz" not in relation
    assert relation.conflicts("zzz", "zzz") and not relation.conflicts("zzz", "a")
    assert relation.sets_conflict({"zzz"}, {"zzz", "a"})


@pytest.mark.parametrize("bad", [("a",), ("a", ""), ("a", 3)])
def test_bad_pairs_are_refused(bad) -> None:
    with pytest.raises(ProtocolError):
        ConflictRelation(pairs=[bad])


@given(st.lists(st.tuples(AREAS, AREAS)), st.frozensets(AREAS), st.frozensets(AREAS))
def test_sets_conflict_matches_pairwise_definition(pairs, first, second) -> None:
    relation = ConflictRelation(pairs=pairs)
    expected = any(relation.conflicts(a, b) for a in first for b in second)
    assert relation.sets_conflict(first, second) == expected == relation.sets_conflict(second, first)
