"""Recording records (docs/recording-format.md): the record values, their encoding and the validation of one line.

A recording is JSON Lines: a ``header`` line, then ``state``, ``grant``/``release``, ``mission`` and the extra
record types (``request``, ``withdraw``, ``deadlock``, ``overrun``, ``restart``) stamped with ``t``, seconds on the
run's shared clock (`RunClock`). Each agent writes its own file with a `RecordingWriter`; `merge_recordings` merges
the files of a run into one stream ordered by ``t`` (stable: ties keep file order, then line order).

Every line is validated by `parse_record`; a bad line raises `RecordingError` naming the file, the line number and
the rule broken. A last line without its newline that does not parse is a torn write (the writer was killed
mid-line): readers skip it with a warning instead of failing.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from minifab.agents.errors import InputError

__all__ = [
    'DEADLOCK_EVENTS',
    'DEFAULT_REORDER_WINDOW',
    'EVENT_TYPES',
    'FORMAT_VERSION',
    'MISSION_EVENTS',
    'Deadlock',
    'Event',
    'Header',
    'Mission',
    'Overrun',
    'Record',
    'RecordingError',
    'Request',
    'Reservation',
    'Restart',
    'State',
    'Withdraw',
    'encode',
    'grant',
    'parse_record',
    'record_from_dict',
    'release',
]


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
