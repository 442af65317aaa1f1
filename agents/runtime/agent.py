"""The courier agent process (`minifab agent`, docs/agents.md): one Zenoh session, the protocol node, the 1 kHz loop.

Threads and what they own:

* the **asyncio loop** (main thread): the Zenoh session (through `ZenohTransport`), the `ReservationNode` under a
  `NodeRunner` (SQLite store), the recording writer and the telemetry publisher, the persister of the courier's
  physical state, signals;
* the **control thread** (`runtime.control_loop.ControlLoop`): the simulated plant and the `CourierBrain`, stepped
  at 1 kHz.

Plant (``--plant``): ``planar`` (default) simulates the planar-motor model of `minifab.control.plant` and runs
controllers certified for it on shrunk domains (`layouts.plant.certify_layout_for_plant`, checked before anything is
opened: a layout that cannot be certified is refused naming the area and condition); ``ideal`` simulates ẍ = u with
the layout's own certificates.

They meet in two non-blocking hand-offs: protocol outputs (`Granted`, `Refused`, `Released`, `Deadlock` with the
node's occupancy) go into the loop's inbox, a `queue.SimpleQueue`; the brain's actions and records come back through
``loop.call_soon_threadsafe``. The control thread never waits on the network, the disk or the asyncio loop.

Every record is written to the agent's own JSON Lines file (authoritative) and published, as the same line, on
``minifab/<factory>/telemetry/<courier>``. t is the run's shared clock (`RunClock(--t0)`).

Restart: if the courier's persisted physical state exists (`runtime.pose_store`), the agent writes a ``restart``
record and a ``grant`` per area its node still holds (from SQLite), puts the courier at rest where its drive's safety
stop brought it, and lets the brain resume the mission in progress.

The loop's tasks (start-up, the stdin watcher, the persister, the stats printer, the waiters of requests) run in one
`asyncio.TaskGroup`: a task that fails cancels the others and ends the agent with that task's error (an
`InputError`: one line, exit status 2; anything else: a traceback, exit status 1).

Shutdown (SIGINT, SIGTERM, or EOF on stdin with ``--stop-on-eof``): stop the control thread, persist the state,
write the final counters, then close the Zenoh session from the loop (never inside a callback).

Standard output carries one JSON line per life-cycle event (``ready``, ``mesh``, ``started``, ``mission``, ``idle``,
``bye``) so launchers and tests can wait on them.

Test-only faults (``--test-faults``, docs/testing.md): ``fault ...`` lines on stdin — the launching process's pipe,
never a network key — set a broken drive or a slow loop (`runtime.faults`), answered by a ``fault`` line.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import os
import queue
import signal
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from minifab.agents import recording as rec
from minifab.agents.brain.actions import BrainOutput, ReleaseAreas, RequestAreas, WithdrawRequest
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.config import BrainConfig
from minifab.agents.brain.plant import plant_courier_brain
from minifab.agents.errors import InputError
from minifab.agents.planning.missions import RandomMissions, ScriptedMissions
from minifab.agents.runtime.committee import ProtocolChoice
from minifab.agents.runtime.control_loop import ControlLoop, IdealPlant, PlanarPlant
from minifab.agents.runtime.defaults import DEFAULT_PLANT, PLANTS
from minifab.agents.runtime.faults import Faults
from minifab.agents.runtime.occupancy_feed import OccupancyFeed
from minifab.agents.runtime.peer_watch import DEFAULT_NO_PEER_WARNING, PeerWatch, tried_text
from minifab.agents.runtime.pose_store import (
    PhysicalState,
    holdings_disagreement,
    load_state,
    save_state,
    state_path,
)
from minifab.layouts.cache import CacheSettings, CacheState, load_layout_cached, plant_layout_cached
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.model import Layout
from minifab.layouts.plant import PlantLayout
from minifab.protocol.keys import FactoryKeys, check_name
from minifab.protocol.node import ReservationNode
from minifab.protocol.operator_auth import authority_of
from minifab.protocol.outputs import Deadlock, Granted, Refused, Released
from minifab.protocol.runner import IdentityConflict, NodeRunner, PeerChange, StoreFailed, to_jsonable
from minifab.protocol.store import SqliteStore, StoreFailure
from minifab.protocol.transport import DuplicateIdentity, ZenohTransport
from minifab.protocol.zenoh_config import SessionSettings

__all__ = ["PERSIST_PERIOD", "REALTIME_NICE", "SWITCH_INTERVAL", "Agent", "AgentSettings",
           "CountingMissions", "agent_command", "default_paths", "emit", "first_error", "mission_source",
           "parse_start", "process_age", "roster_of", "run_agent", "wall_epoch"]


log = logging.getLogger("minifab.agents.runtime.agent")

#: Seconds between two periodic writes of the courier's physical state (it is also written before every release).
PERSIST_PERIOD = 0.05
#: Nice value of an agent process run with --realtime (its control thread is SCHED_FIFO).
REALTIME_NICE = -10
#: GIL switch interval of an agent process (s): the control thread gets the GIL back within this.
SWITCH_INTERVAL = 0.0005


@dataclass(frozen=True)
class AgentSettings:
    """Everything one agent process is told (`minifab agent`'s options; built by `commands.agent`)."""

    layout: Path
    courier: str
    roster: tuple[str, ...]
    start: str | None
    db: Path
    record: Path
    factory: str = "minifab"
    session: SessionSettings = field(default_factory=SessionSettings)
    t0: float | None = None
    missions: tuple[str, ...] | None = None  # scripted stations; None: random (seed) or none
    seed: int | None = None
    dt: float = 1e-3
    stop_on_eof: bool = False
    stats_every: float = 0.0  # s between "stats" lines on stdout (0: none)
    realtime: int = 0  # SCHED_FIFO priority of the control thread (0: normal scheduling)
    wait_go: bool = False  # first start: after holding the start area, wait for a "go" line on stdin
    plant: str = DEFAULT_PLANT  # "planar" or "ideal" (`PLANTS`)
    plant_seed: int = 0  # the planar plant's noise stream (with the courier id and the incarnation)
    test_faults: bool = False  # accept test-only ``fault ...`` lines on stdin (`runtime.faults`)
    cache: CacheSettings = field(default_factory=CacheSettings)  # the layout certification cache (`layouts.cache`)
    no_peer_warning: float = DEFAULT_NO_PEER_WARNING  # s alone before a `no_peer` line (`peer_watch`; 0: never)
    protocol: ProtocolChoice = field(default_factory=ProtocolChoice)  # committee, lazy held, thrifty (`committee`)
    park: bool = True  # idle: drive to a parking station ("park…") if the layout has one; False: stay where it is


def emit(event: str, t: float, **fields: Any) -> None:
    """One life-cycle line on stdout."""
    sys.stdout.write(json.dumps({"event": event, "t": round(t, 6), **to_jsonable(fields)}) + "\n")
    sys.stdout.flush()


class CountingMissions:
    """A mission source that counts the missions it hands out (persisted, so a restart does not repeat them)."""

    def __init__(self, source: Any, counters: dict[str, int]) -> None:
        self.source = source
        self.counters = counters

    def next(self, courier: str, here: str | None) -> str | None:
        target = self.source.next(courier, here) if self.source is not None else None
        if target is not None:
            self.counters["missions_started"] += 1
        return target


def parse_start(layout: Layout, spec: str) -> tuple[str, tuple[float, float, float], str | None]:
    """``--start``: a station id, or ``AREA@X,Y,THETA`` (a pose at rest in an area) → (area, pose, station)."""
    if "@" in spec:
        area, _, pose_text = spec.partition("@")
        try:
            pose = tuple(float(c) for c in pose_text.split(","))
        except ValueError:
            pose = ()
        if len(pose) != 3:
            raise InputError(f"--start {spec!r}: expected a station id or AREA@X,Y,THETA")
        layout.area(area)  # InputError naming the layout if unknown
        return area, pose, None  # type: ignore[return-value]
    station = layout.station(spec)
    return station.area, tuple(station.pose), station.id  # type: ignore[return-value]


def mission_source(layout: Layout, settings: AgentSettings, persisted: PhysicalState | None) -> Any:
    started = persisted.missions_started if persisted is not None else 0
    if settings.missions is not None:
        for station in settings.missions:
            layout.station(station)
        return ScriptedMissions({settings.courier: list(settings.missions)[started:]})
    if settings.seed is not None:
        lives = persisted.incarnation if persisted is not None else 0
        return RandomMissions(layout, settings.seed if lives == 0 else settings.seed * 7919 + lives)
    return None


class Agent:
    """One courier agent; `run` until stopped. ``host``: its `runtime.host.AgentHost` (one control thread, signals,
    stdin for all its couriers), or None: a lone agent process with its own."""

    def __init__(self, settings: AgentSettings, host: Any = None) -> None:
        self.settings = settings
        self.host = host
        self.id = check_name(settings.courier, "--id")
        if self.id not in settings.roster:
            raise InputError(f"--roster {','.join(settings.roster)}: must include this courier's --id {self.id!r}")
        for name in settings.roster:
            check_name(name, "--roster entry")
        self.clock = rec.RunClock(settings.t0)
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.stop_event: asyncio.Event | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.control: ControlLoop | None = None
        self.runner: NodeRunner | None = None
        self.node: ReservationNode | None = None
        self.writer: rec.RecordingWriter | None = None
        self.publisher: Any = None
        self.state_file = state_path(settings.db)
        self.mesh = False
        self.idle_reported = False
        self.counters = {"missions_started": 0, "missions_done": 0}
        self.telemetry_errors = 0
        self.plant_layout: PlantLayout | None = None  # the layout certified for the planar plant (--plant planar)
        self.cache_state = CacheState.OFF  # what the certification cache did for this process's layout
        self._tasks: set[asyncio.Task] = set()  # the running tasks of `_group` (cancelled on a clean stop)
        self._group: asyncio.TaskGroup | None = None  # open while the agent runs (`run`)
        self.occupancy: OccupancyFeed | None = None  # what the brain plans with: the node's `occupancy_view`
        self.faults = Faults() if settings.test_faults else None  # test-only faults, from stdin only
        self.peer_watch: PeerWatch | None = None  # the no-peer warning (`_watch_peers`)

    # --- records ------------------------------------------------------------------------------------------
    def record(self, record: rec.Record) -> None:
        """Write to the agent's file (authoritative), then publish the same line (best effort)."""
        data = self.writer.write(record)
        if self.publisher is not None:
            try:
                self.publisher.put(data)
            except Exception:
                self.telemetry_errors += 1
        if isinstance(record, rec.Mission) and record.event == "done":
            emit("mission", record.t, courier=self.id, to=record.to, done=self.counters["missions_done"])

    # --- protocol side (loop thread) ----------------------------------------------------------------------
    def on_output(self, event: Any) -> None:
        if isinstance(event, Granted | Refused | Released):
            self.inbox.put((event, None))
        elif isinstance(event, Deadlock):
            self.inbox.put((event, self.occupancy.refresh()))
        elif isinstance(event, IdentityConflict) and event.newer:  # the older process keeps the id
            self._spawn(self._identity_stop(event.claim))
        elif isinstance(event, StoreFailed):  # the node answers nothing more: this courier stops where it is
            self._spawn(self._store_stop(event.message))
        elif isinstance(event, PeerChange):
            if self.peer_watch is not None:
                self.peer_watch.changed()
            complete = set(self.runner.alive_peers) >= set(self.settings.roster) - {self.id}
            if complete and not self.mesh:
                emit("mesh", self.clock.now(), courier=self.id, alive=sorted(self.runner.alive_peers))
            self.mesh = complete

    async def _watch_peers(self) -> None:
        """Say so (stderr and a ``no_peer`` line, naming what was tried) after ``no_peer_warning`` s without any
        other roster member's token, instead of waiting silently; ``peer_seen`` once one appears."""
        others = set(self.settings.roster) - {self.id}
        if not others:
            return
        after = self.settings.no_peer_warning
        tried, how = tried_text(self.settings.session)

        def warn() -> None:
            log.warning("courier %s: no peer seen for %g s (none of %s); tried %s. Check that the other agents or "
                        "their routers run and are reachable from here (a single Zenoh router does not relay "
                        "between peers: docs/deployment.md)", self.id, after, ",".join(sorted(others)), how)
            emit("no_peer", self.clock.now(), courier=self.id, after_s=after, tried=tried, how=how,
                 missing=sorted(others))

        def recovered() -> None:
            emit("peer_seen", self.clock.now(), courier=self.id, alive=sorted(self.runner.alive_peers))

        self.peer_watch = PeerWatch(after, lambda: not (set(self.runner.alive_peers) & others), warn, recovered)
        await self.peer_watch.run()

    def post(self, kind: str, payload: Any) -> None:
        """Called by the control thread: hand over to the loop, never block."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._handle, kind, payload)

    def _handle(self, kind: str, payload: Any) -> None:
        if self.writer is None:  # shutting down
            return
        if kind == "records":
            for record in payload:
                self.record(record)
        elif kind == "out":
            out, _state = payload
            self.execute(out)
        elif kind == "phase":
            if payload == "idle" and not self.idle_reported:
                self.idle_reported = True
                emit("idle", self.clock.now(), courier=self.id, missions_done=self.counters["missions_done"])
        elif kind == "crashed" and self.stop_event is not None:
            self.stop_event.set()

    def execute(self, out: BrainOutput) -> None:
        """Record the brain's output, carry out its actions. From a release on, records wait until it is on disk
        and go before it is sent (`BrainOutput.record_segments`): never released while the store holds it."""
        runner, (head, later) = self.runner, out.record_segments()
        if runner.failed:  # the store failed: the courier stops where it is, sends and releases nothing
            head, later = [r for r in out.records if getattr(r, "kind", None) != "release"], {}
        list(map(self.record, head))
        for action in out.actions if not runner.failed else ():
            if isinstance(action, RequestAreas):
                areas = sorted(action.areas)
                rid = runner.submit(areas)
                self._spawn(runner.wait_for(rid, areas, None))  # drops the runner's future when answered
            elif isinstance(action, ReleaseAreas):
                self.persist()  # the courier is out of these areas: persist that before anybody may enter them
                rest = later.get(id(action), [])
                runner.release(sorted(action.areas), before_send=lambda rest=rest: list(map(self.record, rest)))
            elif isinstance(action, WithdrawRequest):
                rid = action.request_id
                pending = self.node.pending_requests()
                if rid not in pending:
                    rid = next((r for r, a in pending.items() if a == action.areas), None)
                if rid is not None:
                    runner.withdraw(rid)

    def _spawn(self, coro: Any) -> None:
        """Run the coroutine as a task of the agent's task group (its failure cancels the others and ends the
        agent); once the group is closed (shutting down) the coroutine is dropped unstarted."""
        group = self._group
        if group is None:
            coro.close()
            return
        task = group.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def loop_stats(self) -> dict[str, Any] | None:
        control = self.control
        if control is None:
            return None
        return {**control.stats.as_dict(), "scheduling": control.scheduling}

    # --- physical state -----------------------------------------------------------------------------------
    def persist(self) -> None:
        control = self.control
        state = control.physical_state() if control is not None else None
        if state is not None:
            try:
                save_state(self.state_file, state)
            except OSError as error:  # said once (a full disk fails every period): no log flood
                if not getattr(self, "_persist_failing", False):
                    log.error("%s: cannot persist the courier's state: %s (said once)", self.state_file, error)
                self._persist_failing = True

    async def persister(self) -> None:
        while True:
            await asyncio.sleep(PERSIST_PERIOD)  # a period, not synchronisation
            self.persist()

    async def stats_printer(self) -> None:
        while True:
            await asyncio.sleep(self.settings.stats_every)
            emit("stats", self.clock.now(), courier=self.id, loop=self.loop_stats(),
                 missions_done=self.counters["missions_done"])

    # --- life cycle ---------------------------------------------------------------------------------------
    def load_layout(self) -> Layout:
        """The layout the brain runs on: the file's, or (``--plant planar``) that layout certified for the plant."""
        settings = self.settings
        if settings.plant not in PLANTS:
            raise InputError(f"--plant {settings.plant!r}: must be one of {', '.join(PLANTS)}")
        cache = settings.cache.open()
        if settings.plant == "ideal":
            loaded = load_layout_cached(settings.layout, cache=cache)
            self.cache_state = loaded.state
            return loaded.value
        certified = plant_layout_cached(settings.layout, control_period=settings.dt, cache=cache)
        self.cache_state = certified.state
        self.plant_layout = certified.value
        return self.plant_layout.layout

    def _make_plant(self, pose, incarnation: int) -> IdealPlant | PlanarPlant:
        if self.plant_layout is None:
            return IdealPlant(pose)
        seed = zlib.crc32(f"{self.settings.plant_seed}:{self.id}:{incarnation}".encode())
        if self.host is not None:  # a row of the host's batched plant: the same model and noise stream
            return self.host.control.planar_plant(self.plant_layout.plant, pose, seed)
        return PlanarPlant(pose, dt=self.settings.dt, config=self.plant_layout.plant, seed=seed)

    def _start_brain(self, layout: Layout, persisted: PhysicalState | None) -> tuple[CourierBrain, IdealPlant |
                                                                                     PlanarPlant, BrainOutput, int]:
        settings = self.settings
        if persisted is not None:
            self.counters.update(missions_started=persisted.missions_started, missions_done=persisted.missions_done)
        missions = CountingMissions(mission_source(layout, settings, persisted), self.counters)
        config = BrainConfig(park=settings.park)  # the defaults, but for parking (`--no-park`)
        brain = (plant_courier_brain(self.plant_layout, self.id, missions, config=config) if self.plant_layout
                 else CourierBrain(layout, self.id, missions, control_period=settings.dt, config=config))
        t = self.clock.now()
        held = self.node.held
        if persisted is None:
            area, pose, station = parse_start(layout, settings.start)
            out = brain.start(t, pose, (0.0, 0.0, 0.0), held, station=station, area=area)
            return brain, self._make_plant(pose, 1), out, 1
        # Restart: the drive's safety stop brought the courier to rest at `persisted.rest`.
        self.record(rec.Restart(t, self.id))
        for area in sorted(held):
            self.record(rec.grant(t, self.id, area))
        out = brain.start(t, persisted.rest, (0.0, 0.0, 0.0), held, target=persisted.target,
                          station=persisted.station, area=persisted.area)
        incarnation = persisted.incarnation + 1
        return brain, self._make_plant(persisted.rest, incarnation), out, incarnation

    async def run(self) -> int:
        settings = self.settings
        self.loop = asyncio.get_running_loop()
        self.stop_event = self.stop_event or asyncio.Event()  # a host makes both before (its stdin sets them)
        self.go = getattr(self, "go", None) or asyncio.Event()
        if self.host is None:
            for signum in (signal.SIGINT, signal.SIGTERM):
                self.loop.add_signal_handler(signum, self.stop_event.set)
        layout = self.load_layout()
        persisted = load_state(self.state_file)
        if persisted is None:  # bad input is refused before anything is opened or written
            if settings.start is None and not settings.db.exists():  # with a store, its holdings decide (`boot`)
                raise InputError(f"courier {self.id}: first start needs --start STATION (no persisted state at "
                                 f"{self.state_file})")
            if settings.start is not None:
                parse_start(layout, settings.start)
        mission_source(layout, settings, persisted)
        conflicts = conflict_relation(layout)
        node_config = settings.protocol.node_config(settings.roster)  # an unknown --voters id: refused here
        try:
            settings.db.parent.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(f"--db {settings.db}: cannot create its folder: {error.strerror}") from None
        store = SqliteStore(settings.db)
        self.node = ReservationNode(self.id, settings.roster, conflicts, store, node_config,
                                    force_authority=authority_of(settings.session.tls))
        self.occupancy = OccupancyFeed(self.node, self.id)
        transport = ZenohTransport(settings.factory, self.id, settings.roster, settings.session)
        self.runner = NodeRunner(self.node, transport, on_output=self.on_output, after_step=self._refresh_occupancy)
        header = rec.Header(layout=str(settings.layout), footprint=tuple(layout.courier.footprint),
                            couriers=(self.id,), factory=settings.factory, epoch=self.clock.epoch, source=self.id)
        self.writer = rec.RecordingWriter(settings.record, header)  # before the node's first send: a release a kill
        await self.runner.start(before_send=lambda: list(map(self.record, rec.releases_beyond(  # cut from its record
            settings.record, self.id, self.node.held.union(*self.node.recovering.values()), self.clock.now()))))
        try:
            self.publisher = transport.session.declare_publisher(
                FactoryKeys(settings.factory).telemetry(self.id),
                congestion_control=zenoh.CongestionControl.DROP,  # telemetry never blocks; the file is authoritative
            )
            emit("ready", self.clock.now(), courier=self.id, held=sorted(self.node.held), restart=persisted is not None,
                 ready_s=round(process_age(), 3), cache=str(self.cache_state))
            async with asyncio.TaskGroup() as group:  # a failing task cancels the others and this body
                self._group = group
                if self.host is None and (settings.stop_on_eof or settings.wait_go or settings.test_faults):
                    self._spawn(self._watch_stdin())
                self._spawn(self.boot(layout, persisted))
                self._spawn(self._watch_peers())
                await self.stop_event.wait()
                await self._stop_control()  # its last hand-offs may still start waiters in the group
                self._group = None
                for task in list(self._tasks):
                    task.cancel()
        except BaseExceptionGroup as failed:
            raise first_error(failed) from None  # a boot error ends the agent (InputError: one line, exit 2)
        finally:
            self._group = None
            await self.shutdown()
        return 0

    async def boot(self, layout: Layout, persisted: PhysicalState | None) -> None:
        """Hold the start area before moving (first start), wait for ``go`` if asked, then run the loop. A pose
        that disagrees with the node's holdings (`pose_store.holdings_disagreement`): hold still instead."""
        settings = self.settings
        recovering = frozenset().union(*self.node.recovering.values())
        why = holdings_disagreement(self.state_file, persisted, self.node.held | recovering, settings.db)
        if why is not None:
            log.error("courier %s holds %s and does not move: %s", self.id, sorted(self.node.held), why)
            emit("holding_still", self.clock.now(), courier=self.id, held=sorted(self.node.held), reason=why)
            return  # the node keeps voting and holding; the control loop never starts, the pose file is kept
        if persisted is None:
            if settings.start is None:
                raise InputError(f"courier {self.id}: first start needs --start STATION (no persisted state at "
                                 f"{self.state_file})")
            area, _, _ = parse_start(layout, settings.start)
            await self.place(area)
            emit("placed", self.clock.now(), courier=self.id, area=area)
            if settings.wait_go:
                await self.go.wait()
        brain, plant, first, incarnation = self._start_brain(layout, persisted)
        self._refresh_occupancy()  # the brain reads the node's occupancy view (as in the fleet simulation)
        brain.occupancy_source = self.occupancy.read
        self.control = ControlLoop(brain, plant, self.clock.now, self.post, dt=settings.dt, first=first,
                                   counters=self.counters, inbox=self.inbox, incarnation=incarnation,
                                   realtime=settings.realtime, faults=self.faults)
        self.persist()
        # Real time and the cyclic garbage collector: a full collection walks every object of the process (layouts,
        # certificates, controllers: hundreds of thousands), stalling whichever thread triggered it for tens of ms.
        # Freeze what start-up built (it lives as long as the process) so collections only walk newer objects.
        gc.collect()
        gc.freeze()
        self.host.control.attach(self.control) if self.host is not None else self.control.start()
        emit("started", self.clock.now(), courier=self.id, area=brain.area, pose=list(plant.true_x),
             held=sorted(brain.held), incarnation=incarnation, restart=persisted is not None, plant=settings.plant,
             **({"plant_margin": self.plant_layout.summary()} if self.plant_layout is not None else {}))
        self._spawn(self.persister())
        if settings.stats_every > 0:
            self._spawn(self.stats_printer())

    # --- occupancy view for the brain (published by the loop thread, read by the control thread) --------------
    async def _identity_stop(self, claim: str) -> None:
        """Another process held this courier's id before this one claimed it: stop (exit status 2)."""
        raise DuplicateIdentity(f"courier {self.id}: another process with this id is reachable on the network "
                                f"(claim {claim}, older than this process's): this process stops")

    async def _store_stop(self, message: str) -> None:
        """The store could not be written (disk full, I/O error): stop, holding what it holds (exit status 2)."""
        raise StoreFailure(f"courier {self.id} stops where it is, holding {sorted(self.node.held)}: {message}")

    def _refresh_occupancy(self) -> None:
        """After every node step (`NodeRunner.after_step`): publish the node's occupancy view (its own voter's, or
        the committee's as published to it) to the brain if it changed (`runtime.occupancy_feed`; advice for the
        brain's liveness rules, safety never depends on it)."""
        if self.occupancy is not None:
            self.occupancy.refresh()

    async def place(self, area: str) -> None:
        """Acquire the start area (the courier stands in it) before the brain may plan any move."""
        while area not in self.node.held:
            self.record(rec.Request(self.clock.now(), self.id, area))
            result = await self.runner.acquire([area])
            if isinstance(result, Granted):
                self.record(rec.grant(self.clock.now(), self.id, area))
            else:
                self.record(rec.Withdraw(self.clock.now(), self.id, area, str(getattr(result, "reason", result))))
                await asyncio.sleep(0.5)  # back-off before asking again

    async def _watch_stdin(self) -> None:
        """``go`` lines open the start gate; with --test-faults, ``fault ...`` lines set test-only faults
        (`runtime.faults`); EOF (the launcher died or closed our pipe) stops with --stop-on-eof."""
        reader = asyncio.StreamReader()
        await self.loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
        while line := await reader.readline():
            if line.strip() == b"go":
                self.go.set()
            elif line.startswith(b"fault"):
                self._fault(line.decode(errors="replace").strip().removeprefix("fault").strip())
        if self.settings.stop_on_eof:
            self.stop_event.set()

    def _fault(self, text: str) -> None:
        """One test-only fault line from stdin: applied and reported (``fault`` event), or refused (``fault`` event
        with an ``error``); ignored without --test-faults."""
        if self.faults is None:
            log.warning("stdin line 'fault %s' ignored: the agent runs without --test-faults", text)
            return
        try:
            state = self.faults.apply(text)
        except InputError as error:
            emit("fault", self.clock.now(), courier=self.id, error=str(error))
            return
        emit("fault", self.clock.now(), courier=self.id, **state)

    async def _stop_control(self) -> None:
        """Stop and join the control thread, then let its last hand-offs run (they are already queued)."""
        control = self.control
        if control is not None:
            control.stop()
            if self.host is not None:  # the host's thread drops it at its next period
                await asyncio.to_thread(control.finished.wait, 2.0)
            else:
                await asyncio.to_thread(control.join, 2.0)
        await asyncio.sleep(0)

    async def shutdown(self) -> None:
        """After the task group: persist, write the final counters, close the session, the recording, the store."""
        control = self.control
        await self._stop_control()
        t = self.clock.now()
        if control is not None:
            self.persist()
            stats = control.stats
            with contextlib.suppress(Exception):
                self.record(rec.Overrun(t, self.id, stats.overruns, stats.periods))
        writer, self.writer = self.writer, None
        if self.publisher is not None:
            with contextlib.suppress(Exception):
                self.publisher.undeclare()
            self.publisher = None
        if self.runner is not None:
            await self.runner.stop()  # closes the Zenoh session, from the loop, outside any callback
        if writer is not None:
            writer.close()
        if self.node is not None:
            with contextlib.suppress(Exception):
                self.node.store.close()
        emit("bye", t, courier=self.id, loop=self.loop_stats(), missions_done=self.counters["missions_done"],
             telemetry_errors=self.telemetry_errors, voter=self.node is not None and self.node.is_voter,
             occupancy=self.occupancy.stats if self.occupancy is not None else None)


def first_error(failed: BaseExceptionGroup) -> BaseException:
    """The first error of a failed task group (the agent ends with it); any further ones are logged."""
    leaves: list[BaseException] = []
    pending: list[BaseException] = [failed]
    while pending:
        error = pending.pop(0)
        if isinstance(error, BaseExceptionGroup):
            pending[:0] = error.exceptions
        else:
            leaves.append(error)
    for other in leaves[1:]:
        log.error("another task failed too: %r", other)
    return leaves[0]


def run_agent(settings: AgentSettings) -> int:
    """Run one agent process until it is stopped; its exit status."""
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s")
    sys.setswitchinterval(SWITCH_INTERVAL)
    if settings.realtime > 0:
        # Threads made from now on (Zenoh's, asyncio's) inherit a raised CFS priority, so a thread holding the
        # GIL is not starved by other processes while the SCHED_FIFO control thread waits for it.
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, 0, REALTIME_NICE)
    return asyncio.run(Agent(settings).run())


def roster_of(text: str | None, courier: str) -> tuple[str, ...]:
    if not text:
        return (courier,)
    return tuple(n.strip() for n in text.split(",") if n.strip())


def default_paths(factory: str, courier: str, db: str | None, record: str | None) -> tuple[Path, Path]:
    base = Path("minifab-state") / factory
    return (Path(db) if db else base / f"{courier}.db", Path(record) if record else base / f"{courier}.jsonl")


def agent_command(layout: str | Path, courier: str, roster: Sequence[str], start: str | None, *, factory: str,
                  listen: Sequence[str], connect: Sequence[str], db: Path, record: Path, t0: float,
                  missions: Sequence[str] | None = None, seed: int | None = None,
                  stop_on_eof: bool = True, stats_every: float = 0.0, realtime: int = 0,
                  wait_go: bool = False, plant: str | None = None, plant_seed: int = 0,
                  test_faults: bool = False, gossip: bool = True, zenoh_args: Sequence[str] = (),
                  cache: CacheSettings | None = None, protocol: Sequence[str] = (), park: bool = True) -> list[str]:
    """The command line of one agent process (used by the launcher and the tests); ``zenoh_args``: its
    ``--zenoh-config``/``--mode`` (`options.zenoh_argv`); ``protocol``: its committee and fast paths
    (`ProtocolChoice.argv`; none: the defaults, derived from the roster)."""
    cmd = [sys.executable, "-m", "minifab.agents", "agent", "--layout", str(layout), "--id", courier,
           "--roster", ",".join(roster), "--factory", factory, "--db", str(db), "--record", str(record),
           "--t0", repr(t0)]
    if start is not None:
        cmd += ["--start", start]
    for endpoint in listen:
        cmd += ["--listen", endpoint]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    if missions is not None:
        cmd += ["--missions", ",".join(missions)]
    elif seed is not None:
        cmd += ["--seed", str(seed)]
    if stop_on_eof:
        cmd.append("--stop-on-eof")
    if stats_every > 0:
        cmd += ["--stats-every", repr(stats_every)]
    if realtime > 0:
        cmd += ["--realtime", str(realtime)]
    if wait_go:
        cmd.append("--wait-go")
    if plant is not None:
        cmd += ["--plant", plant]
    if plant_seed:
        cmd += ["--plant-seed", str(plant_seed)]
    if test_faults:
        cmd.append("--test-faults")
    if not gossip:
        cmd.append("--no-gossip")
    if not park:
        cmd.append("--no-park")
    if cache is not None and not cache.enabled:
        cmd.append("--no-cache")
    elif cache is not None and cache.directory is not None:
        cmd += ["--cache-dir", str(cache.directory)]
    cmd += [*zenoh_args, *protocol]
    return cmd


def wall_epoch() -> float:
    return time.time()


_IMPORTED = time.monotonic()


def process_age() -> float:
    """Seconds since this process started (Linux: from /proc; elsewhere: since this module was imported)."""
    try:
        with open("/proc/self/stat", "rb") as handle:
            fields = handle.read().rsplit(b")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22: start time after boot, in clock ticks
        return max(0.0, time.clock_gettime(time.CLOCK_BOOTTIME) - started)
    except (OSError, ValueError, IndexError, AttributeError):
        return time.monotonic() - _IMPORTED
