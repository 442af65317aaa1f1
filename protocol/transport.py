"""Transports carrying protocol bytes between nodes: the `Transport` interface, Zenoh, an in-memory fake.

A transport delivers into an asyncio loop, never into the node directly: every Zenoh callback only calls
``loop.call_soon_threadsafe`` (a slow callback would stall the whole Zenoh session), and the session is
opened, used and closed from the loop thread, never inside a callback.

Reliability (docs/transport.md): protocol publishers are ``RELIABLE`` with ``BLOCK`` congestion control.
That is hop-by-hop reliability only, and BLOCK closes a link whose queue stays full for 5 s, so the protocol
core itself retransmits and handles duplicates idempotently; the transport adds no retries.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import zenoh

from minifab.protocol.errors import ProtocolError
from minifab.protocol.ingress import DropLog
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.messages import MAX_MESSAGE_BYTES
from minifab.protocol.zenoh_config import SessionSettings, build_config

__all__ = [
    "DuplicateIdentity",
    "Handlers",
    "InMemoryHub",
    "InMemoryTransport",
    "MessageHandler",
    "PeerHandler",
    "QueryHandler",
    "Responder",
    "Transport",
    "TransportError",
    "TransportStats",
    "ZenohTransport",
    "decode_json_replies",
    "open_client_session",
    "open_session",
    "query_blocking",
]

_log = logging.getLogger("minifab.protocol.transport")


class TransportError(ProtocolError):
    """The transport cannot start (bad or busy endpoint, Zenoh failure)."""


class DuplicateIdentity(TransportError):
    """Another process with this node's id is reachable on the network (its identity token is present)."""


MessageHandler = Callable[[bytes, str], None]
"""``(data, sender)``: ``sender`` is the transport-level identity (from the key, not from the payload)."""
PeerHandler = Callable[[str, bool], None]
"""``(peer, alive)`` from liveliness tokens: for liveness and telemetry, never for safety."""
IdentityHandler = Callable[[str, bool], None]
"""``(claim, newer)``: another process claims this node's id; ``newer``: this process claimed it later (it is the
one that must stop)."""


class Responder(Protocol):
    """One pending query: reply zero or more times, then finish."""

    def reply(self, payload: bytes) -> None:
        """Send one reply."""

    def finish(self) -> None:
        """No more replies: the querier's wait ends."""


QueryHandler = Callable[[str, str, bytes, Responder], None]
"""``(kind, subject, payload, responder)``; kind is ``reservations``, ``fleet`` or ``force-release``."""


def _ignore_peer(peer: str, alive: bool) -> None:
    """The default `Handlers.on_peer`: liveliness news is ignored."""


def _ignore_identity(claim: str, newer: bool) -> None:
    """The default `Handlers.on_identity`: the transport only logs and counts."""


@dataclass
class Handlers:
    """The callbacks a transport delivers to (all on the event loop's thread)."""

    on_message: MessageHandler
    on_peer: PeerHandler = _ignore_peer
    on_query: QueryHandler | None = None
    on_identity: IdentityHandler = _ignore_identity


@dataclass
class TransportStats:
    """Counters of protocol messages; a broadcast counts once per other roster peer."""

    sent: int = 0
    sent_bytes: int = 0
    received: int = 0
    dropped_unknown_sender: int = 0
    dropped_backlog: int = 0
    dropped_oversize: int = 0  # payloads above MAX_MESSAGE_BYTES, dropped in the Zenoh thread, never copied
    dropped_own_id: int = 0  # messages on a key of this node's own id: another process claims it
    identity_conflicts: int = 0  # other processes' claims of this node's id seen while running


class Transport(Protocol):
    """What `NodeRunner` needs from a transport."""

    node_id: str
    stats: TransportStats

    def open(self, loop: asyncio.AbstractEventLoop, handlers: Handlers) -> None:
        """Start delivering messages, peer changes and queries to ``handlers`` on ``loop``."""

    def send(self, to: str | None, data: bytes) -> None:
        """Send ``data`` to peer ``to`` (``None``: every other roster peer); best effort, never blocks."""

    async def query(self, kind: str, payload: bytes = b"", timeout: float = 2.0) -> list[bytes]:
        """Ask every reachable node's ``kind`` queryable; the replies that arrive within ``timeout``."""

    def close(self) -> None:
        """Stop delivering and release the transport's resources."""


# ----------------------------------------------------------------------------------------------- Zenoh


@dataclass
class _ZenohResponder:
    query: zenoh.Query
    key: str

    def reply(self, payload: bytes) -> None:
        self.query.reply(self.key, payload)

    def finish(self) -> None:
        self.query.drop()


class ZenohTransport:
    """One Zenoh session per node: publishers, inbox subscribers, liveliness, queryables."""

    def __init__(
        self,
        factory: str,
        node_id: str,
        roster: Sequence[str],
        settings: SessionSettings | None = None,
        max_backlog: int = 50_000,
        identity_wait: float = 0.2,
    ) -> None:
        """``identity_wait``: seconds `open` waits for other processes' claims of ``node_id`` before it claims
        the id itself (a duplicate found then: `DuplicateIdentity`; 0: no check at open, only the detection of a
        claim that appears later, `Handlers.on_identity`)."""
        self.keys = FactoryKeys(factory)
        self.node_id = node_id
        self.keys.alive(node_id)  # validates the name
        self.roster = tuple(roster)
        self._peers = frozenset(self.roster) - {node_id}
        self.settings = settings or SessionSettings()
        self.stats = TransportStats()
        self.session: zenoh.Session | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handlers: Handlers | None = None
        self._publishers: dict[str | None, zenoh.Publisher] = {}
        self._declared: list[object] = []
        self._token: zenoh.LivelinessToken | None = None
        self._inbox: deque[tuple[str, bytes]] = deque()
        self._inbox_lock = threading.Lock()
        self._drain_scheduled = False
        self.max_backlog = max_backlog
        self.identity_wait = identity_wait
        #: This process's claim of ``node_id``: start time (ns), host, pid, random; an older claim sorts first.
        self.claim = f"{time.time_ns():020d}-{_HOST}-{os.getpid()}-{os.urandom(4).hex()}"
        self._claim_token: zenoh.LivelinessToken | None = None
        self._drops = DropLog(_log, node_id)
        self._drops_lock = threading.Lock()  # the Zenoh threads share `_drops` for the drops they count

    # Zenoh callbacks run on Zenoh threads: they only hand over to the loop.
    def _post(self, fn: Callable[..., None], *args: object) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # loop closing
            loop.call_soon_threadsafe(fn, *args)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Cheap checks first, in the Zenoh thread (size before copying the payload, then the key's sender); queue
        the sample; wake the loop only if no drain is already scheduled (one wake-up per burst)."""
        size = len(sample.payload)
        key = str(sample.key_expr)
        if size > MAX_MESSAGE_BYTES:
            with self._drops_lock:
                self.stats.dropped_oversize += 1
                self._drops.drop("oversize", self.keys.sender_of(key) or key, f"{size} bytes > {MAX_MESSAGE_BYTES}",
                                 time.monotonic())
            return
        sender = self.keys.sender_of(key)
        if sender is None or sender == self.node_id or sender not in self._peers:
            with self._drops_lock:
                if sender != self.node_id:
                    self.stats.dropped_unknown_sender += 1
                    self._drops.drop("unknown_sender", sender or key, "not a roster peer", time.monotonic())
                else:
                    self.stats.dropped_own_id += 1
                    self._drops.once("own_id", key, f"a message on {key}: another process uses this node's id")
            return
        item = (sender, sample.payload.to_bytes())
        with self._inbox_lock:
            if len(self._inbox) >= self.max_backlog:
                self.stats.dropped_backlog += 1  # the protocol retransmits; memory stays bounded
                return
            self._inbox.append(item)
            if self._drain_scheduled:
                return
            self._drain_scheduled = True
        self._post(self._drain)

    def _drain(self) -> None:
        with self._inbox_lock:
            items = list(self._inbox)
            self._inbox.clear()
            self._drain_scheduled = False
        for sender, data in items:
            self._deliver(sender, data)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._post(self._peer, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _on_query(self, kind: str) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._post(self._answer, kind, str(query.key_expr), payload, query)

        return callback

    # Loop-side handlers.
    def _deliver(self, sender: str, data: bytes) -> None:
        if self._handlers is None:
            return
        self.stats.received += 1
        self._handlers.on_message(data, sender)

    def _on_claim(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._post(self._identity, str(sample.key_expr))

    def _identity(self, key: str) -> None:
        """Another process's claim of this node's id appeared: the newer claim's process must stop."""
        claim = self.keys.claim_of(key)
        if claim is None or claim == self.claim or self._handlers is None or _stale(claim):
            return
        self.stats.identity_conflicts += 1
        newer = self.claim > claim
        who = "this process claimed it later and must stop" if newer else "that process claimed it later"
        with self._drops_lock:
            self._drops.once("identity", claim, f"another process claims node id {self.node_id!r} ({key}): {who}")
        self._handlers.on_identity(claim, newer)

    def _claims(self, session: zenoh.Session) -> list[str]:
        """The identity tokens of other processes claiming ``node_id`` now (waits ``identity_wait`` s at most)."""
        replies = session.liveliness().get(self.keys.identities(self.node_id), timeout=self.identity_wait)
        return [str(r.ok.key_expr) for r in replies if r.ok is not None]

    def _peer(self, key: str, alive: bool) -> None:
        peer = self.keys.node_of_alive(key)
        if peer is None or peer == self.node_id or self._handlers is None:
            return
        self._handlers.on_peer(peer, alive)

    def _answer(self, kind: str, key: str, payload: bytes, query: zenoh.Query) -> None:
        responder = _ZenohResponder(query, key)
        if self._handlers is None or self._handlers.on_query is None:
            responder.finish()
            return
        try:
            self._handlers.on_query(kind, self.keys.last_chunk(key), payload, responder)
        except Exception:
            _log.exception("query %s on %s failed", kind, key)
            responder.finish()

    # Interface.
    def open(self, loop: asyncio.AbstractEventLoop, handlers: Handlers) -> None:
        """Open the session; refuse (`DuplicateIdentity`) if another process reachable now claims this node's id;
        declare everything, the identity claim, then the liveliness token last (whoever sees it reaches us)."""
        session = open_session(self.settings)
        keys = self.keys
        others = [k for k in self._claims(session) if keys.claim_of(k) != self.claim and not _stale(keys.claim_of(k))
                  ] if self.identity_wait > 0 else []
        if others:
            with contextlib.suppress(Exception):
                session.close()
            raise DuplicateIdentity(
                f"another process with node id {self.node_id!r} is reachable on the network (identity token "
                f"{others[0]}): refusing to start; stop that process or give this one another id"
            )
        self._loop, self._handlers = loop, handlers
        self.session = session
        self._declared.append(session.declare_subscriber(keys.inbox(self.node_id), self._on_sample))
        self._declared.append(session.declare_subscriber(keys.broadcasts(), self._on_sample))
        self._declared.append(
            session.declare_queryable(keys.reservations(self.node_id), self._on_query("reservations"))
        )
        self._declared.append(session.declare_queryable(keys.fleet(self.node_id), self._on_query("fleet")))
        self._declared.append(
            session.declare_queryable(keys.force_release(self.node_id), self._on_query("force-release"))
        )
        reliable = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE,
            "allowed_destination": zenoh.Locality.REMOTE,
            "express": True,
        }
        self._publishers[None] = session.declare_publisher(keys.broadcast(self.node_id), **reliable)
        for peer in self.roster:
            if peer != self.node_id:
                self._publishers[peer] = session.declare_publisher(keys.directed(peer, self.node_id), **reliable)
        self._declared.append(session.liveliness().declare_subscriber(keys.alive_all(), self._on_alive, history=True))
        self._claim_token = session.liveliness().declare_token(keys.identity(self.node_id, self.claim))
        self._declared.append(
            session.liveliness().declare_subscriber(keys.identities(self.node_id), self._on_claim, history=True)
        )
        self._token = session.liveliness().declare_token(keys.alive(self.node_id))

    def send(self, to: str | None, data: bytes) -> None:
        """Publish ``data`` on ``to``'s directed key (``None``: on this node's broadcast key)."""
        if to == self.node_id:
            return
        publisher = self._publishers.get(to)
        if publisher is None:
            if self.session is None:
                return
            publisher = self.session.declare_publisher(
                self.keys.directed(to, self.node_id),  # type: ignore[arg-type]
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            self._publishers[to] = publisher
        publisher.put(data)
        copies = max(1, len(self.roster) - 1) if to is None else 1
        self.stats.sent += copies
        self.stats.sent_bytes += copies * len(data)

    async def query(self, kind: str, payload: bytes = b"", timeout: float = 2.0) -> list[bytes]:
        """Every reply of a ``reservations`` or ``fleet`` query to all reachable nodes."""
        session = self.session
        if session is None:
            return []
        if kind == "reservations":
            selector = self.keys.reservations_all()
        elif kind == "fleet":
            selector = self.keys.fleet_all()
        else:
            raise ValueError(f"query kind {kind!r}: must be reservations or fleet")
        return await asyncio.to_thread(_collect, session, selector, payload, timeout)

    def close(self) -> None:
        """Undeclare the token first (peers see us leave), then everything, then close the session."""
        if self.session is None:
            return
        self._handlers = None
        _CLOSED_CLAIMS.add(self.claim)  # peers may still hold the token for a moment: never a duplicate of ours
        for token in (self._token, self._claim_token):
            with contextlib.suppress(Exception):
                if token is not None:
                    token.undeclare()
        for entity in [*self._declared, *self._publishers.values()]:
            with contextlib.suppress(Exception):
                entity.undeclare()  # type: ignore[attr-defined]
        self._declared.clear()
        self._publishers.clear()
        with contextlib.suppress(Exception):
            self.session.close()
        self.session = None


#: When this process imported the transport (claims of this host and pid made before are a former process's).
_PROCESS_START_NS = time.time_ns()
#: Claims of transports of this process that were closed (a node restarted in the same process is not refused).
_CLOSED_CLAIMS: set[str] = set()
#: This host's name as a key chunk (in identity claims).
_HOST = "".join(ch if ch.isalnum() or ch in "-._" else "_" for ch in socket.gethostname()) or "host"


def _stale(claim: str | None) -> bool:
    """Whether ``claim`` was made by a process of this host that is gone (its token outlives it on peers that have
    not yet seen its links drop, e.g. after a SIGKILL), or by a transport of this process that was closed: such a
    claim never blocks a restart."""
    if claim in _CLOSED_CLAIMS:
        return True
    parts = (claim or "").split("-")
    if len(parts) < 4 or "-".join(parts[1:-2]) != _HOST or not parts[-2].isdigit():
        return False
    pid = int(parts[-2])
    if pid == os.getpid():  # this pid's former owner is gone, or the claim is this process's own (another node)
        return parts[0].isdigit() and int(parts[0]) < _PROCESS_START_NS
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def _collect(session: zenoh.Session, selector: str, payload: bytes, timeout: float) -> list[bytes]:
    """Blocking: every OK reply of one query (run in a worker thread, never in a callback)."""
    replies = session.get(
        selector,
        payload=payload or None,
        timeout=timeout,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    out: list[bytes] = []
    for reply in replies:
        if reply.ok is not None:
            out.append(reply.ok.payload.to_bytes())
    return out


def open_session(settings: SessionSettings) -> zenoh.Session:
    """Open a session; a Zenoh failure (e.g. a listen endpoint in use) becomes a one-line `TransportError`."""
    try:
        return zenoh.open(build_config(settings))
    except zenoh.ZError as error:
        raise TransportError(
            f"cannot open a Zenoh session (listen {list(settings.listen)}, connect {list(settings.connect)}): "
            f"{str(error).splitlines()[0] if str(error) else error!r}"
        ) from None


def open_client_session(settings: SessionSettings) -> zenoh.Session:
    """A session for operator commands (``minifab reservations`` / ``release``)."""
    return open_session(settings)


def query_blocking(session: zenoh.Session, selector: str, payload: bytes = b"", timeout: float = 2.0) -> list[bytes]:
    """Query ``selector`` and wait (at most ``timeout`` seconds) for the replies (raw payloads)."""
    return _collect(session, selector, payload, timeout)


def decode_json_replies(replies: list[bytes]) -> list[dict]:
    """The JSON objects among ``replies`` (a reply holding a list contributes its objects); others are dropped."""
    out = []
    for raw in replies:
        try:
            value = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            _log.warning("dropped a reply that is not JSON (%d bytes)", len(raw))
            continue
        if isinstance(value, dict):
            out.append(value)
        elif isinstance(value, list):
            out.extend(v for v in value if isinstance(v, dict))
    return out


# -------------------------------------------------------------------------------------- in-memory fake


@dataclass
class InMemoryHub:
    """Connects `InMemoryTransport`s of one loop; ``blocked`` pairs emulate a partition; messages are
    delivered with ``loop.call_soon`` (asynchronously, in order)."""

    members: dict[str, InMemoryTransport] = field(default_factory=dict)
    blocked: set[frozenset[str]] = field(default_factory=set)

    def reachable(self, a: str, b: str) -> bool:
        """Whether ``a`` and ``b`` can exchange messages now."""
        return frozenset((a, b)) not in self.blocked

    def partition(self, *groups: Sequence[str]) -> None:
        """Block every pair of members in different ``groups``."""
        self.blocked = {frozenset((a, b)) for i, g in enumerate(groups) for h in groups[i + 1 :] for a in g for b in h}

    def heal(self) -> None:
        """End every partition."""
        self.blocked.clear()


class InMemoryTransport:
    """Fake transport for runner unit tests: same interface, no Zenoh."""

    def __init__(self, hub: InMemoryHub, node_id: str, roster: Sequence[str]) -> None:
        self.hub, self.node_id, self.roster = hub, node_id, tuple(roster)
        self.stats = TransportStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.handlers: Handlers | None = None

    def open(self, loop: asyncio.AbstractEventLoop, handlers: Handlers) -> None:
        """Join the hub; every member already there and this one see each other come alive."""
        self._loop, self.handlers = loop, handlers
        for other in self.hub.members.values():
            if other.handlers is not None:
                loop.call_soon(other.handlers.on_peer, self.node_id, True)
                loop.call_soon(handlers.on_peer, other.node_id, True)
        self.hub.members[self.node_id] = self

    def send(self, to: str | None, data: bytes) -> None:
        """Deliver ``data`` to ``to`` (``None``: every other roster member) on the loop, if reachable."""
        targets = [p for p in self.roster if p != self.node_id] if to is None else [to]
        for target in targets:
            self.stats.sent += 1
            self.stats.sent_bytes += len(data)
            other = self.hub.members.get(target)
            if other is None or other.handlers is None or not self.hub.reachable(self.node_id, target):
                continue
            assert self._loop is not None
            self._loop.call_soon(other._receive, data, self.node_id)

    def _receive(self, data: bytes, sender: str) -> None:
        if self.handlers is not None:
            self.stats.received += 1
            self.handlers.on_message(data, sender)

    async def query(self, kind: str, payload: bytes = b"", timeout: float = 2.0) -> list[bytes]:
        """Ask every reachable member's query handler; the replies given within ``timeout``."""
        loop = asyncio.get_running_loop()
        replies: list[bytes] = []
        pending: list[asyncio.Future[None]] = []
        for other in list(self.hub.members.values()):
            if other.handlers is None or other.handlers.on_query is None:
                continue
            if not self.hub.reachable(self.node_id, other.node_id):
                continue
            done: asyncio.Future[None] = loop.create_future()
            pending.append(done)
            other.handlers.on_query(kind, other.node_id, payload, _ListResponder(replies, done))
        if pending:
            await asyncio.wait(pending, timeout=timeout)
        return replies

    def close(self) -> None:
        """Leave the hub; the others see this node's liveliness vanish."""
        if self.handlers is None:
            return
        self.handlers = None
        self.hub.members.pop(self.node_id, None)
        assert self._loop is not None
        for other in self.hub.members.values():
            if other.handlers is not None:
                self._loop.call_soon(other.handlers.on_peer, self.node_id, False)


@dataclass
class _ListResponder:
    replies: list[bytes]
    done: asyncio.Future[None]

    def reply(self, payload: bytes) -> None:
        self.replies.append(payload)

    def finish(self) -> None:
        if not self.done.done():
            self.done.set_result(None)
