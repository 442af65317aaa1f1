"""Run recordings (docs/recording-format.md): record values, line validation, an append-only writer, merge, reader.

A recording is JSON Lines: a ``header`` line, then ``state``, ``grant``/``release``, ``mission`` and the extra
record types (``request``, ``withdraw``, ``deadlock``, ``overrun``, ``restart``) stamped with ``t``, seconds on the
run's shared clock (`RunClock`). Each agent writes its own file with a `RecordingWriter`; `merge_recordings` merges
the files of a run into one stream ordered by ``t`` (stable: ties keep file order, then line order).

Every line is validated by `parse_record`; a bad line raises `RecordingError` naming the file, the line number and
the rule broken. A last line without its newline that does not parse is a torn write (the writer was killed
mid-line): readers skip it with a warning instead of failing.
"""

from __future__ import annotations

import heapq
import json
import math
import os
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from minifab.agents.errors import InputError

FORMAT_VERSION = 1
#: Record types with a ``t`` and a ``courier`` (everything but the header).
EVENT_TYPES = ("state", "grant", "release", "mission", "request", "withdraw", "deadlock", "overrun", "restart")
MISSION_EVENTS = ("start", "done")
DEADLOCK_EVENTS = ("detected", "resolved")
#: Default reordering window (s) of `merge_recordings`: how far back in t a file's lines may jump.
DEFAULT_REORDER_WINDOW = 1.0


class RecordingError(InputError):
    """A recording line (or file) breaking the format: the message names the file, the line and the rule."""


# --- records --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Header:
    """First line of every recording file: the layout file, the courier footprint and the couriers it covers."""

    type: ClassVar[str] = "header"
    layout: str
    footprint: tuple[float, float]
    couriers: tuple[str, ...]
    version: int = FORMAT_VERSION
    factory: str | None = None
    epoch: float | None = None  # unix time (s) of t = 0
    source: str | None = None  # who wrote this file (a courier id, "merge", "simulate-fleet", ...)
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "type": "header",
            "version": self.version,
            "layout": self.layout,
            "footprint": list(self.footprint),
            "couriers": list(self.couriers),
        }
        for key in ("factory", "epoch", "source"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        out.update(self.extra)
        return out


@dataclass(frozen=True)
class State:
    """A courier's state: pose x = [x, y, θ], velocity v, controller mode code, active area, held areas."""

    type: ClassVar[str] = "state"
    t: float
    courier: str
    x: tuple[float, float, float]
    v: tuple[float, ...]
    mode: str | int
    area: str | None
    held: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "type": "state",
            "t": self.t,
            "courier": self.courier,
            "x": list(self.x),
            "v": list(self.v),
            "mode": self.mode,
            "area": self.area,
            "held": list(self.held),
        }


@dataclass(frozen=True)
class Reservation:
    """``grant`` (stamped when received) or ``release`` (stamped before it is sent) of one area."""

    kind: str  # "grant" | "release"
    t: float
    courier: str
    area: str

    @property
    def type(self) -> str:
        return self.kind

    def as_dict(self) -> dict[str, Any]:
        return {"type": self.kind, "t": self.t, "courier": self.courier, "area": self.area}


def grant(t: float, courier: str, area: str) -> Reservation:
    return Reservation("grant", t, courier, area)


def release(t: float, courier: str, area: str) -> Reservation:
    return Reservation("release", t, courier, area)


@dataclass(frozen=True)
class Mission:
    """A mission to station ``to`` starts or is done (arrived; any dwell follows ``done``)."""

    type: ClassVar[str] = "mission"
    t: float
    courier: str
    event: str  # "start" | "done"
    to: str

    def as_dict(self) -> dict[str, Any]:
        return {"type": "mission", "t": self.t, "courier": self.courier, "event": self.event, "to": self.to}


@dataclass(frozen=True)
class Request:
    """The courier asks for an area (stamped before the request is sent); ends with a grant or a withdraw."""

    type: ClassVar[str] = "request"
    t: float
    courier: str
    area: str

    def as_dict(self) -> dict[str, Any]:
        return {"type": "request", "t": self.t, "courier": self.courier, "area": self.area}


@dataclass(frozen=True)
class Withdraw:
    """A pending request abandoned without a grant (refused, yielded to resolve a deadlock, re-routed)."""

    type: ClassVar[str] = "withdraw"
    t: float
    courier: str
    area: str
    reason: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"type": "withdraw", "t": self.t, "courier": self.courier, "area": self.area, "reason": self.reason}


@dataclass(frozen=True)
class Deadlock:
    """A deadlock ``cycle`` (couriers each waiting for the next) detected, or resolved, as seen by ``courier``."""

    type: ClassVar[str] = "deadlock"
    t: float
    courier: str
    event: str  # "detected" | "resolved"
    cycle: tuple[str, ...]
    yielder: str | None = None

    def as_dict(self) -> dict[str, Any]:
        out = {"type": "deadlock", "t": self.t, "courier": self.courier, "event": self.event, "cycle": list(self.cycle)}
        if self.yielder is not None:
            out["yielder"] = self.yielder
        return out


@dataclass(frozen=True)
class Overrun:
    """Cumulative control-loop counters of one courier: ``overruns`` late ticks out of ``ticks``."""

    type: ClassVar[str] = "overrun"
    t: float
    courier: str
    overruns: int
    ticks: int

    def as_dict(self) -> dict[str, Any]:
        return {"type": "overrun", "t": self.t, "courier": self.courier, "overruns": self.overruns, "ticks": self.ticks}


@dataclass(frozen=True)
class Restart:
    """The courier's process (re)started and recovered; a grant line follows for every area it still holds."""

    type: ClassVar[str] = "restart"
    t: float
    courier: str

    def as_dict(self) -> dict[str, Any]:
        return {"type": "restart", "t": self.t, "courier": self.courier}


Event = State | Reservation | Mission | Request | Withdraw | Deadlock | Overrun | Restart
Record = Header | Event


def encode(record: Record) -> bytes:
    """One JSON line (with its newline) for ``record``; also the telemetry payload the agents publish."""
    return (json.dumps(record.as_dict(), separators=(",", ":"), ensure_ascii=False) + "\n").encode()


# --- validation -----------------------------------------------------------------------------------------------
class _Bad(Exception):
    """A rule broken by one line (the caller adds file and line)."""


def _number(obj: dict, key: str) -> float:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _Bad(f"{key!r} must be a finite number, got {value!r}")
    return float(value)


def _text(obj: dict, key: str) -> str:
    value = obj.get(key)
    if not isinstance(value, str) or not value:
        raise _Bad(f"{key!r} must be a non-empty string, got {value!r}")
    return value


def _numbers(obj: dict, key: str, count: int | None = None) -> tuple[float, ...]:
    value = obj.get(key)
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if not ok or (count is not None and len(value) != count) or (count is None and not value):
        shape = f"{count} finite numbers" if count is not None else "a non-empty list of finite numbers"
        raise _Bad(f"{key!r} must be {shape}, got {value!r}")
    return tuple(float(v) for v in value)


def _texts(obj: dict, key: str, allow_empty: bool = True) -> tuple[str, ...]:
    value = obj.get(key)
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise _Bad(f"{key!r} must be a list of non-empty strings, got {value!r}")
    if not allow_empty and not value:
        raise _Bad(f"{key!r} must not be empty")
    if len(set(value)) != len(value):
        raise _Bad(f"{key!r} lists an id twice: {value!r}")
    return tuple(value)


def _choice(obj: dict, key: str, allowed: Sequence[str]) -> str:
    value = obj.get(key)
    if value not in allowed:
        raise _Bad(f"{key!r} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def _header(obj: dict) -> Header:
    version = obj.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise _Bad(f"'version' must be {FORMAT_VERSION} (this reader's format), got {version!r}")
    footprint = _numbers(obj, "footprint", 2)
    if not all(v > 0 for v in footprint):
        raise _Bad(f"'footprint' must be [width, depth], two positive numbers, got {obj.get('footprint')!r}")
    optional = {}
    for key in ("factory", "source"):
        if key in obj and obj[key] is not None:
            optional[key] = _text(obj, key)
    if obj.get("epoch") is not None:
        optional["epoch"] = _number(obj, "epoch")
    known = {"type", "version", "layout", "footprint", "couriers", "factory", "epoch", "source"}
    return Header(
        layout=_text(obj, "layout"),
        footprint=(footprint[0], footprint[1]),
        couriers=_texts(obj, "couriers"),
        extra={k: v for k, v in obj.items() if k not in known},
        **optional,
    )


def _state(obj: dict, t: float, courier: str) -> State:
    mode = obj.get("mode")
    if isinstance(mode, bool) or not isinstance(mode, str | int):
        raise _Bad(f"'mode' must be a string or integer code, got {mode!r}")
    area = obj.get("area")
    if area is not None and (not isinstance(area, str) or not area):
        raise _Bad(f"'area' must be an area id or null, got {area!r}")
    x = _numbers(obj, "x", 3)
    return State(t, courier, (x[0], x[1], x[2]), _numbers(obj, "v"), mode, area, _texts(obj, "held"))


def _deadlock(obj: dict, t: float, courier: str) -> Deadlock:
    yielder = obj.get("yielder")
    if yielder is not None and (not isinstance(yielder, str) or not yielder):
        raise _Bad(f"'yielder' must be a courier id or absent, got {yielder!r}")
    return Deadlock(
        t, courier, _choice(obj, "event", DEADLOCK_EVENTS), _texts(obj, "cycle", allow_empty=False), yielder
    )


def _count(obj: dict, key: str) -> int:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise _Bad(f"{key!r} must be an integer ≥ 0, got {value!r}")
    return value


def _event(obj: dict) -> Event:
    kind = obj.get("type")
    t = _number(obj, "t")
    courier = _text(obj, "courier")
    if kind == "state":
        return _state(obj, t, courier)
    if kind in ("grant", "release"):
        return Reservation(kind, t, courier, _text(obj, "area"))
    if kind == "mission":
        return Mission(t, courier, _choice(obj, "event", MISSION_EVENTS), _text(obj, "to"))
    if kind == "request":
        return Request(t, courier, _text(obj, "area"))
    if kind == "withdraw":
        reason = obj.get("reason", "")
        if not isinstance(reason, str):
            raise _Bad(f"'reason' must be a string, got {reason!r}")
        return Withdraw(t, courier, _text(obj, "area"), reason)
    if kind == "deadlock":
        return _deadlock(obj, t, courier)
    if kind == "overrun":
        overruns, ticks = _count(obj, "overruns"), _count(obj, "ticks")
        if overruns > ticks:
            raise _Bad(f"'overruns' ({overruns}) cannot exceed 'ticks' ({ticks})")
        return Overrun(t, courier, overruns, ticks)
    return Restart(t, courier)


def record_from_dict(obj: Any) -> Record:
    """Validate one decoded JSON value as a record; raise `RecordingError` naming the rule broken."""
    try:
        if not isinstance(obj, dict):
            raise _Bad(f"a record must be a JSON object, got {type(obj).__name__}")
        kind = obj.get("type")
        if kind == "header":
            return _header(obj)
        if kind not in EVENT_TYPES:
            raise _Bad(f"'type' must be one of header, {', '.join(EVENT_TYPES)}, got {kind!r}")
        return _event(obj)
    except _Bad as bad:
        raise RecordingError(str(bad)) from None


def parse_record(line: str | bytes, where: str = "<record>") -> Record:
    """Decode and validate one JSON line; errors read ``WHERE: RULE`` (``where`` is e.g. ``FILE:LINE``)."""
    try:
        obj = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise RecordingError(f"{where}: not valid JSON ({error})") from None
    try:
        return record_from_dict(obj)
    except RecordingError as error:
        raise RecordingError(f"{where}: {error}") from None


# --- reading --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LineIssue:
    """A line a reader rejected (or skipped, for a torn last line)."""

    path: str
    line: int
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}"


@dataclass
class ReadReport:
    """What a lenient read skipped: bad lines (errors) and a torn last line (a warning)."""

    errors: list[LineIssue] = field(default_factory=list)
    warnings: list[LineIssue] = field(default_factory=list)


def _check_event(event: Event, header: Header | None, where: str) -> None:
    if header is not None and header.couriers and event.courier not in header.couriers:
        raise RecordingError(
            f"{where}: courier {event.courier!r} is not one of the header's couriers ({', '.join(header.couriers)})"
        )


def read_recording(path: str | Path, report: ReadReport | None = None) -> Iterator[tuple[int, Record]]:
    """Yield ``(line number, record)`` of one file, the header first.

    Strict by default: the first bad line raises `RecordingError` (``FILE:LINE: rule``). With a ``report``, bad
    lines are recorded in ``report.errors`` and skipped. A torn last line (no newline, not JSON) is always skipped
    with a warning in ``report.warnings`` (if given). A missing or misplaced header is an error either way.
    """
    path = Path(path)
    try:
        handle = path.open("rb")
    except OSError as error:
        raise RecordingError(f"{path}: cannot read recording: {error.strerror or error}") from None
    header: Header | None = None
    with handle:
        number = 0
        for raw in handle:
            number += 1
            where = f"{path}:{number}"
            if not raw.strip():
                continue
            try:
                record = parse_record(raw, where)
            except RecordingError as error:
                if not raw.endswith(b"\n") and "not valid JSON" in str(error):
                    if report is not None:
                        report.warnings.append(
                            LineIssue(
                                str(path),
                                number,
                                "torn last line (no newline, not JSON: the writer stopped mid-line) skipped",
                            )
                        )
                    continue
                if report is None or header is None:
                    if header is None and number == 1 and report is not None:
                        raise RecordingError(
                            f"{where}: the first line must be a valid header: {str(error).split(': ', 1)[-1]}"
                        ) from None
                    raise
                report.errors.append(LineIssue(str(path), number, str(error).split(f"{where}: ", 1)[-1]))
                continue
            if isinstance(record, Header):
                if header is not None:
                    message = "a second header line (only the first line is a header)"
                    if report is None:
                        raise RecordingError(f"{where}: {message}")
                    report.errors.append(LineIssue(str(path), number, message))
                    continue
                header = record
            elif header is None:
                raise RecordingError(
                    f'{where}: the first line must be a {{"type": "header", ...}} record, got a {record.type!r} record'
                )
            else:
                try:
                    _check_event(record, header, where)
                except RecordingError as error:
                    if report is None:
                        raise
                    report.errors.append(LineIssue(str(path), number, str(error).split(f"{where}: ", 1)[-1]))
                    continue
            yield number, record
    if header is None:
        raise RecordingError(f"{path}: empty recording: the first line must be a header")


def read_header(path: str | Path) -> Header:
    """The header of a recording (its first line)."""
    for _, record in read_recording(path):
        assert isinstance(record, Header)
        return record
    raise RecordingError(f"{path}: empty recording")  # pragma: no cover - read_recording raises first


# --- merging --------------------------------------------------------------------------------------------------
class ReorderBuffer:
    """Puts records that arrive slightly out of t order back in order: a record is released once a record
    ``window`` seconds later has been seen (or on `drain`). Ties keep arrival order. A record older than one
    more than ``window`` older than the newest one seen is *late*: `push` returns False and the caller decides
    (the merge fails, the live monitor counts it and feeds it anyway)."""

    def __init__(self, window: float = DEFAULT_REORDER_WINDOW) -> None:
        self.window = window
        self._heap: list[tuple[float, int, Any]] = []
        self._seq = 0
        self._newest = -math.inf
        self.released_t = -math.inf

    def push(self, t: float, item: Any) -> bool:
        if t < self.released_t or t < self._newest - self.window:
            return False
        heapq.heappush(self._heap, (t, self._seq, item))
        self._seq += 1
        self._newest = max(self._newest, t)
        return True

    def pop_ready(self) -> Iterator[Any]:
        horizon = self._newest - self.window
        while self._heap and self._heap[0][0] < horizon:
            t, _, item = heapq.heappop(self._heap)
            self.released_t = t
            yield item

    def drain(self) -> Iterator[Any]:
        while self._heap:
            t, _, item = heapq.heappop(self._heap)
            self.released_t = t
            yield item

    @property
    def newest(self) -> float:
        return self._newest

    def __len__(self) -> int:
        return len(self._heap)


def merge_headers(headers: Sequence[tuple[str, Header]]) -> Header:
    """One header for a merged run; the files must agree on the layout and the footprint."""
    first_path, first = headers[0]
    couriers: list[str] = []
    for path, header in headers:
        if Path(header.layout).name != Path(first.layout).name or header.footprint != first.footprint:
            raise RecordingError(
                f"{path}:1: header names layout {header.layout!r} with footprint {list(header.footprint)}, but "
                f"{first_path} names {first.layout!r} with {list(first.footprint)}: files of one run share both"
            )
        if header.factory != first.factory:
            raise RecordingError(
                f"{path}:1: header names factory {header.factory!r}, but {first_path} names "
                f"{first.factory!r}: files of one run share the factory"
            )
        couriers.extend(c for c in header.couriers if c not in couriers)
    if len(headers) == 1:
        return first
    return Header(
        layout=first.layout,
        footprint=first.footprint,
        couriers=tuple(couriers),
        factory=first.factory,
        epoch=first.epoch,
        source="merge",
        extra=dict(first.extra),
    )


def merge_recordings(
    paths: Sequence[str | Path], *, window: float = DEFAULT_REORDER_WINDOW, report: ReadReport | None = None
) -> Iterator[Record]:
    """The records of the run's files as one stream: a merged header, then every event ordered by t.

    Stable: equal t keep the order of ``paths``, then line order. Within a file, lines may be up to ``window``
    seconds out of t order (asyncio tasks of one agent stamp and write independently); a line further back is an
    error naming file and line. ``report`` as in `read_recording` (lenient: bad lines skipped and listed).
    """
    if not paths:
        raise RecordingError("no recording files given")
    readers = [read_recording(p, report) for p in paths]
    headers: list[tuple[str, Header]] = []
    for path, reader in zip(paths, readers, strict=True):
        _, header = next(reader)
        assert isinstance(header, Header)
        headers.append((str(path), header))
    merged = merge_headers(headers)
    yield merged

    def ordered(index: int, path: str, reader: Iterator[tuple[int, Record]]) -> Iterator[tuple[float, int, int, Event]]:
        buffer = ReorderBuffer(window)
        for number, record in reader:
            assert not isinstance(record, Header)
            _check_event(record, merged, f"{path}:{number}")
            if not buffer.push(record.t, (number, record)):
                raise RecordingError(
                    f"{path}:{number}: t = {record.t:.6f} s goes back more than the reordering window "
                    f"({window:g} s) behind t = {buffer.newest:.6f} s of an earlier line: lines of one file must "
                    "be in t order (within the window)"
                )
            for n, r in buffer.pop_ready():
                yield r.t, index, n, r
        for n, r in buffer.drain():
            yield r.t, index, n, r

    streams = [ordered(i, str(p), r) for i, (p, r) in enumerate(zip(paths, readers, strict=True))]
    for _, _, _, record in heapq.merge(*streams, key=lambda item: (item[0], item[1], item[2])):
        yield record


def write_merged(paths: Sequence[str | Path], out: str | Path, *, window: float = DEFAULT_REORDER_WINDOW) -> int:
    """Merge the run's files into ``out`` (written to a temporary file, then renamed); return the record count."""
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    count = 0
    with tmp.open("wb") as handle:
        for record in merge_recordings(paths, window=window):
            handle.write(encode(record))
            count += 1
    os.replace(tmp, out)
    return count


# --- the clock and the writer ---------------------------------------------------------------------------------
class RunClock:
    """The run's shared clock: t = seconds since ``epoch`` (unix time, chosen by the launcher, passed to every
    process). Read through `time.monotonic` plus an offset calibrated once against `time.time`, so t never goes
    back within a process (NTP steps) and agrees across the processes of one machine to the calibration error."""

    def __init__(self, epoch: float | None = None) -> None:
        self.epoch = time.time() if epoch is None else float(epoch)
        self._offset = time.time() - time.monotonic() - self.epoch

    def now(self) -> float:
        return time.monotonic() + self._offset


class RecordingWriter:
    """Append-only JSON Lines writer of one agent process; each record is flushed as it is written.

    A new or empty file gets ``header`` as its first line. Reopening an existing file (a restarted agent) keeps
    its header, which must agree with ``header`` on layout and footprint, and cuts a torn last line (a record
    whose write was interrupted: never a whole record). `write` is synchronous and short, so it may be called
    from asyncio code directly; a lock makes it safe from other threads too.
    """

    def __init__(self, path: str | Path, header: Header, *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.header = header
        self.fsync = fsync
        self._lock = threading.Lock()
        self.count = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existing = self.path.exists() and self.path.stat().st_size > 0
        if existing:
            self._prepare_append()
        self._file = self.path.open("ab")
        if not existing:
            self._put(encode(header))
        self.reopened = existing

    def _prepare_append(self) -> None:
        old = read_header(self.path)
        if Path(old.layout).name != Path(self.header.layout).name or old.footprint != self.header.footprint:
            raise RecordingError(
                f"{self.path}:1: cannot append: the file's header names layout {old.layout!r} with footprint "
                f"{list(old.footprint)}, this writer {self.header.layout!r} with {list(self.header.footprint)}"
            )
        with self.path.open("rb+") as handle:
            handle.seek(0, os.SEEK_END)
            size = handle.tell()
            handle.seek(max(0, size - 65536))
            tail = handle.read()
            if not tail.endswith(b"\n"):
                cut = tail.rfind(b"\n")
                handle.truncate(size - len(tail) + cut + 1 if cut >= 0 else 0)

    def _put(self, data: bytes) -> None:
        self._file.write(data)
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    def write(self, record: Record | dict[str, Any]) -> bytes:
        """Validate and append one record; return its encoded line (the telemetry payload)."""
        if isinstance(record, dict):
            record = record_from_dict(record)
        if isinstance(record, Header):
            raise RecordingError(f"{self.path}: the header is written once, by the constructor")
        data = encode(record)
        with self._lock:
            if self._file.closed:
                raise RecordingError(f"{self.path}: writer is closed")
            self._put(data)
            self.count += 1
        return data

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_records(path: str | Path, records: Iterable[Record]) -> Path:
    """Write a whole recording (header first) at once: for tests, simulations and merged runs."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as handle:
        for record in records:
            handle.write(encode(record))
    return path

