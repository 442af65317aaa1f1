"""Durable node state: a voter's grants and tombstones, and the node's own requests and counters.

A node collects the changes of one event in a :class:`Batch` and applies it with :meth:`Store.apply` (one atomic,
synchronous transaction) *before* it hands out any message that depends on it. :class:`SqliteStore` is the durable
store (stdlib ``sqlite3``, WAL journal, ``synchronous=FULL`` by default); :class:`MemoryStore` has the same interface
for the simulator, where a "crash" keeps the store object and discards the node.

Durability levels of :class:`SqliteStore` (``DURABILITY``): ``"full"`` (default, ``synchronous=FULL``: every commit
is fsynced, survives power loss and OS crashes) and ``"process"`` (``synchronous=NORMAL`` in WAL mode: commits reach
the OS before the node replies, fsync only at checkpoints; survives a crash or SIGKILL of the agent process, *not*
power loss or a kernel crash, after which the last commits may be gone and the safety argument no longer holds).

**Identity and loss.** A store is born with a random ``store_id`` (written when the file is created; a
`MemoryStore` gets one at construction). A store that exists but has no ``store_id`` — its WAL deleted before a
checkpoint, its main file emptied — has lost its state: `StoreState.amnesic` is set and the node abstains until its
peers told it what it lost (docs/protocol.md, "Lost state"). An inconsistent file (corrupt pages, a dropped table, a
schema version of another release) raises `StoreDamaged`, naming the file and the damage; the node's start checks
the records themselves (`minifab.protocol.recovery.check_state`). **Lock**: a `SqliteStore` holds an exclusive
``flock`` on ``<file>.lock`` for its life; a second process opening the same store is refused (naming the pid that
holds it). **Write failures** (disk full, I/O error) raise `StoreFailure`, naming the file: the node stops answering.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import itertools
import json
import os
import secrets
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from minifab.protocol.errors import ProtocolError

__all__ = [
    "DURABILITY",
    "SCHEMA_VERSION",
    "Batch",
    "MemoryStore",
    "SqliteStore",
    "Store",
    "StoreDamaged",
    "StoreFailure",
    "StoreLocked",
    "StoreState",
]

SCHEMA_VERSION = 2
"""``PRAGMA user_version`` of a store written by this release (0: the previous release, migrated at open: same
tables, no ``store_id``; 1 was never released)."""


class StoreDamaged(ProtocolError):
    """The store file is present but inconsistent: the node refuses to start (the message names file and damage)."""


class StoreLocked(ProtocolError):
    """Another process holds the store (one process per identity)."""


class StoreFailure(ProtocolError):
    """A write failed (disk full, I/O error): the node stops answering; the message names the file."""



@dataclass
class StoreState:
    """Everything a node persisted, as loaded at (re)start."""

    meta: dict[str, int] = field(default_factory=dict)
    grants: dict[str, dict[str, Any]] = field(default_factory=dict)  # voter: rid -> grant record
    tombstones: dict[str, set[int]] = field(default_factory=dict)  # voter: requester -> finished seqs
    low_water: dict[str, int] = field(default_factory=dict)  # voter: requester -> all lower seqs finished
    forced: dict[str, int] = field(default_factory=dict)  # voter: courier -> highest force-released incarnation
    own: dict[str, dict[str, Any]] = field(default_factory=dict)  # requester: rid -> own request record
    forces: dict[str, str] = field(default_factory=dict)  # operator: force-release op -> courier, until acked
    store_id: int | None = field(default=None, compare=False)  # None: the store lost its state (see `amnesic`)
    where: str = field(default="the store", compare=False)  # the file, for error messages

    @property
    def amnesic(self) -> bool:
        """The store exists but lost its state (no ``store_id``), or a recovery of lost state was under way."""
        return self.store_id is None or bool(self.meta.get("recovering", 0))


@dataclass
class Batch:
    """The durable changes of one event, applied atomically."""

    ops: list[tuple[str, tuple[Any, ...]]] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.ops)

    def set_meta(self, key: str, value: int) -> None:
        """Set counter ``key`` of table ``meta``."""
        self.ops.append(("meta", (key, value)))

    def put_grant(self, rid: str, record: dict[str, Any]) -> None:
        """Write this voter's grant for ``rid``."""
        self.ops.append(("put_grant", (rid, record)))

    def delete_grant(self, rid: str) -> None:
        """Delete this voter's grant for ``rid``."""
        self.ops.append(("del_grant", (rid,)))

    def add_tombstone(self, requester: str, seq: int) -> None:
        """Request ``seq`` of ``requester`` is finished: never grant it."""
        self.ops.append(("tomb", (requester, seq)))

    def set_low_water(self, requester: str, low_water: int) -> None:
        """Every request of ``requester`` below ``low_water`` is finished; drops their tombstones."""
        self.ops.append(("lwm", (requester, low_water)))

    def set_forced(self, courier: str, incarnation: int) -> None:
        """``courier``'s incarnations up to ``incarnation`` were force-released (kept as a maximum)."""
        self.ops.append(("forced", (courier, incarnation)))

    def put_own(self, rid: str, record: dict[str, Any]) -> None:
        """Write this courier's record of request ``rid``."""
        self.ops.append(("put_own", (rid, record)))

    def delete_own(self, rid: str) -> None:
        """Forget this courier's request ``rid`` (finished everywhere)."""
        self.ops.append(("del_own", (rid,)))

    def put_force(self, op: str, courier: str) -> None:
        """Record force-release operation ``op`` of ``courier`` (until acknowledged)."""
        self.ops.append(("put_force", (op, courier)))

    def delete_force(self, op: str) -> None:
        """Forget force-release operation ``op`` (acknowledged by all)."""
        self.ops.append(("del_force", (op,)))

    def set_identity(self, store_id: int) -> None:
        """The store's identity (a new one after a loss of state was detected)."""
        self.ops.append(("identity", (store_id,)))


class Store(Protocol):
    """What a node needs from its persistence."""

    def load(self) -> StoreState:
        """Everything persisted (a copy the caller may keep)."""

    def apply(self, batch: Batch) -> None:
        """Apply ``batch`` atomically and durably before returning (raises if it could not)."""

    def close(self) -> None:
        """Release the store's resources."""


def _apply_to(state: StoreState, batch: Batch) -> None:
    for op, args in batch.ops:
        if op == "meta":
            state.meta[args[0]] = args[1]
        elif op == "put_grant":
            state.grants[args[0]] = args[1]  # records are fresh dicts of plain values; load() copies
        elif op == "del_grant":
            state.grants.pop(args[0], None)
        elif op == "tomb":
            state.tombstones.setdefault(args[0], set()).add(args[1])
        elif op == "lwm":
            requester, low = args
            state.low_water[requester] = max(low, state.low_water.get(requester, 0))
            kept = {s for s in state.tombstones.get(requester, ()) if s >= state.low_water[requester]}
            if kept:
                state.tombstones[requester] = kept
            else:
                state.tombstones.pop(requester, None)
        elif op == "forced":
            state.forced[args[0]] = max(args[1], state.forced.get(args[0], -1))
        elif op == "put_own":
            state.own[args[0]] = args[1]
        elif op == "del_own":
            state.own.pop(args[0], None)
        elif op == "put_force":
            state.forces[args[0]] = args[1]
        elif op == "del_force":
            state.forces.pop(args[0], None)
        elif op == "identity":
            state.store_id = args[0]
        else:  # pragma: no cover - Batch only builds the ops above
            raise ProtocolError(f"unknown store operation {op!r}")


_MEMORY_IDS = itertools.count(1)


def new_store_id() -> int:
    """A random store identity (52 bits: fits the wire's integers)."""
    return secrets.randbits(52) or 1


class MemoryStore:
    """In-process store for the simulator: survives the node object, not the process. `wipe` and `restore` are
    the simulator's storage faults (amnesia, rollback to an older `snapshot`)."""

    def __init__(self) -> None:
        self._state = StoreState(store_id=next(_MEMORY_IDS), where="memory store")
        self.commits = 0

    def new_identity(self) -> int:
        """A store id never used before (deterministic in a process)."""
        return next(_MEMORY_IDS)

    def wipe(self) -> None:
        """Amnesia: every record gone, the store still there (like a deleted WAL)."""
        self._state = StoreState(where="memory store")

    def snapshot(self) -> StoreState:
        """A copy of the state now (to `restore` later: a rollback)."""
        return copy.deepcopy(self._state)

    def restore(self, state: StoreState) -> None:
        """Rollback: the state of an older `snapshot`."""
        self._state = copy.deepcopy(state)

    def load(self) -> StoreState:
        """A deep copy of the state."""
        return copy.deepcopy(self._state)

    def apply(self, batch: Batch) -> None:
        """Apply ``batch`` (counted in ``commits`` unless empty)."""
        if batch:
            _apply_to(self._state, batch)
            self.commits += 1

    def close(self) -> None:
        """Nothing to release."""


_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS grants (rid TEXT PRIMARY KEY, record TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tombstones (requester TEXT NOT NULL, seq INTEGER NOT NULL, PRIMARY KEY (requester, seq));
CREATE TABLE IF NOT EXISTS low_water (requester TEXT PRIMARY KEY, seq INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS forced (courier TEXT PRIMARY KEY, incarnation INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS own (rid TEXT PRIMARY KEY, record TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS forces (op TEXT PRIMARY KEY, courier TEXT NOT NULL);
"""
_TABLES = ("meta", "grants", "tombstones", "low_water", "forced", "own", "forces")
_STORE_ID = "store_id"  # the meta row of the store's identity (read into `StoreState.store_id`)


DURABILITY = {"full": "FULL", "process": "NORMAL"}
"""``durability`` of a `SqliteStore` → SQLite ``synchronous`` level (WAL journal in both)."""


class SqliteStore:
    """Durable store: one SQLite file per node, WAL journal, ``synchronous=FULL`` (or ``NORMAL`` with
    ``durability="process"``, see the module docstring); one transaction per batch."""

    def __init__(self, path: str | Path, durability: str = "full") -> None:
        self.path = str(path)
        if durability not in DURABILITY:
            raise ProtocolError(f"{self.path}: durability {durability!r} is not one of {', '.join(sorted(DURABILITY))}")
        self.durability = durability
        self._lock_file = self._take_lock()
        created = not os.path.exists(self.path)
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as error:
            self._release_lock()
            raise ProtocolError(f"{self.path}: cannot open the reservation store: {error}") from None
        try:
            self._open(created)
        except sqlite3.Error as error:
            self._db.close()
            self._release_lock()
            if "full" in str(error) or "disk I/O" in str(error):
                raise StoreFailure(f"{self.path}: cannot write the reservation store: {error}") from None
            raise StoreDamaged(f"{self.path}: the reservation store is damaged: {error}") from None
        except ProtocolError:
            self._db.close()
            self._release_lock()
            raise
        self._lock = threading.Lock()
        self.commits = 0

    def _take_lock(self) -> Any:
        """The exclusive lock of this store (``<file>.lock``, held for the store's life): one process per store."""
        if self.path == ":memory:" or self.path.startswith("file:"):
            return None
        lock_path = self.path + ".lock"
        try:
            handle = open(lock_path, "a+")  # noqa: SIM115 - held open for the store's life
        except OSError as error:
            raise ProtocolError(f"{lock_path}: cannot open the store's lock file: {error}") from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            handle.close()
            raise StoreLocked(
                f"{self.path}: the reservation store is in use by another process (pid {holder}, lock {lock_path}):"
                " one process per courier identity"
            ) from None
        with contextlib.suppress(OSError):  # the pid is for the message above only
            handle.seek(0)
            handle.truncate()
            handle.write(f"{os.getpid()}\n")
            handle.flush()
        return handle

    def _release_lock(self) -> None:
        if self._lock_file is not None:
            with contextlib.suppress(OSError):
                self._lock_file.close()
            self._lock_file = None

    def _open(self, created: bool) -> None:
        """Check the file (integrity, schema version, tables), create or migrate the schema, and give a new file
        its identity."""
        db = self._db
        db.execute("PRAGMA journal_mode=WAL")
        db.execute(f"PRAGMA synchronous={DURABILITY[self.durability]}")
        problems = [row[0] for row in db.execute("PRAGMA quick_check")]
        if problems != ["ok"]:
            raise StoreDamaged(f"{self.path}: the reservation store is damaged (integrity check: {problems[0]})")
        version = db.execute("PRAGMA user_version").fetchone()[0]
        tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if version > SCHEMA_VERSION:
            raise StoreDamaged(
                f"{self.path}: the reservation store has schema version {version}, written by a newer release;"
                f" this release reads version {SCHEMA_VERSION} (and migrates version 0)"
            )
        missing = [t for t in _TABLES if t not in tables]
        if tables and missing and (version >= 1 or "meta" in tables):
            raise StoreDamaged(f"{self.path}: the reservation store is damaged: table(s) {', '.join(missing)} missing")
        db.execute("BEGIN IMMEDIATE")
        try:
            for statement in _SCHEMA.strip().split(";"):
                if statement.strip():
                    db.execute(statement)
            has_id = db.execute("SELECT value FROM meta WHERE key = ?", (_STORE_ID,)).fetchone() is not None
            has_state = db.execute("SELECT count(*) FROM meta").fetchone()[0] > 0
            if created or (version == 0 and has_state and not has_id):  # new, or the previous release's: migrate
                db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (_STORE_ID, new_store_id()))
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            db.execute("COMMIT")
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                db.execute("ROLLBACK")
            raise

    def new_identity(self) -> int:
        """A random store id (after a loss of state was detected)."""
        return new_store_id()

    def load(self) -> StoreState:
        """Read every table (`StoreDamaged` if a row is not of the expected types)."""
        db = self._db
        try:
            state = StoreState(where=self.path)
            meta = {}
            for key, value in db.execute("SELECT key, value FROM meta"):
                if type(value) is not int:
                    raise StoreDamaged(f"{self.path}: meta {key!r} = {value!r} is not an integer")
                meta[key] = value
            state.store_id = meta.pop(_STORE_ID, None)
            state.meta = meta
            state.grants = {rid: _json(rec, self.path, "grants", rid) for rid, rec in db.execute(
                "SELECT rid, record FROM grants")}
            for requester, seq in db.execute("SELECT requester, seq FROM tombstones"):
                state.tombstones.setdefault(requester, set()).add(_integer(seq, self.path, "tombstones", requester))
            state.low_water = {
                r: _integer(s, self.path, "low_water", r) for r, s in db.execute("SELECT requester, seq FROM low_water")
            }
            state.forced = {
                c: _integer(i, self.path, "forced", c) for c, i in db.execute("SELECT courier, incarnation FROM forced")
            }
            rows = db.execute("SELECT rid, record FROM own")
            state.own = {rid: _json(rec, self.path, "own", rid) for rid, rec in rows}
            state.forces = dict(db.execute("SELECT op, courier FROM forces"))
        except sqlite3.Error as error:
            raise StoreDamaged(f"{self.path}: the reservation store is unreadable: {error}") from None
        return state

    def apply(self, batch: Batch) -> None:
        """Apply ``batch`` in one ``BEGIN IMMEDIATE … COMMIT`` transaction (rolled back on error). A failed write
        (disk full, I/O error) raises `StoreFailure` naming the file."""
        if not batch:
            return
        with self._lock:
            db = self._db
            try:
                db.execute("BEGIN IMMEDIATE")
                try:
                    for op, args in batch.ops:
                        self._apply_one(db, op, args)
                    db.execute("COMMIT")
                except BaseException:
                    if db.in_transaction:
                        with contextlib.suppress(sqlite3.Error):
                            db.execute("ROLLBACK")
                    raise
            except sqlite3.ProgrammingError:
                raise  # a malformed batch: a bug, not the disk
            except sqlite3.Error as error:
                raise StoreFailure(f"{self.path}: cannot write the reservation store: {error}") from None
            self.commits += 1

    @staticmethod
    def _apply_one(db: sqlite3.Connection, op: str, args: tuple[Any, ...]) -> None:
        if op == "meta":
            db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", args)
        elif op == "put_grant":
            db.execute("INSERT OR REPLACE INTO grants VALUES (?, ?)", (args[0], json.dumps(args[1])))
        elif op == "del_grant":
            db.execute("DELETE FROM grants WHERE rid = ?", args)
        elif op == "tomb":
            db.execute("INSERT OR IGNORE INTO tombstones VALUES (?, ?)", args)
        elif op == "lwm":
            requester, low = args
            db.execute(
                "INSERT INTO low_water VALUES (?, ?) ON CONFLICT(requester) DO UPDATE SET seq = max(seq, excluded.seq)",
                (requester, low),
            )
            db.execute(
                "DELETE FROM tombstones WHERE requester = ? AND seq < (SELECT seq FROM low_water WHERE requester = ?)",
                (requester, requester),
            )
        elif op == "forced":
            db.execute(
                "INSERT INTO forced VALUES (?, ?) "
                "ON CONFLICT(courier) DO UPDATE SET incarnation = max(incarnation, excluded.incarnation)",
                args,
            )
        elif op == "put_own":
            db.execute("INSERT OR REPLACE INTO own VALUES (?, ?)", (args[0], json.dumps(args[1])))
        elif op == "del_own":
            db.execute("DELETE FROM own WHERE rid = ?", args)
        elif op == "put_force":
            db.execute("INSERT OR REPLACE INTO forces VALUES (?, ?)", args)
        elif op == "del_force":
            db.execute("DELETE FROM forces WHERE op = ?", args)
        elif op == "identity":
            db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (_STORE_ID, args[0]))
        else:  # pragma: no cover
            raise ProtocolError(f"unknown store operation {op!r}")

    def close(self) -> None:
        """Close the database connection and give up the lock."""
        with self._lock:
            with contextlib.suppress(sqlite3.Error):
                self._db.close()
            self._release_lock()


def _integer(value: Any, path: str, table: str, key: str) -> int:
    if type(value) is not int:
        raise StoreDamaged(f"{path}: table {table}, {key!r}: {value!r} is not an integer")
    return value


def _json(text: Any, path: str, table: str, key: str) -> dict[str, Any]:
    try:
        record = json.loads(text)
    except (TypeError, ValueError):
        record = None
    if not isinstance(record, dict):
        raise StoreDamaged(f"{path}: table {table}, record {key!r} is not a JSON object: {str(text)[:60]!r}")
    return record
