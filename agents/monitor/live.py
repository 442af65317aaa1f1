"""The live monitor: subscribes to ``minifab/<factory>/telemetry/**`` over Zenoh and feeds every record to an
`Auditor` (the same checks as `minifab audit`).

Agents publish each record they write, as its JSON line, on ``minifab/<factory>/telemetry/<courier>``. Zenoh
callbacks run on Zenoh threads and only hand the bytes to the asyncio loop (``loop.call_soon_threadsafe``); the
loop decodes, validates and puts records back in t order with a `ReorderBuffer` (records of different couriers
travel independently): a record is fed once one ``reorder_window`` seconds newer has arrived, or when nothing has
arrived for that long. A record arriving later than that is counted as ``late`` and fed anyway.

The live verdict is best effort: a subscriber may miss samples. The agents' own recordings are authoritative and
`minifab audit` on them is the final check.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from minifab.agents.monitor.auditor import Auditor
from minifab.agents.recording import Header, RecordingError, ReorderBuffer, record_from_dict
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.transport import open_session
from minifab.protocol.zenoh_config import SessionSettings

log = logging.getLogger("minifab.agents.monitor.live")

DEFAULT_REORDER_WINDOW = 0.25  # s
MAX_LOGGED_INVALID = 5


@dataclass
class LiveStats:
    received: int = 0
    fed: int = 0
    invalid: int = 0
    late: int = 0


def telemetry_selector(factory: str) -> str:
    """Every courier's telemetry key of ``factory``."""
    return f"{FactoryKeys(factory).prefix}/telemetry/**"


def monitor_settings(listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()) -> SessionSettings:
    """Peer mode; multicast scouting only when no endpoint is given."""
    return SessionSettings(listen=listen, connect=connect, multicast_scouting=not (listen or connect))


class LiveMonitor:
    """One Zenoh session subscribed to a factory's telemetry, feeding ``auditor`` from the asyncio loop."""

    def __init__(
        self, factory: str, auditor: Auditor, settings: SessionSettings | None = None, *,
        reorder_window: float = DEFAULT_REORDER_WINDOW,
        progress: Callable[[str], None] | None = None, progress_period: float = 1.0,
    ) -> None:
        self.keys = FactoryKeys(factory)
        self.factory = factory
        self.auditor = auditor
        self.settings = settings or monitor_settings()
        self.reorder_window = reorder_window
        self.progress = progress
        self.progress_period = progress_period
        self.stats = LiveStats()
        self.invalid_examples: list[str] = []
        self._buffer = ReorderBuffer(reorder_window)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session: zenoh.Session | None = None
        self._subscriber: Any = None
        self._last_arrival = 0.0
        self._waiters: list[tuple[Callable[[LiveMonitor], bool], asyncio.Future]] = []
        self._flush_handle: asyncio.TimerHandle | None = None
        self._inbox: collections.deque[tuple[str, bytes]] = collections.deque()  # Zenoh threads → loop
        self._drain_pending = False

    # --- Zenoh side (Zenoh threads): hand over to the loop only ------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Queue the sample; wake the loop only when no drain is pending (a burst costs one wake-up)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        self._inbox.append((str(sample.key_expr), sample.payload.to_bytes()))
        if not self._drain_pending:
            self._drain_pending = True
            with contextlib.suppress(RuntimeError):  # loop closing
                loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        self._drain_pending = False  # before popping: a sample queued from now on schedules another drain
        while self._inbox:
            key, data = self._inbox.popleft()
            self._receive(key, data)

    # --- loop side ---------------------------------------------------------------------------------------
    def _invalid(self, key: str, message: str) -> None:
        self.stats.invalid += 1
        if len(self.invalid_examples) < MAX_LOGGED_INVALID:
            self.invalid_examples.append(f"{key}: {message}")
            log.warning("%s: %s", key, message)

    def _receive(self, key: str, data: bytes) -> None:
        self.stats.received += 1
        self._last_arrival = self._loop.time() if self._loop else 0.0
        try:
            record = record_from_dict(json.loads(data))
        except RecordingError as error:
            self._invalid(key, str(error))
            return
        except (ValueError, UnicodeDecodeError) as error:
            self._invalid(key, f"not valid JSON ({error})")
            return
        if isinstance(record, Header):
            self._feed(record)
        else:
            courier = key.rsplit("/", 1)[-1]
            if record.courier != courier:
                self._invalid(key, f"record of courier {record.courier!r} published on {courier!r}'s key")
                return
            if self.reorder_window <= 0:
                self._feed(record)
            elif not self._buffer.push(record.t, record):
                self.stats.late += 1
                self._feed(record)
            else:
                for ready in self._buffer.pop_ready():
                    self._feed(ready)
                self._schedule_flush()
        self._notify()

    def _feed(self, record: Any) -> None:
        self.auditor.feed(record)
        self.stats.fed += 1

    def _schedule_flush(self) -> None:
        if self._flush_handle is None and self._loop is not None and len(self._buffer):
            self._flush_handle = self._loop.call_later(self.reorder_window, self._flush_if_idle)

    def _flush_if_idle(self) -> None:
        """Nothing newer for a whole window: what is buffered cannot be overtaken any more."""
        self._flush_handle = None
        if self._loop is None:
            return
        idle = self._loop.time() - self._last_arrival
        if idle >= self.reorder_window:
            self.flush()
        else:
            self._flush_handle = self._loop.call_later(self.reorder_window - idle, self._flush_if_idle)

    def flush(self) -> None:
        """Feed everything buffered (on idle and at shutdown)."""
        for record in self._buffer.drain():
            self._feed(record)
        self._notify()

    def _notify(self) -> None:
        if not self._waiters:
            return
        still = []
        for predicate, future in self._waiters:
            if future.done():
                continue
            if predicate(self):
                future.set_result(True)
            else:
                still.append((predicate, future))
        self._waiters = still

    async def wait_for(self, predicate: Callable[[LiveMonitor], bool], timeout: float) -> bool:
        """Wait until ``predicate(self)`` holds (checked after every received sample and flush); False on
        timeout."""
        if predicate(self):
            return True
        future = asyncio.get_running_loop().create_future()
        self._waiters.append((predicate, future))
        try:
            return await asyncio.wait_for(future, timeout)
        except TimeoutError:
            return predicate(self)

    # --- life cycle --------------------------------------------------------------------------------------
    @property
    def session(self) -> zenoh.Session | None:
        """The open session (None before `open` and after `close`), for other read-only queries."""
        return self._session

    def open(self) -> None:
        """Open the session and subscribe (from the loop thread)."""
        self._loop = asyncio.get_running_loop()
        self._session = open_session(self.settings)  # a Zenoh failure (a client's router unreachable): one line
        self._subscriber = self._session.declare_subscriber(telemetry_selector(self.factory), self._on_sample)

    def close(self) -> None:
        """Undeclare, close the session, then feed what is still buffered."""
        if self._flush_handle is not None:
            self._flush_handle.cancel()
            self._flush_handle = None
        if self._subscriber is not None:
            with contextlib.suppress(Exception):
                self._subscriber.undeclare()
            self._subscriber = None
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None
        self._drain()  # what the Zenoh threads queued before the session closed
        self.flush()

    def progress_line(self) -> str:
        s = self.stats
        return f"monitor {self.factory}: {self.auditor.progress_line()} received={s.received} late={s.late} " \
               f"invalid={s.invalid}"

    async def run(self, stop: asyncio.Event, duration: float | None = None) -> dict[str, Any]:
        """Monitor until ``stop`` is set (or ``duration`` seconds); return the summary."""
        self.open()
        if self.progress is not None:
            self.progress(f"monitor {self.factory}: subscribed to {telemetry_selector(self.factory)}")
        try:
            deadline = None if duration is None else self._loop.time() + duration
            last_line = ""
            while not stop.is_set():
                timeout = self.progress_period
                if deadline is not None:
                    timeout = min(timeout, deadline - self._loop.time())
                    if timeout <= 0:
                        break
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout)
                line = self.progress_line()
                if self.progress is not None and not stop.is_set() and line != last_line:
                    self.progress(line)  # only news: no repeated line while nothing arrives (start-up)
                    last_line = line
        finally:
            self.close()
        return self.summary()

    def summary(self) -> dict[str, Any]:
        summary = self.auditor.summary()
        summary["live"] = {
            "factory": self.factory, "received": self.stats.received, "fed": self.stats.fed,
            "late": self.stats.late, "invalid": self.stats.invalid, "invalid_examples": list(self.invalid_examples),
            "reorder_window_s": self.reorder_window,
        }
        return summary
