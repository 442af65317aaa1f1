"""Typed, versioned protocol messages and their wire form (compact JSON, one object per message).

Every message carries ``v`` (the wire version), ``t`` (its type tag), ``s`` (the sending node) and ``c`` (the
sender's Lamport clock). :func:`decode` accepts only exactly-shaped messages of a known version: unknown or missing
keys, wrong types, out-of-range numbers, oversize payloads, ids that do not belong to the sender, or a sender field
that disagrees with the transport-level sender raise :class:`MalformedMessage`. See ``docs/protocol.md``.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from minifab.protocol.errors import ProtocolError

__all__ = [
    "MAX_AREAS",
    "MAX_ID_CHARS",
    "MAX_INT",
    "MAX_MESSAGE_BYTES",
    "MAX_PATH",
    "MAX_TOKEN_CHARS",
    "MAX_VIEW_ENTRIES",
    "MESSAGE_TYPES",
    "VERSION",
    "Blocker",
    "ForceAck",
    "ForceRelease",
    "Grant",
    "Held",
    "Inquire",
    "MalformedMessage",
    "Message",
    "OccupancyView",
    "Probe",
    "Queued",
    "Release",
    "ReleaseAck",
    "Relinquish",
    "Request",
    "Sync",
    "SyncState",
    "VersionMismatch",
    "decode",
    "encode",
    "request_id",
    "request_owner",
    "request_seq",
]

VERSION = 4
MAX_MESSAGE_BYTES = 64 * 1024
MAX_ID_CHARS = 128
MAX_AREAS = 1024
MAX_PATH = 256
MAX_INT = 2**53 - 1
MAX_TOKEN_CHARS = 8192  # an operator's authorization of a force-release (certificate and signature, base64)
MAX_VIEW_ENTRIES = 2048  # grants, and waiting requests, in one occupancy view (the 64 KiB bound usually binds first)


class MalformedMessage(ProtocolError):
    """Bytes that are not a well-formed message of this protocol version (dropped and counted by the node)."""


class VersionMismatch(MalformedMessage):
    """A well-formed JSON object of another wire version ``version`` (``None``: no integer ``v``): the peer speaks
    another protocol; the node refuses its messages and says so once per peer."""

    def __init__(self, version: object) -> None:
        self.version = version
        super().__init__(
            f"unknown protocol version {version!r}: the peer speaks version {version!r}, this node speaks version "
            f"{VERSION}"
        )


@dataclass(frozen=True)
class Blocker:
    """A request standing in another's way: its courier, request id and Lamport timestamp."""

    courier: str
    rid: str
    ts: int


def request_id(courier: str, seq: int) -> str:
    """The id of a courier's ``seq``-th request: unique forever because ``seq`` is persisted."""
    return f"{courier}#{seq}"


def request_owner(rid: str) -> str:
    """The courier that issued request ``rid``."""
    return rid.rpartition("#")[0]


def request_seq(rid: str) -> int:
    """The sequence number of request ``rid`` among its courier's requests."""
    return int(rid.rpartition("#")[2])


@dataclass(frozen=True)
class Message:
    """Base of every message: ``sender`` node id and its Lamport clock ``lc``."""

    sender: str
    lc: int

    TAG: ClassVar[str] = ""


@dataclass(frozen=True)
class Request(Message):
    """Requester → all voters: please grant ``areas`` to my ``seq``-th request (priority ``(ts, sender)``)."""

    inc: int
    seq: int
    ts: int
    areas: frozenset[str]
    lwm: int  # every request of the sender with a lower seq is finished everywhere

    TAG: ClassVar[str] = "req"

    @property
    def rid(self) -> str:
        """The id of the request: ``"<sender>#<seq>"``."""
        return request_id(self.sender, self.seq)


@dataclass(frozen=True)
class Grant(Message):
    """Voter → requester: my vote for ``rid``, numbered ``grant`` (unique per voter, never reused). ``inc`` echoes
    the requester's highest incarnation the voter had heard of when it answered (a restarted requester counts only
    answers to its new incarnation while it recovers a request)."""

    rid: str
    grant: int
    inc: int = 0
    boot: int = 0  # the voter's boot: random at every start (a requester counts only its newest boot's votes)

    TAG: ClassVar[str] = "grant"


@dataclass(frozen=True)
class Queued(Message):
    """Voter → requester: ``rid`` waits; ``blockers`` are the requests in its way at this voter; ``inc`` as in
    `Grant`."""

    rid: str
    blockers: tuple[Blocker, ...]
    inc: int = 0

    TAG: ClassVar[str] = "queued"


@dataclass(frozen=True)
class Inquire(Message):
    """Voter → requester of a younger grant: an older request waits; relinquish vote ``grant`` if not held."""

    rid: str
    grant: int

    TAG: ClassVar[str] = "inquire"


@dataclass(frozen=True)
class Relinquish(Message):
    """Requester → voter: I give back vote ``grant`` for my pending ``rid`` (and never count it again)."""

    inc: int
    rid: str
    grant: int

    TAG: ClassVar[str] = "relinquish"


@dataclass(frozen=True)
class Held(Message):
    """Requester → voter, answering an inquiry: ``rid`` already holds its areas, it cannot yield."""

    rid: str
    grant: int

    TAG: ClassVar[str] = "held"


@dataclass(frozen=True)
class Release(Message):
    """Requester → all voters: of ``rid`` I now hold only ``keep`` (empty: finished or withdrawn)."""

    inc: int
    rid: str
    keep: frozenset[str]
    lwm: int

    TAG: ClassVar[str] = "release"


@dataclass(frozen=True)
class ReleaseAck(Message):
    """Voter → requester: I applied release ``keep`` of ``rid``."""

    rid: str
    keep: frozenset[str]

    TAG: ClassVar[str] = "release_ack"


@dataclass(frozen=True)
class Probe(Message):
    """Deadlock probe (edge chasing): ``path`` is a chain of waiting requests starting at the initiator's."""

    initiator: str
    path: tuple[Blocker, ...]
    via: str  # the receiver's request that the last request on the path waits for

    TAG: ClassVar[str] = "probe"


@dataclass(frozen=True)
class ForceRelease(Message):
    """Operator, via any node → all: drop every grant and request of ``courier`` (removed from the platen)."""

    courier: str
    op: str
    auth: str = ""  # the operator's signed authorization (`minifab.protocol.operator_auth`; "" without TLS)

    TAG: ClassVar[str] = "force"


@dataclass(frozen=True)
class ForceAck(Message):
    """Node → issuer of force-release ``op``: applied."""

    courier: str
    op: str

    TAG: ClassVar[str] = "force_ack"


@dataclass(frozen=True)
class Sync(Message):
    """A starting node → every peer: what do you know of me? ``store`` names the node's store (random, new with
    every store and after a detected loss); ``recover`` = 1: the node lost its state and abstains until every peer
    answered (a peer then withdraws its pending requests once per ``store``, see docs/protocol.md "Lost state");
    ``boot``: the node's boot (random at every start; the peer counts only votes of it stamped with this boot)."""

    store: int
    recover: int
    inc: int
    boot: int = 0

    TAG: ClassVar[str] = "sync"


@dataclass(frozen=True)
class SyncState(Message):
    """Peer → the node that sent `Sync` with ``store``: the newest incarnation ``vinc`` of it, one past the highest
    request seq ``vseq`` and vote number ``vgrant`` of it this peer knows; this peer's ``held`` requests and those
    it recovers (``maybe`` held), as [rid, ts, areas]; the grants this peer (a voter) holds for the node's requests
    (``mine``) and the node's requests waiting here (``waits``); this peer's force-released incarnations
    (``forced``); the votes of the node this peer counts for its own requests (``votes``, [rid, vote number]: a
    rolled-back voter finds here a vote it does not hold); ``boot``: the boot of the `Sync` answered (the asker
    takes only answers to its current start: a delayed answer to its previous start, with the same store, is not
    one)."""

    store: int
    vinc: int
    vseq: int
    vgrant: int
    held: tuple[tuple[str, int, frozenset[str]], ...]
    maybe: tuple[tuple[str, int, frozenset[str]], ...]
    mine: tuple[tuple[str, int, frozenset[str]], ...]
    waits: tuple[tuple[str, int, frozenset[str]], ...]
    forced: tuple[tuple[str, int], ...]
    votes: tuple[tuple[str, int], ...] = ()
    boot: int = 0

    TAG: ClassVar[str] = "state"


@dataclass(frozen=True)
class OccupancyView(Message):
    """Committee voter → a node outside the committee: this voter's grants and waiting requests as [rid, ts, areas],
    oldest first, and the requests it saw finish lately (``done``), for the receiver's planning only (never for
    safety, docs/protocol.md "Occupancy views"). ``(inc, serial)`` orders one voter's views: ``inc`` its
    incarnation, ``serial`` counts its views in it."""

    inc: int
    serial: int
    grants: tuple[tuple[str, int, frozenset[str]], ...]
    queue: tuple[tuple[str, int, frozenset[str]], ...]
    done: tuple[str, ...] = ()

    TAG: ClassVar[str] = "view"


MESSAGE_TYPES: tuple[type[Message], ...] = (
    Request,
    Grant,
    Queued,
    Inquire,
    Relinquish,
    Held,
    Release,
    ReleaseAck,
    Probe,
    ForceRelease,
    ForceAck,
    Sync,
    SyncState,
    OccupancyView,
)
_BY_TAG: dict[str, type[Message]] = {cls.TAG: cls for cls in MESSAGE_TYPES}
_WIRE_NAMES = {"sender": "s", "lc": "c", "boot": "b"}
_KIND: dict[str, str] = {
    "sender": "id",
    "lc": "int",
    "inc": "int",
    "seq": "int",
    "ts": "int",
    "lwm": "int",
    "grant": "int",
    "areas": "areas",
    "keep": "areas",
    "rid": "rid",
    "blockers": "path",
    "path": "path",
    "initiator": "id",
    "courier": "id",
    "op": "id",
    "via": "rid",
    "store": "int",
    "recover": "int",
    "vinc": "int",
    "vseq": "int",
    "vgrant": "int",
    "held": "holdings",
    "maybe": "holdings",
    "mine": "holdings",
    "waits": "holdings",
    "forced": "pairs",
    "votes": "votes",
    "boot": "int",
    "auth": "token",
    "serial": "int",
    "grants": "entries",
    "queue": "entries",
    "done": "rids",
}
_FIELDS: dict[type[Message], tuple[str, ...]] = {cls: tuple(f.name for f in fields(cls)) for cls in MESSAGE_TYPES}


def _wire(name: str) -> str:
    return _WIRE_NAMES.get(name, name)


def _to_json(kind: str, value: Any) -> Any:
    if kind == "areas":
        return sorted(value)
    if kind == "path":
        return [[b.courier, b.rid, b.ts] for b in value]
    if kind in ("holdings", "entries"):
        return [[rid, ts, sorted(areas)] for rid, ts, areas in value]
    if kind in ("pairs", "votes"):
        return [list(item) for item in value]
    if kind == "rids":
        return list(value)
    return value


_LAYOUT: dict[type[Message], tuple[tuple[str, str, str], ...]] = {
    cls: tuple((name, _wire(name), _KIND[name]) for name in names) for cls, names in _FIELDS.items()
}
_ENCODER = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False)


def encode(message: Message) -> bytes:
    """The wire form of ``message``: compact UTF-8 JSON with ``v`` and ``t`` first."""
    obj: dict[str, Any] = {"v": VERSION, "t": message.TAG}
    for name, wire, kind in _LAYOUT[type(message)]:
        value = getattr(message, name)
        if kind == "token" and not value:
            continue  # an absent authorization is left out: the plain wire form is unchanged
        obj[wire] = value if kind in ("id", "int", "rid", "token") else _to_json(kind, value)
    data = _ENCODER.encode(obj).encode()
    if len(data) > MAX_MESSAGE_BYTES:
        raise MalformedMessage(f"{message.TAG} message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    return data


def _reject_constant(name: str) -> Any:
    raise MalformedMessage(f"non-finite number {name} in message")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        raise MalformedMessage("duplicate key in message")
    return obj


def _id(value: Any, where: str) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= MAX_ID_CHARS or not value.isprintable():
        raise MalformedMessage(f"{where}: expected an id (1..{MAX_ID_CHARS} printable characters), got {value!r}")
    return value


def _int(value: Any, where: str) -> int:
    if type(value) is not int or not 0 <= value <= MAX_INT:
        raise MalformedMessage(f"{where}: expected an integer in 0..2^53-1, got {value!r}")
    return value


def _rid(value: Any, where: str) -> str:
    rid = _id(value, where)
    owner, sep, seq = rid.rpartition("#")
    if not sep or not owner or not seq.isdigit() or not seq.isascii() or (len(seq) > 1 and seq[0] == "0"):
        raise MalformedMessage(f"{where}: request id {rid!r} is not '<courier>#<seq>'")
    return rid


def _areas(value: Any, where: str) -> frozenset[str]:
    if not isinstance(value, list) or len(value) > MAX_AREAS:
        raise MalformedMessage(f"{where}: expected a list of at most {MAX_AREAS} area ids")
    areas = frozenset(_id(a, where) for a in value)
    if len(areas) != len(value):
        raise MalformedMessage(f"{where}: repeated area id")
    return areas


def _path(value: Any, where: str) -> tuple[Blocker, ...]:
    if not isinstance(value, list) or len(value) > MAX_PATH:
        raise MalformedMessage(f"{where}: expected a list of at most {MAX_PATH} [courier, rid, ts] entries")
    out = []
    for item in value:
        if not isinstance(item, list) or len(item) != 3:
            raise MalformedMessage(f"{where}: entry {item!r} is not [courier, rid, ts]")
        courier, rid, ts = _id(item[0], where), _rid(item[1], where), _int(item[2], where)
        if request_owner(rid) != courier:
            raise MalformedMessage(f"{where}: request {rid!r} does not belong to {courier!r}")
        out.append(Blocker(courier, rid, ts))
    return tuple(out)


def _holdings(
    value: Any, where: str, limit: int = MAX_PATH
) -> tuple[tuple[str, int, frozenset[str]], ...]:
    if not isinstance(value, list) or len(value) > limit:
        raise MalformedMessage(f"{where}: expected a list of at most {limit} [rid, ts, areas] entries")
    out = []
    for item in value:
        if not isinstance(item, list) or len(item) != 3:
            raise MalformedMessage(f"{where}: entry {item!r} is not [rid, ts, areas]")
        out.append((_rid(item[0], where), _int(item[1], where), _areas(item[2], where)))
    if len({rid for rid, _, _ in out}) != len(out):
        raise MalformedMessage(f"{where}: repeated request id")
    return tuple(out)


def _entries(value: Any, where: str) -> tuple[tuple[str, int, frozenset[str]], ...]:
    return _holdings(value, where, MAX_VIEW_ENTRIES)


def _rids(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or len(value) > MAX_VIEW_ENTRIES:
        raise MalformedMessage(f"{where}: expected a list of at most {MAX_VIEW_ENTRIES} request ids")
    rids = tuple(_rid(item, where) for item in value)
    if len(set(rids)) != len(rids):
        raise MalformedMessage(f"{where}: repeated request id")
    return rids


def _pairs(value: Any, where: str) -> tuple[tuple[str, int], ...]:
    if not isinstance(value, list) or len(value) > MAX_PATH:
        raise MalformedMessage(f"{where}: expected a list of at most {MAX_PATH} [courier, incarnation] entries")
    out = []
    for item in value:
        if not isinstance(item, list) or len(item) != 2:
            raise MalformedMessage(f"{where}: entry {item!r} is not [courier, incarnation]")
        out.append((_id(item[0], where), _int(item[1], where)))
    return tuple(out)


def _votes(value: Any, where: str) -> tuple[tuple[str, int], ...]:
    if not isinstance(value, list) or len(value) > MAX_PATH:
        raise MalformedMessage(f"{where}: expected a list of at most {MAX_PATH} [rid, vote number] entries")
    out = []
    for item in value:
        if not isinstance(item, list) or len(item) != 2:
            raise MalformedMessage(f"{where}: entry {item!r} is not [rid, vote number]")
        out.append((_rid(item[0], where), _int(item[1], where)))
    return tuple(out)


def _token(value: Any, where: str) -> str:
    if not isinstance(value, str) or len(value) > MAX_TOKEN_CHARS or not (value.isascii() and value.isprintable()):
        raise MalformedMessage(f"{where}: expected at most {MAX_TOKEN_CHARS} printable ASCII characters")
    return value


_PARSE = {
    "token": _token,
    "id": _id, "int": _int, "rid": _rid, "areas": _areas, "path": _path, "holdings": _holdings, "pairs": _pairs,
    "votes": _votes, "entries": _entries, "rids": _rids,
}
_DECODER = json.JSONDecoder(object_pairs_hook=_no_duplicates, parse_constant=_reject_constant)
_EXPECTED_KEYS = {cls: frozenset({"v", "t", *(wire for _, wire, _ in layout)}) for cls, layout in _LAYOUT.items()}
_OPTIONAL_KEYS = {  # keys that may be absent (an empty authorization)
    cls: frozenset(wire for _, wire, kind in layout if kind == "token") for cls, layout in _LAYOUT.items()
}
_PARSERS = {
    cls: tuple((name, wire, _PARSE[kind], f"{cls.TAG}.{name}") for name, wire, kind in layout)
    for cls, layout in _LAYOUT.items()
}
_OWN_RID = (Relinquish, Held, Release)  # messages about the sender's own request


#: Well-formed messages remembered by their bytes (`decode`): one message sent to many nodes (a request to the
#: committee, an occupancy view to every node outside it) is parsed once per process, not once per receiver — what the
#: simulator, with every node in one process, gains from. Bounded: at most this many × `MAX_MESSAGE_BYTES`.
DECODE_CACHE_SIZE = 64


def decode(data: bytes, sender: str | None = None) -> Message:
    """Parse one wire message; ``sender`` (the transport-level sender, if known) must match its ``s`` field. A
    message is immutable, so equal bytes from the same sender give the same (remembered) object."""
    if type(data) is bytes and len(data) <= MAX_MESSAGE_BYTES:  # (no hash of an oversized payload)
        return _decode_bytes(data, sender)
    return _decode(data, sender)


@functools.lru_cache(maxsize=DECODE_CACHE_SIZE)
def _decode_bytes(data: bytes, sender: str | None) -> Message:
    return _decode(data, sender)  # (an exception is not cached: a malformed message costs its parse every time)


def _decode(data: bytes, sender: str | None) -> Message:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MalformedMessage(f"expected bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise MalformedMessage(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        text = bytes(data).decode("utf-8")
        obj = _DECODER.decode(text)
    except MalformedMessage:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise MalformedMessage(f"not UTF-8 JSON: {error}") from None
    if not isinstance(obj, dict):
        raise MalformedMessage("message is not a JSON object")
    version = obj.get("v")
    if type(version) is not int or version != VERSION:
        raise VersionMismatch(version)
    tag = obj.get("t")
    cls = _BY_TAG.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise MalformedMessage(f"unknown message type {tag!r}")
    expected = _EXPECTED_KEYS[cls]
    if obj.keys() != expected and not (obj.keys() <= expected and expected - obj.keys() <= _OPTIONAL_KEYS[cls]):
        extra, missing = sorted(set(obj) - expected), sorted(expected - set(obj) - _OPTIONAL_KEYS[cls])
        raise MalformedMessage(f"{tag} message: unexpected keys {extra}, missing keys {missing}")
    message = cls(**{name: parse(obj[wire], where) for name, wire, parse, where in _PARSERS[cls] if wire in obj})
    if sender is not None and message.sender != sender:
        raise MalformedMessage(f"{tag} message claims sender {message.sender!r} but came from {sender!r}")
    if isinstance(message, _OWN_RID) and request_owner(message.rid) != message.sender:  # type: ignore[attr-defined]
        raise MalformedMessage(f"{tag} message from {message.sender!r} about another courier's request")
    if isinstance(message, Probe) and (not message.path or message.path[0].courier != message.initiator):
        raise MalformedMessage("probe path does not start at its initiator")
    if isinstance(message, Probe) and sender is not None and request_owner(message.via) == sender:
        raise MalformedMessage("probe sent about the sender's own request")
    if isinstance(message, OccupancyView):
        granted, waiting = {e[0] for e in message.grants}, {e[0] for e in message.queue}
        if granted & waiting:
            raise MalformedMessage("view lists a request both as granted and as waiting")
        if (granted | waiting) & set(message.done):
            raise MalformedMessage("view lists a request both as finished and as granted or waiting")
    return message
