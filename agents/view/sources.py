"""Where the live view's fleet state comes from: a running factory over Zenoh (`LiveFeed`) or a recording
(`ReplayFeed`, with a playback clock).

`LiveFeed` is read-only by construction: one Zenoh peer session that only subscribes (the factory's telemetry,
``minifab/<factory>/telemetry/**``, through the live monitor's `LiveMonitor` with its reorder buffer) and queries
(the nodes' reservation snapshots, ``reservations/*``, and ``admin/fleet/*`` only when an agent did not answer
directly, once per ``snapshot_period`` in a worker thread, since the queries block). It never declares a publisher
and never puts.

`ReplayFeed` replays a recording once through a `FleetState` when it is opened and keeps the state's JSON on a
fixed grid of run time (``step`` seconds, coarser for long recordings, at most ``max_frames``), so seeking is an
index; `Playback` is the clock (playing or paused, speed, position) that picks the frame to show.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import dataclasses
import json
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from minifab.agents.monitor.auditor import AuditGeometry, load_audit_layout
from minifab.agents.monitor.live import LiveMonitor, monitor_settings
from minifab.agents.monitor.report import resolve_layout
from minifab.agents.recording import Header, merge_recordings, read_header
from minifab.agents.view.fleet_state import FleetState, layout_json
from minifab.protocol.keys import FactoryKeys

__all__ = ["LiveFeed", "Playback", "ReplayFeed"]

log = logging.getLogger("minifab.agents.view.sources")

#: Default seconds of run between two replay frames (20 per second of run).
REPLAY_STEP = 0.05


class LiveFeed:
    """A running factory: telemetry subscription and periodic reservation snapshots, feeding one `FleetState`."""

    mode = "live"

    def __init__(self, factory: str, layout_path: str | Path, *, listen: tuple[str, ...] = (),
                 connect: tuple[str, ...] = (), snapshot_period: float = 1.0, reorder_window: float = 0.1,
                 zenoh: Mapping[str, Any] | None = None) -> None:
        """``zenoh``: `SessionSettings` fields from ``--zenoh-config``/``--mode`` (`options.zenoh_options`)."""
        self.factory = factory
        self.keys = FactoryKeys(factory)
        self.layout = load_audit_layout(layout_path)
        self.fleet = FleetState(AuditGeometry.from_layout(self.layout), join_late=True)
        settings = monitor_settings(listen, connect)
        if zenoh:
            settings = dataclasses.replace(settings, **zenoh, multicast_scouting=settings.multicast_scouting
                                           and zenoh.get("config_file") is None)
        self.monitor = LiveMonitor(factory, self.fleet, settings,  # type: ignore[arg-type]
                                   reorder_window=reorder_window)
        self.snapshot_period = snapshot_period
        self._poller: asyncio.Task | None = None
        self._closing = False

    def info(self) -> dict[str, Any]:
        """What the page needs once: the mode, the factory, the layout picture."""
        return {"mode": self.mode, "factory": self.factory, "layout": layout_json(self.layout)}

    async def start(self) -> None:
        """Open the session (subscribe) and start polling the snapshots."""
        self.monitor.open()
        self._poller = asyncio.get_running_loop().create_task(self._poll())

    def _snapshots(self, session: Any) -> tuple[set[str], dict[str, dict[str, Any]]]:
        """(live agents, snapshot per agent): asked of every agent directly (the view is normally in the full mesh);
        only if some live agent did not answer, also through the agents' fleet relays (a costlier query: every
        agent re-asks every other)."""
        from minifab.agents.monitor.reservations import live_agents
        from minifab.protocol.transport import decode_json_replies, query_blocking

        timeout = min(1.0, self.snapshot_period)
        alive = live_agents(session, self.keys, timeout)
        snapshots: dict[str, dict[str, Any]] = {}
        selectors = [self.keys.reservations_all(), self.keys.fleet_all()]
        for selector in selectors:
            for snap in decode_json_replies(query_blocking(session, selector, timeout=timeout)):
                if isinstance(snap.get("node"), str):
                    snapshots[snap["node"]] = snap
            if alive <= set(snapshots):
                break
        return alive | set(snapshots), snapshots

    async def _poll(self) -> None:
        while not self._closing:
            session = self.monitor.session
            if session is None:
                return
            try:
                alive, snapshots = await asyncio.to_thread(self._snapshots, session)
            except Exception as error:  # a session closing under the query, or an agent's odd answer
                log.debug("snapshot query failed: %s", error)
                alive, snapshots = set(), {}
            if self._closing:
                return
            held = {name: sorted(s.get("held", [])) for name, s in snapshots.items()}
            waiting = {name: s.get("waiting", []) for name, s in snapshots.items()}
            self.fleet.snapshots = {"taken": time.time(), "alive": sorted(alive), "held": held, "waiting": waiting}
            await asyncio.sleep(self.snapshot_period)  # a polling period, not synchronisation

    def frame(self) -> str:
        """The current state's JSON."""
        return json.dumps(self.fleet.state())

    async def stop(self) -> None:
        """Stop polling, undeclare and close the session."""
        self._closing = True
        if self._poller is not None:
            self._poller.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._poller
        self.monitor.close()

    def control(self, message: dict[str, Any]) -> None:
        """Playback commands mean nothing live."""


@dataclass
class Playback:
    """The replay clock: position ``t`` (run time) at wall time ``since``, advancing at ``speed`` while playing."""

    t0: float
    t1: float
    t: float
    playing: bool = True
    speed: float = 1.0
    since: float = 0.0

    def now(self, wall: float) -> float:
        """The run time to show at ``wall`` (clamped to the recording; stops playing at its end)."""
        if not self.playing:
            return self.t
        t = self.t + (wall - self.since) * self.speed
        if t >= self.t1:
            self.t, self.playing = self.t1, False
            return self.t1
        return max(self.t0, t)

    def apply(self, message: dict[str, Any], wall: float) -> None:
        """A command from the page: ``play``, ``pause``, ``seek`` (``t``) or ``speed`` (``speed``)."""
        self.t = self.now(wall)
        self.since = wall
        command = message.get("cmd")
        if command == "play":
            if self.t >= self.t1:
                self.t = self.t0
            self.playing = True
        elif command == "pause":
            self.playing = False
        elif command == "seek" and isinstance(message.get("t"), int | float):
            self.t = min(self.t1, max(self.t0, float(message["t"])))
        elif command == "speed" and isinstance(message.get("speed"), int | float) and message["speed"] > 0:
            self.speed = min(64.0, float(message["speed"]))


class ReplayFeed:
    """A recording, replayed once into frames on a fixed time grid, shown by a `Playback` clock."""

    mode = "replay"

    def __init__(self, files: list[str], layout: str | Path | None = None, *, step: float = REPLAY_STEP,
                 max_frames: int = 20000, playing: bool = True, speed: float = 1.0) -> None:
        header = read_header(files[0])
        self.files = files
        self.layout = load_audit_layout(resolve_layout(header, Path(files[0]), str(layout) if layout else None))
        self.factory = header.factory or ""
        self.times: list[float] = []
        self.frames: list[str] = []
        self._sample(step, max_frames)
        self.playback = Playback(self.times[0], self.times[-1], self.times[0], playing=playing, speed=speed,
                                 since=time.monotonic())

    def _sample(self, step: float, max_frames: int) -> None:
        t0, t1 = float("inf"), float("-inf")
        for record in merge_recordings(self.files):  # first pass: the span (keeps memory bounded)
            if not isinstance(record, Header):
                t0, t1 = min(t0, record.t), max(t1, record.t)
        if t0 > t1:
            from minifab.agents.errors import InputError

            raise InputError(f"{self.files[0]}: the recording has no records after its header: nothing to replay")
        if (t1 - t0) / step + 1 > max_frames:
            step = (t1 - t0) / (max_frames - 1)
        fleet = FleetState(AuditGeometry.from_layout(self.layout))
        next_t = t0
        for record in merge_recordings(self.files):
            if not isinstance(record, Header):
                while record.t > next_t:
                    self._snap(fleet, next_t)
                    next_t = t0 + len(self.times) * step
            fleet.feed(record)
        self._snap(fleet, t1)
        self.summary = fleet.auditor.summary()

    def _snap(self, fleet: FleetState, t: float) -> None:
        state = fleet.state()
        state["t"] = t
        self.times.append(t)
        self.frames.append(json.dumps(state))

    def info(self) -> dict[str, Any]:
        """What the page needs once: the mode, the recording's span, the layout picture."""
        return {"mode": self.mode, "factory": self.factory, "files": self.files, "t0": self.times[0],
                "t1": self.times[-1], "layout": layout_json(self.layout)}

    async def start(self) -> None:
        """Nothing to open: the frames were made in the constructor."""

    async def stop(self) -> None:
        """Nothing to close."""

    def frame(self) -> str:
        """The frame at the playback clock's position (the last one at or before it), with the clock's state."""
        t = self.playback.now(time.monotonic())
        index = max(0, bisect.bisect_right(self.times, t + 1e-9) - 1)
        p = self.playback
        clock = json.dumps({"t": t, "playing": p.playing, "speed": p.speed, "t0": p.t0, "t1": p.t1})
        return self.frames[index][:-1] + f', "playback": {clock}}}'

    def control(self, message: dict[str, Any]) -> None:
        """A playback command from the page."""
        self.playback.apply(message, time.monotonic())
