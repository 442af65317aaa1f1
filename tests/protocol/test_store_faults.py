"""`SqliteStore` faults (issue 13): damaged files refuse to open, lost state is recognised, one process per store,
schema versions, and a full disk (a real tmpfs mount where this runs as root, else skipped)."""

from __future__ import annotations

import contextlib
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from minifab.protocol.store import SCHEMA_VERSION, Batch, SqliteStore, StoreDamaged, StoreFailure, StoreLocked


def written(path: Path) -> None:
    """A store with some state, closed cleanly (everything in the main file)."""
    store = SqliteStore(path)
    batch = Batch()
    batch.set_meta("incarnation", 3)
    batch.put_grant("x#0", {"requester": "x", "inc": 1, "seq": 0, "ts": 3, "areas": ["A"], "grant": 0})
    store.apply(batch)
    store.close()


def test_a_new_store_has_an_identity_and_is_not_amnesic(tmp_path) -> None:
    store = SqliteStore(tmp_path / "n.sqlite")
    state = store.load()
    assert state.store_id and not state.amnesic and state.where == str(tmp_path / "n.sqlite")
    store.close()


def test_an_emptied_main_file_is_amnesic(tmp_path) -> None:
    path = tmp_path / "n.sqlite"
    written(path)
    path.write_bytes(b"")
    store = SqliteStore(path)
    assert store.load().amnesic and store.load().meta == {}
    store.close()


def test_a_truncated_file_is_refused_naming_it(tmp_path) -> None:
    path = tmp_path / "n.sqlite"
    written(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(StoreDamaged, match=rf"^{path}: the reservation store is damaged"):
        SqliteStore(path)


def test_a_dropped_table_is_refused(tmp_path) -> None:
    path = tmp_path / "n.sqlite"
    written(path)
    with contextlib.closing(sqlite3.connect(path)) as db:
        db.execute("DROP TABLE grants")
        db.commit()
    with pytest.raises(StoreDamaged, match=r"table\(s\) grants missing"):
        SqliteStore(path)


def test_a_store_of_a_newer_release_is_refused_and_the_previous_release_is_migrated(tmp_path) -> None:
    newer = tmp_path / "newer.sqlite"
    written(newer)
    with contextlib.closing(sqlite3.connect(newer)) as db:
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(StoreDamaged, match=rf"schema version {SCHEMA_VERSION + 1}, written by a newer release"):
        SqliteStore(newer)
    old = tmp_path / "old.sqlite"
    written(old)
    with contextlib.closing(sqlite3.connect(old)) as db:  # what the previous release wrote: no identity, version 0
        db.execute("DELETE FROM meta WHERE key = 'store_id'")
        db.execute("PRAGMA user_version = 0")
        db.commit()
    store = SqliteStore(old)
    state = store.load()
    assert state.store_id and not state.amnesic and state.meta == {"incarnation": 3} and "x#0" in state.grants
    store.close()
    with contextlib.closing(sqlite3.connect(old)) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION


def test_a_meta_value_that_is_not_an_integer_is_refused_at_load(tmp_path) -> None:
    path = tmp_path / "n.sqlite"
    written(path)
    with contextlib.closing(sqlite3.connect(path)) as db:
        db.execute("UPDATE meta SET value = 'abc' WHERE key = 'incarnation'")
        db.commit()
    store = SqliteStore(path)
    with pytest.raises(StoreDamaged, match=r"meta 'incarnation' = 'abc' is not an integer"):
        store.load()
    store.close()


def test_one_process_per_store(tmp_path) -> None:
    path = tmp_path / "n.sqlite"
    holder = SqliteStore(path)
    with pytest.raises(StoreLocked, match=rf"in use by another process \(pid {os.getpid()}, lock {path}.lock\)"):
        SqliteStore(path)
    child = subprocess.run(
        [sys.executable, "-c", f"from minifab.protocol.store import SqliteStore; SqliteStore({str(path)!r})"],
        capture_output=True, text=True, timeout=60,
    )
    assert child.returncode != 0 and f"pid {os.getpid()}" in child.stderr
    holder.close()
    SqliteStore(path).close()  # free again once the holder closed it


def test_tmpfs_disk_full_is_a_store_failure_naming_the_file_and_so_is_reopening(small_tmpfs, fill_disk) -> None:
    path = small_tmpfs / "n.sqlite"
    store = SqliteStore(path)
    batch = Batch()
    batch.set_meta("incarnation", 1)
    store.apply(batch)
    fill_disk(small_tmpfs)
    with pytest.raises(StoreFailure) as caught:
        for seq in range(500):
            big = Batch()
            big.put_grant(f"x#{seq}", {"pad": "p" * 4000})
            store.apply(big)
    assert str(caught.value) == f"{path}: cannot write the reservation store: database or disk is full"
    assert store.load().meta == {"incarnation": 1}  # what was committed is intact
    store.close()
    with pytest.raises(StoreFailure, match=rf"^{path}: cannot write the reservation store: database or disk is full"):
        SqliteStore(path)
