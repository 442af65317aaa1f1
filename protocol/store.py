"""Durable node state: a voter's grants and tombstones, and the node's own requests and counters.

A node collects the changes of one event in a :class:`Batch` and applies it with :meth:`Store.apply` (one atomic,
synchronous transaction) *before* it hands out any message that depends on it. :class:`SqliteStore` is the durable
store (stdlib ``sqlite3``, WAL journal, ``synchronous=FULL`` by default); :class:`MemoryStore` has the same interface
for the simulator, where a "crash" keeps the store object and discards the node.

Durability levels of :class:`SqliteStore` (``DURABILITY``): ``"full"`` (default, ``synchronous=FULL``: every commit
is fsynced, survives power loss and OS crashes) and ``"process"`` (``synchronous=NORMAL`` in WAL mode: commits reach
the OS before the node replies, fsync only at checkpoints; survives a crash or SIGKILL of the agent process, *not*
power loss or a kernel crash, after which the last commits may be gone and the safety argument no longer holds).
"""

from __future__ import annotations

import copy
import json
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from minifab.protocol.errors import ProtocolError

__all__ = ["DURABILITY", "Batch", "MemoryStore", "SqliteStore", "Store", "StoreState"]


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
        else:  # pragma: no cover - Batch only builds the ops above
            raise ProtocolError(f"unknown store operation {op!r}")


class MemoryStore:
    """In-process store for the simulator: survives the node object, not the process."""

    def __init__(self) -> None:
        self._state = StoreState()
        self.commits = 0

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
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={DURABILITY[durability]}")
            self._db.executescript(_SCHEMA)
        except sqlite3.Error as error:
            raise ProtocolError(f"{self.path}: cannot open the reservation store: {error}") from None
        self._lock = threading.Lock()
        self.commits = 0

    def load(self) -> StoreState:
        """Read every table."""
        db = self._db
        try:
            state = StoreState()
            state.meta = {k: int(v) for k, v in db.execute("SELECT key, value FROM meta")}
            state.grants = {rid: json.loads(rec) for rid, rec in db.execute("SELECT rid, record FROM grants")}
            for requester, seq in db.execute("SELECT requester, seq FROM tombstones"):
                state.tombstones.setdefault(requester, set()).add(int(seq))
            state.low_water = {r: int(s) for r, s in db.execute("SELECT requester, seq FROM low_water")}
            state.forced = {c: int(i) for c, i in db.execute("SELECT courier, incarnation FROM forced")}
            state.own = {rid: json.loads(rec) for rid, rec in db.execute("SELECT rid, record FROM own")}
            state.forces = dict(db.execute("SELECT op, courier FROM forces"))
        except (sqlite3.Error, ValueError) as error:
            raise ProtocolError(f"{self.path}: the reservation store is unreadable: {error}") from None
        return state

    def apply(self, batch: Batch) -> None:
        """Apply ``batch`` in one ``BEGIN IMMEDIATE … COMMIT`` transaction (rolled back on error)."""
        if not batch:
            return
        with self._lock:
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            try:
                for op, args in batch.ops:
                    self._apply_one(db, op, args)
                db.execute("COMMIT")
            except BaseException:
                db.execute("ROLLBACK")
                raise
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
        else:  # pragma: no cover
            raise ProtocolError(f"unknown store operation {op!r}")

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._db.close()
