"""The test process's view of a running factory: a Zenoh subscriber to its telemetry, fed through a live `Auditor`.

The handle of a real factory (`minifab.testing.factory`) joins the factory's mesh as one more peer (it connects to
the agents' endpoints, multicast scouting off) and subscribes to ``minifab/<factory>/telemetry/**``. The Zenoh
callback only hands the bytes over; one worker thread decodes each record, keeps the areas every courier holds (from
its grant and release records), feeds a live `Auditor` and wakes every waiter (`TelemetryWatch.wait_until`). Waits
end on a record or on their timeout, never on a sleep. Telemetry is best effort: the verdict of a test comes from the
agents' own files, audited at the end; the live view is for waiting.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["TelemetryWatch"]

T = TypeVar("T")
#: Longest a wait blocks before it re-checks whether the watch was closed.
CHECK = 0.25
#: Telemetry records kept for `TelemetryWatch.wait_record` (about 25 s of 4 couriers' states).
KEEP = 10_000


class TelemetryWatch:
    """Telemetry of factory ``factory`` from the agents at ``endpoints``, audited live on ``layout``."""

    def __init__(self, factory: str, endpoints: Sequence[str], layout: Any) -> None:
        import zenoh

        from minifab.agents.monitor.auditor import AuditGeometry, Auditor
        from minifab.protocol.keys import FactoryKeys
        from minifab.protocol.zenoh_config import SessionSettings, build_config

        self.cond = threading.Condition()
        self.held: dict[str, set[str]] = {}
        self.dead: set[str] = set()  # couriers killed and not restarted: `settle`d from their recordings
        self.last_state: dict[str, dict] = {}
        self.records = 0
        self.recent: deque[tuple[int, dict]] = deque(maxlen=KEEP)  # (sequence number, record as decoded JSON)
        self.auditor = Auditor(AuditGeometry.from_layout(layout))
        self.closed = False
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._worker = threading.Thread(target=self._work, daemon=True, name=f"telemetry-{factory}")
        self._worker.start()
        self.session = zenoh.open(build_config(SessionSettings(connect=tuple(endpoints))))
        self.keys = FactoryKeys(factory)
        selector = f"{self.keys.prefix}/telemetry/**"
        self.subscriber = self.session.declare_subscriber(selector, self._on_sample)

    def _on_sample(self, sample: Any) -> None:  # Zenoh thread: hand over only
        self._inbox.put(sample.payload.to_bytes())

    def _work(self) -> None:
        from minifab.agents.recording import RecordingError, record_from_dict

        while True:
            data = self._inbox.get()
            if data is None:
                return
            try:
                value = json.loads(data)
                record = record_from_dict(value)
            except (ValueError, RecordingError):
                continue
            with self.cond:
                self.records += 1
                self.recent.append((self.records, value))
                kind = value.get("type")
                courier = value.get("courier")
                if courier in self.dead:
                    pass  # a late sample of a dead courier's life: its recording said the last word (`settle`)
                elif kind == "grant":
                    self.held.setdefault(courier, set()).add(value["area"])
                elif kind == "release":
                    self.held.setdefault(courier, set()).discard(value["area"])
                elif kind == "state":
                    self.last_state[courier] = value
                self.auditor.feed(record)
                self.cond.notify_all()

    def ready(self, couriers: Sequence[str], timeout: float) -> None:
        """Block until every courier answered a query of its reservations: the query went out on the link after
        this watch's subscriber declaration, so a courier that answers knows the subscription (no telemetry lost
        from then on). TimeoutError naming the couriers that did not answer."""
        from minifab.protocol.transport import decode_json_replies, query_blocking

        deadline = time.monotonic() + timeout
        missing = set(couriers)
        while missing:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for couriers {', '.join(sorted(missing))} "
                                   "to answer the test's Zenoh session")
            replies = query_blocking(self.session, self.keys.reservations_all(), timeout=min(1.0, left))
            missing -= {snap.get("node") for snap in decode_json_replies(replies)}

    def seed(self, courier: str, areas: Sequence[str], t: float, recording: Any = None) -> None:
        """Areas ``courier`` holds at ``t`` as its agent reported on stdout (``placed``, ``started``): their grant
        records may have been published before this subscription reached the agent. With ``recording`` (a restart
        after `settle`): the held areas are first what that file says by now — its new life's first records (a
        release the kill left unrecorded, the grants it holds) may have been published while it counted as dead."""
        from minifab.agents import recording as rec

        with self.cond:
            if recording is not None and courier in self.dead:
                with contextlib.suppress(rec.RecordingError):
                    self.held[courier] = set(rec.recorded_holdings(recording, courier))
            self.dead.discard(courier)
            for area in areas:
                if area not in self.held.setdefault(courier, set()):
                    self.held[courier].add(area)
                    self.auditor.feed(rec.grant(t, courier, area))
            self.cond.notify_all()

    def settle(self, courier: str, recording: Any) -> None:
        """``courier``'s process is dead: its own recording (flushed record by record, written before each record is
        published) is final, so its held areas become what that file says, and its samples still in flight are
        ignored (they are older than the file's end) until `seed` reports its restart. A recording that cannot be
        read (killed before its header was written) leaves the telemetry's view as it was."""
        from minifab.agents.recording import RecordingError, recorded_holdings

        try:
            held = set(recorded_holdings(recording, courier))
        except RecordingError:
            return
        with self.cond:
            self.held[courier] = held
            self.dead.add(courier)
            self.cond.notify_all()

    def wait_until(self, predicate: Callable[[], T], timeout: float, what: str) -> T:
        """``predicate()`` (called under the watch's lock) once truthy; TimeoutError naming ``what`` after
        ``timeout`` s, RuntimeError once the watch is closed."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                value = predicate()
                if value:
                    return value
                if self.closed:
                    raise RuntimeError(f"stopped waiting for {what}: the factory was stopped")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
                self.cond.wait(min(left, CHECK))

    def wait_record(self, predicate: Callable[[dict], bool], timeout: float, what: str) -> dict:
        """The first record arriving from now on (as decoded JSON) that matches ``predicate``."""
        with self.cond:
            cursor = self.records

        def scan() -> dict | None:
            nonlocal cursor
            new = list(itertools.islice(reversed(self.recent), max(0, self.records - cursor)))
            for seq, record in reversed(new):
                cursor = seq
                if predicate(record):
                    return record
            return None

        return self.wait_until(scan, timeout, what)

    def close(self) -> None:
        """Undeclare, close the session, stop the worker; waiters end."""
        with self.cond:
            if self.closed:
                return
            self.closed = True
            self.cond.notify_all()
        try:
            self.subscriber.undeclare()
            self.session.close()
        finally:
            self._inbox.put(None)
            self._worker.join(5.0)
