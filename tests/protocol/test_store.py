from __future__ import annotations

import sqlite3

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.protocol.errors import ProtocolError
from minifab.protocol.store import Batch, MemoryStore, SqliteStore

NAMES = st.sampled_from(["a", "b", "c"])
RIDS = st.sampled_from(["a#0", "a#1", "b#0"])
RECORD = st.fixed_dictionaries({"seq": st.integers(0, 9), "areas": st.lists(NAMES, max_size=3)})
OPS = st.lists(
    st.one_of(
        st.tuples(st.just("set_meta"), NAMES, st.integers(0, 99)),
        st.tuples(st.just("put_grant"), RIDS, RECORD),
        st.tuples(st.just("delete_grant"), RIDS),
        st.tuples(st.just("add_tombstone"), NAMES, st.integers(0, 9)),
        st.tuples(st.just("set_low_water"), NAMES, st.integers(0, 9)),
        st.tuples(st.just("set_forced"), NAMES, st.integers(0, 9)),
        st.tuples(st.just("put_own"), RIDS, RECORD),
        st.tuples(st.just("delete_own"), RIDS),
        st.tuples(st.just("put_force"), RIDS, NAMES),
        st.tuples(st.just("delete_force"), RIDS),
    ),
    max_size=12,
)


@settings(max_examples=25)
@given(st.lists(OPS, max_size=4))
def test_sqlite_and_memory_stores_agree(tmp_path_factory, batches) -> None:
    path = tmp_path_factory.mktemp("store") / "node.sqlite"
    memory, durable = MemoryStore(), SqliteStore(path)
    for ops in batches:
        batch = Batch()
        for name, *args in ops:
            getattr(batch, name)(*args)
        memory.apply(batch)
        durable.apply(batch)
    durable.close()
    reopened = SqliteStore(path)
    assert reopened.load() == memory.load()
    reopened.close()


def test_low_water_drops_older_tombstones_and_never_decreases() -> None:
    store = MemoryStore()
    batch = Batch()
    for seq in (1, 4, 7):
        batch.add_tombstone("a", seq)
    batch.set_low_water("a", 5)
    batch.set_low_water("a", 2)
    store.apply(batch)
    state = store.load()
    assert state.tombstones == {"a": {7}} and state.low_water == {"a": 5}


def test_sqlite_is_wal_and_synchronous_full(tmp_path) -> None:
    store = SqliteStore(tmp_path / "n.sqlite")
    assert store._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    store.close()


def test_process_durability_is_wal_and_synchronous_normal(tmp_path) -> None:
    store = SqliteStore(tmp_path / "n.sqlite", durability="process")
    assert store._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store._db.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    store.close()
    with pytest.raises(ProtocolError, match="durability 'none'"):
        SqliteStore(tmp_path / "m.sqlite", durability="none")


def test_failed_batch_is_rolled_back(tmp_path) -> None:
    store = SqliteStore(tmp_path / "n.sqlite")
    good = Batch()
    good.set_meta("next_seq", 3)
    store.apply(good)
    bad = Batch()
    bad.set_meta("next_seq", 4)
    bad.ops.append(("meta", ("x",)))  # malformed op: wrong arity
    with pytest.raises(sqlite3.Error):
        store.apply(bad)
    assert store.load().meta == {"next_seq": 3}
    store.close()


def test_unreadable_store_is_a_protocol_error(tmp_path) -> None:
    path = tmp_path / "garbage.sqlite"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(ProtocolError, match=r"garbage\.sqlite"):
        SqliteStore(path).load()


def test_memory_store_load_is_a_copy() -> None:
    store = MemoryStore()
    batch = Batch()
    batch.put_own("a#0", {"areas": ["x"]})
    store.apply(batch)
    store.load().own["a#0"]["areas"].append("y")
    assert store.load().own["a#0"]["areas"] == ["x"]
