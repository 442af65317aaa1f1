"""`NodeRunner`: drive one sans-I/O `ReservationNode` from an asyncio loop over a `Transport`.

The runner owns time and I/O: it passes ``now`` (``time.monotonic``) into every node call, feeds received
bytes with their transport-level sender, ticks the node at ``next_deadline()``, executes ``Send`` outputs and
turns ``Granted``/``Refused`` into the results of `NodeRunner.acquire`. Every other output (``Released``,
``Deadlock``, …) and peer up/down changes go to the event streams of `NodeRunner.events`. It also answers the
introspection and operator queries of the transport (``reservations``, ``fleet``, ``force-release``).

Outputs are dispatched by class (``Send``, ``Granted``, ``Refused``, ``Deadlock`` of `minifab.protocol.outputs`;
any other output is only published), so a fake node in tests returns those same classes. The voter committee is the
node's business (``ReservationNode(..., voters=...)``): a ``Send`` to one voter is an ordinary unicast, and the
snapshot answered to ``reservations`` queries carries the node's ``voters`` and ``quorum``.

Storage faults: a store that cannot start (`StoreDamaged`, `StoreLocked`, `StoreFailure` from the node's ``start``)
ends `NodeRunner.start` with that error. A write that fails later (`StoreFailure`: disk full, I/O error) is logged
once; the node is never called again (no spin, no flood), the transport closes — the liveliness token goes, so an
operator can force-release the courier — and `StoreFailed` is published for the agents layer to stop the courier.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import AsyncIterator, Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from minifab.protocol.errors import ProtocolError
from minifab.protocol.keys import check_name
from minifab.protocol.outputs import Deadlock, Granted, Refused, Send
from minifab.protocol.store import StoreFailure
from minifab.protocol.transport import Handlers, Responder, Transport

__all__ = ["AcquireTimedOut", "ForceReleased", "IdentityConflict", "NodeRunner", "PeerChange", "RunnerStats",
           "StoreFailed", "to_jsonable"]

_log = logging.getLogger("minifab.protocol.runner")


@dataclass(frozen=True)
class PeerChange:
    """A roster peer's liveliness token appeared (``alive``) or vanished: liveness information only."""

    peer: str
    alive: bool


@dataclass(frozen=True)
class IdentityConflict:
    """Another process claims this node's id (`ZenohTransport` identity tokens); ``newer``: this process claimed it
    later, so it is the one that must stop (the agents layer stops it)."""

    claim: str
    newer: bool


@dataclass(frozen=True)
class StoreFailed:
    """The node's store could not be written (disk full, I/O error; ``message`` names the file): the node answers
    nothing more, keeps what it holds, and the runner closed the transport (its liveliness token is withdrawn, so
    an operator can force-release the courier). The agents layer stops the courier."""

    message: str


@dataclass(frozen=True)
class AcquireTimedOut:
    """`NodeRunner.acquire` gave up after its timeout; the request was withdrawn from the node."""

    request_id: Any
    areas: tuple[str, ...]
    reason: str = "timeout"


@dataclass(frozen=True)
class ForceReleased:
    """An operator force-released ``courier``'s areas at this node."""

    courier: str
    outputs: int


@dataclass
class RunnerStats:
    """What a `NodeRunner` did: node calls that raised, ticks, answers, messages."""

    node_errors: int = 0
    ticks: int = 0
    grants: int = 0
    refusals: int = 0
    deadlocks: int = 0
    sent: int = 0
    received: int = 0
    extra: dict[str, int] = field(default_factory=dict)


def to_jsonable(value: Any) -> Any:
    """Snapshots may hold sets, tuples and dataclasses; JSON wants lists and dicts."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, set | frozenset):
        return sorted((to_jsonable(v) for v in value), key=repr)
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: to_jsonable(getattr(value, k)) for k in value.__dataclass_fields__}
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


class NodeRunner:
    """An asyncio driver of one node; all methods run on the loop thread."""

    def __init__(
        self,
        node: Any,
        transport: Transport,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_output: Callable[[Any], None] | None = None,
        after_step: Callable[[], None] | None = None,
    ) -> None:
        """``on_output``: called with every output but `Send`; ``after_step``: called after every node call (a
        message, a timer, a request...) once its outputs are applied, e.g. to publish a view of the node's state."""
        self.node = node
        self.transport = transport
        self.clock = clock
        self.on_output = on_output
        self.after_step = after_step
        self.stats = RunnerStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at: float | None = None
        self._waiting: dict[Any, asyncio.Future[Any]] = {}
        self._streams: list[asyncio.Queue[Any]] = []
        self._tasks: set[asyncio.Task[Any]] = set()
        self._alive: set[str] = set()
        self._reschedule_pending = False
        self.closed = False
        self.failed = ""  # why the store failed (`StoreFailed`): the node is never called again
        self._stop_task: asyncio.Task[None] | None = None

    @property
    def node_id(self) -> str:
        """The node's id (the transport's)."""
        return self.transport.node_id

    @property
    def alive_peers(self) -> frozenset[str]:
        """Peers whose liveliness token is present now (telemetry only)."""
        return frozenset(self._alive)

    # ----------------------------------------------------------------------------------------- lifecycle
    async def start(self, before_send: Callable[[], None] | None = None) -> None:
        """Open the transport, then start the node (its first outputs may already be sends: ``before_send`` runs
        once the node has loaded its store, before they leave)."""
        self._loop = asyncio.get_running_loop()
        self.transport.open(
            self._loop,
            Handlers(on_message=self._on_message, on_peer=self._on_peer, on_query=self._on_query,
                     on_identity=self._on_identity),
        )
        try:  # a store that cannot start (damaged, or not writable) ends the start: nothing is answered
            outputs = list(self.node.start(self.clock()) or [])
        except ProtocolError as error:
            self.closed = True
            self.failed = str(error)
            self.transport.close()
            raise  # the caller says it, once
        if before_send is not None:
            before_send()
        self._apply(outputs)

    async def stop(self) -> None:
        """Cancel timers and pending acquisitions, close the transport (never from inside a callback)."""
        if self.closed:
            return
        self.closed = True
        if self._timer is not None:
            self._timer.cancel()
        for task in list(self._tasks):
            task.cancel()
        for future in self._waiting.values():
            if not future.done():
                future.cancel()
        self.transport.close()
        for queue in self._streams:
            queue.put_nowait(None)

    async def __aenter__(self) -> NodeRunner:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ------------------------------------------------------------------------------------------- requests
    async def acquire(self, areas: Iterable[str], timeout: float | None = None) -> Any:
        """Request ``areas``; return the node's ``Granted`` or ``Refused`` for it, or `AcquireTimedOut`
        (after withdrawing the request) when ``timeout`` seconds pass first."""
        areas = tuple(areas)
        request_id = self.submit(areas)
        return await self.wait_for(request_id, areas, timeout)

    def submit(self, areas: Sequence[str]) -> Any:
        """Send the request now; the answer is awaited with `wait_for`."""
        assert self._loop is not None, "runner not started"
        if self.failed:
            raise StoreFailure(self.failed)
        now = self.clock()
        try:
            request_id, outputs = self.node.request(tuple(areas), now)
        except StoreFailure as error:
            self._store_failed(error)
            raise
        self._waiting.setdefault(request_id, self._loop.create_future())
        self._apply(outputs)
        if getattr(self.node, "flush_after_request", False):  # write the record while the request is in flight
            self._step(lambda t: self.node.flush(t))
        return request_id

    async def wait_for(self, request_id: Any, areas: Sequence[str], timeout: float | None = None) -> Any:
        """The ``Granted`` or ``Refused`` of a `submit`-ted request, or `AcquireTimedOut` (withdrawn) after
        ``timeout`` seconds."""
        future = self._waiting.get(request_id)
        if future is None:
            raise KeyError(f"request {request_id!r} was not submitted through this runner, or already awaited")
        try:
            return await asyncio.wait_for(asyncio.shield(future), timeout)
        except TimeoutError:
            if future.done() and not future.cancelled():
                return future.result()  # answered at the very moment of the timeout
            self.withdraw(request_id)
            if future.done() and not future.cancelled() and isinstance(future.result(), Granted):
                return future.result()  # a held request cannot be withdrawn: report its grant
            return AcquireTimedOut(request_id, tuple(areas))
        finally:
            self._waiting.pop(request_id, None)

    def release(self, areas: Iterable[str], before_send: Callable[[], None] | None = None) -> None:
        """Release held areas (only once physically out of them, or committed never to re-enter). ``before_send``
        runs once the release is on disk and before its messages leave: a caller that records the release there
        (the agents' recording) never shows a release its store does not hold, nor misses one a voter saw."""
        areas = tuple(areas)
        self._step(lambda now: self.node.release(areas, now), before_send)

    def withdraw(self, request_id: Any) -> None:
        """Abandon a pending request (its waiter gets the node's ``Refused``)."""
        self._step(lambda now: self.node.withdraw(request_id, now))

    def force_release(self, courier: str, auth: str = "") -> int:
        """Operator action: drop every grant this node holds for ``courier`` (logged); ``auth``: the operator's
        signed authorization (`minifab.protocol.operator_auth`), which a node with a force authority requires."""
        _log.warning("operator force-release of courier %s at node %s", courier, self.node_id)
        now = self.clock()
        # ProtocolError: bad courier, or an authorization the node's force authority refuses
        outputs = list((self.node.force_release(courier, now, auth) if auth else self.node.force_release(courier, now))
                       or [])
        self._apply(outputs)
        self._publish(ForceReleased(courier, len(outputs)))
        return len(outputs)

    def snapshot(self) -> dict[str, Any]:
        """The node's snapshot, JSON-able, with this runner's ``alive_peers``."""
        snap = to_jsonable(self.node.snapshot())
        if not isinstance(snap, dict):
            snap = {"snapshot": snap}
        snap.setdefault("node", self.node_id)
        snap["alive_peers"] = sorted(self._alive)
        stats = getattr(self.transport, "stats", None)
        if hasattr(stats, "__dataclass_fields__"):
            snap["transport"] = to_jsonable(stats)  # what the transport dropped before the node saw it
        return snap

    def events(self) -> AsyncIterator[Any]:
        """A new stream of every non-``Send`` output and every `PeerChange`, from now on (ends at `stop`)."""
        queue: asyncio.Queue[Any] = asyncio.Queue()
        self._streams.append(queue)

        async def stream() -> AsyncIterator[Any]:
            try:
                while (item := await queue.get()) is not None:
                    yield item
            finally:
                with contextlib.suppress(ValueError):
                    self._streams.remove(queue)

        return stream()

    # ------------------------------------------------------------------------------------------ internals
    def _step(self, call: Callable[[float], Any], before_apply: Callable[[], None] | None = None) -> list[Any]:
        """Run one node call with the current time (its durable changes are committed when it returns), then
        ``before_apply`` if given (not when the call raised), then apply its outputs and reschedule."""
        if self.closed or self.failed:
            return []
        try:
            result = call(self.clock())
        except StoreFailure as error:
            self._store_failed(error)
            return []
        except Exception:
            self.stats.node_errors += 1
            _log.exception("node %s raised; input dropped", self.node_id)
            result, before_apply = [], None
        outputs = list(result or [])
        if before_apply is not None:
            before_apply()
        self._apply(outputs)
        return outputs

    def _store_failed(self, error: StoreFailure) -> None:
        """Say once what happened and where; never call the node again; withdraw the liveliness token (the
        transport closes, from the loop, outside any callback) and tell the agents layer (`StoreFailed`)."""
        if self.failed:
            return
        self.failed = str(error)
        self.stats.node_errors += 1
        _log.error(
            "node %s stopped: %s; it keeps what it holds, answers nothing more and withdraws its liveliness token"
            " (an operator can now force-release it)", self.node_id, self.failed,
        )
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._loop is not None:
            self._stop_task = self._loop.create_task(self.stop())
        self._publish(StoreFailed(self.failed))

    def _apply(self, outputs: Iterable[Any]) -> None:
        for output in outputs:
            match output:
                case Send(to=to, data=data):
                    self.stats.sent += 1
                    try:
                        self.transport.send(to, data)
                    except Exception:
                        _log.exception("send to %s failed; the protocol retransmits", to)
                    continue
                case Granted():
                    self.stats.grants += 1
                    self._answer(output)
                case Refused():
                    self.stats.refusals += 1
                    self._answer(output)
                case Deadlock():
                    self.stats.deadlocks += 1
            self._publish(output)
        self._reschedule()
        if self.after_step is not None:  # every node call's outputs pass here (steps, submit, force_release)
            try:
                self.after_step()
            except Exception:
                _log.exception("after_step of node %s failed", self.node_id)

    def _answer(self, result: Granted | Refused) -> None:
        """Resolve the `acquire` / `wait_for` of ``result``'s request, if one waits."""
        future = self._waiting.get(result.request_id)
        if future is not None and not future.done():
            future.set_result(result)

    def _publish(self, event: Any) -> None:
        if self.on_output is not None:
            try:
                self.on_output(event)
            except Exception:
                _log.exception("output hook failed")
        for queue in self._streams:
            queue.put_nowait(event)

    def _reschedule(self) -> None:
        """Coalesced: the tick timer is recomputed once per loop iteration, not once per message."""
        if self._reschedule_pending or self.closed or self._loop is None:
            return
        self._reschedule_pending = True
        self._loop.call_soon(self._reschedule_now)

    def _reschedule_now(self) -> None:
        self._reschedule_pending = False
        if self.closed or self._loop is None:
            return
        deadline = self.node.next_deadline()
        if deadline == self._timer_at and self._timer is not None:
            return
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_at = deadline
        if deadline is not None:
            delay = max(0.0, deadline - self.clock())
            self._timer = self._loop.call_later(delay, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = None
        self._timer_at = None
        self.stats.ticks += 1
        self._step(lambda now: self.node.tick(now))

    def _on_message(self, data: bytes, sender: str) -> None:
        self.stats.received += 1
        self._step(lambda now: self.node.receive(data, sender, now))

    def _on_peer(self, peer: str, alive: bool) -> None:
        if alive:
            self._alive.add(peer)
        else:
            self._alive.discard(peer)
        if hasattr(self.node, "peer_liveliness"):
            self._step(lambda now: self.node.peer_liveliness(peer, alive, now))
        self._publish(PeerChange(peer, alive))

    def _on_identity(self, claim: str, newer: bool) -> None:
        self._publish(IdentityConflict(claim, newer))

    def _on_query(self, kind: str, subject: str, payload: bytes, responder: Responder) -> None:
        if kind == "reservations":
            try:
                responder.reply(json.dumps(self.snapshot()).encode())
            finally:
                responder.finish()
        elif kind == "fleet":
            task = asyncio.ensure_future(self._answer_fleet(responder))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
        elif kind == "force-release":
            try:
                try:
                    request = json.loads(payload)
                    courier, auth = request["courier"], request.get("auth", "")
                    check_name(courier, "courier")
                    if not isinstance(auth, str):
                        raise TypeError("auth must be a string")
                except (ValueError, KeyError, TypeError, UnicodeDecodeError, ProtocolError) as error:
                    answer = {"node": self.node_id, "error": f"bad force-release payload: {error}"}
                else:
                    try:
                        count = self.force_release(courier, auth)
                    except ProtocolError as error:
                        answer = {"node": self.node_id, "courier": courier, "error": str(error)}
                    else:
                        answer = {"node": self.node_id, "courier": courier, "released": True, "outputs": count}
                responder.reply(json.dumps(answer).encode())
            finally:
                responder.finish()
        else:
            responder.finish()

    async def _answer_fleet(self, responder: Responder) -> None:
        """Relay: ask every node reachable from here for its snapshot (Zenoh peers do not relay queries)."""
        try:
            replies = await self.transport.query("reservations", timeout=1.0)
            snapshots = []
            for raw in replies:
                with contextlib.suppress(ValueError, UnicodeDecodeError):
                    snapshots.append(json.loads(raw))
            if not any(isinstance(s, dict) and s.get("node") == self.node_id for s in snapshots):
                snapshots.append(self.snapshot())
            responder.reply(json.dumps(snapshots).encode())
        finally:
            responder.finish()
