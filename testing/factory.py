"""A real factory under test (the `minifab_factory` fixture, docs/testing.md): courier agent processes on a user's
layout, real Zenoh on 127.0.0.1 (multicast scouting off, ports from the pytest-xdist worker's own range), a handle with
``await`` helpers and fault injection, and an audit of the agents' own recordings when the test ends.

`Factory` wraps a launcher `Fleet` (`minifab.agents.runtime.launcher`). `Factory.start` launches the agents (each
with ``--test-faults``: faults reach them through the stdin pipe this process owns, never over the network), waits
until every courier holds its start area, opens the start gate and waits until every control loop runs. Waits end on
an agent's life-cycle line or a telemetry record (`minifab.testing.telemetry`), or on their timeout. `Factory.finish`
(called by the plugin when the test body returns) stops every process, merges and audits the recordings and raises
`FactoryAuditError` unless the run is clean (except for the checks the test said it expects).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from minifab.testing.handle import FactoryHandle
from minifab.testing.layouts import resolve_layout

__all__ = ["DEFAULT_TIMEOUT", "Factory"]

T = TypeVar("T")
#: Seconds a wait of the handle blocks by default.
DEFAULT_TIMEOUT = 120.0


class Factory(FactoryHandle):
    """The handle of a real factory under test; build it through the ``minifab_factory`` fixture.

    ``layout``: the default layout (from the ``minifab_layout`` marker), ``workdir``: the run folder, ``plant``:
    ``planar`` or ``ideal``, ``expect``: checks the test expects to fail (``minifab_expect`` marker), ``keep``: keep
    the run folder even when the test passes, ``base``: the folder relative layout paths are looked up in,
    ``origin``: the test (its node id), named in errors.
    """

    def __init__(self, *, workdir: Path, layout: str | Path | None = None, plant: str = "planar",
                 expect: Iterable[str] = (), keep: bool = False, base: Path | None = None,
                 origin: str = "the test") -> None:
        super().__init__(workdir=workdir, layout=layout, expect=expect, keep=keep, base=base, origin=origin)
        self.plant = plant
        self.fleet: Any = None
        self.watch: Any = None
        self.relays: Any = None  # `minifab.testing.relays.Relays` between the couriers
        self.missions: dict[str, list[str]] | None = None
        self._began = 0.0
        self._finished = False

    # --- set-up -------------------------------------------------------------------------------------------
    @property
    def ids(self) -> list[str]:
        """The couriers, once started."""
        return list(self.fleet.ids) if self.fleet is not None else []

    async def start(self, couriers: int | None = None, *, starts: Mapping[str, str] | None = None,
                    missions: Mapping[str, Sequence[str]] | None = None, seed: int | None = None,
                    layout: str | Path | None = None, monitor: bool = False, go: bool = True,
                    timeout: float = DEFAULT_TIMEOUT, protocol: Any = None) -> Factory:
        """Launch the couriers and wait until all of them run.

        ``starts``: start station (or ``AREA@X,Y,THETA``) per courier id; without it ``couriers`` couriers
        ``C1..Cn`` start at conflict-free places drawn from ``seed`` (default 0). ``missions``: scripted stations per
        courier; else random lifelong missions from ``seed``; neither: no missions. ``layout``: a file (relative to
        the test's folder) or a bundled layout name, default the ``minifab_layout`` marker's. ``monitor``: also run
        the live monitor process (``monitor.json`` in the run folder). ``go=False``: return once every courier
        holds its start area, before anybody moves (set up faults, then `go`). ``protocol``: the committee and
        protocol paths (`minifab.agents.runtime.committee.ProtocolChoice`; default: the agents' defaults, 5 voters
        drawn from the roster, lazy held and thrifty on)."""
        __tracebackhide__ = True
        await _blocking(self._start, couriers, starts, missions, seed, layout, monitor, timeout, protocol)
        if go:
            await self.go(timeout)
        return self

    async def go(self, timeout: float = DEFAULT_TIMEOUT) -> Factory:
        """Open the start gate (`start` does unless ``go=False``) and wait until every control loop runs."""
        __tracebackhide__ = True
        fleet = self._fleet()
        if self._began:
            raise RuntimeError("the start gate is open already")
        for cid in fleet.ids:
            fleet.send(cid, "go")
        await _blocking(self._wait_all, lambda c: fleet.seen(c, "started"), timeout,
                        "every courier's control loop to start")
        self._began = time.monotonic()
        return self

    def _start(self, couriers, starts, missions, seed, layout, monitor, timeout, protocol=None) -> None:
        from minifab.agents.planning.missions import courier_ids
        from minifab.agents.runtime.committee import ProtocolChoice
        from minifab.agents.runtime.launcher import Fleet, FleetSpec
        from minifab.testing.ports import factory_ports
        from minifab.testing.relays import Relays
        from minifab.testing.telemetry import TelemetryWatch

        if self.fleet is not None:
            raise RuntimeError("this factory was started already (one start per test)")
        spec_layout = layout if layout is not None else self.layout_spec
        path = resolve_layout(spec_layout, self.base,
                              f"@pytest.mark.minifab_layout(...) or start(layout=...) of {self.origin}")
        ids = sorted(starts, key=lambda c: (len(c), c)) if starts else None
        if ids is None and missions:
            ids = sorted(missions, key=lambda c: (len(c), c))
        count = len(ids) if ids else couriers
        if not count:
            raise ValueError("start(): give couriers=N, starts={...} or missions={...}")
        self.missions = {c: list(m) for c, m in missions.items()} if missions else None
        ids = ids or courier_ids(count)
        strays = sorted(set(missions or ()) - set(ids))
        if strays:
            raise ValueError(f"start(): missions for {', '.join(strays)}, which are not couriers of this factory "
                             f"({', '.join(ids)})")
        ports = factory_ports(count + 1 + Relays.count(count))
        self.relays = Relays(dict(zip(ids, ports, strict=False)), ports[count + 1:])
        spec = FleetSpec(layout=path, couriers=count, ids=ids, workdir=self.workdir, seed=seed if missions is None
                         else None, missions=missions, starts=starts, monitor=monitor, plant=self.plant,
                         ports=ports[: count + 1], test_faults=True, gossip=False,
                         connect={c: self.relays.connect(c) for c in ids}, protocol=protocol or ProtocolChoice())
        try:
            fleet = self.fleet = Fleet(spec)
        except BaseException:
            self.relays.close()
            raise
        fleet.start()
        self.watch = TelemetryWatch(fleet.factory, fleet.endpoints[: len(fleet.ids)], fleet.layout)
        self._wait_all(lambda c: fleet.seen(c, "placed"), timeout, "every courier to hold its start area")
        self.watch.ready(fleet.ids, timeout)  # every courier knows the test's subscription before anybody moves
        for cid in fleet.ids:
            placed = fleet.seen(cid, "placed")[-1]
            self.watch.seed(cid, [placed["area"]], placed["t"])

    def _wait_all(self, seen: Callable[[str], Any], timeout: float, what: str) -> None:
        """Every courier's ``seen``, or RuntimeError with the log of one that exited first."""
        fleet = self.fleet

        def exited() -> list[str]:
            return [c for c in fleet.ids if fleet.seen(c, "exited") and not seen(c)]

        fleet.wait_for(lambda: exited() or all(seen(c) for c in fleet.ids), timeout, what)
        dead = exited()
        if dead:
            raise RuntimeError(f"courier {dead[0]} exited while waiting for {what}; its log "
                               f"{fleet.workdir / (dead[0] + '.log')} ends:\n{fleet.procs[dead[0]].log_tail()}")

    def _fleet(self) -> Any:
        if self.fleet is None:
            raise RuntimeError("the factory is not started: await factory.start(...) first")
        return self.fleet

    # --- waits ----------------------------------------------------------------------------------------------
    async def wait(self, predicate: Callable[[], T], what: str = "condition", timeout: float = DEFAULT_TIMEOUT) -> T:
        """``predicate()`` once truthy, re-checked on every telemetry record (the handle's `held`, `pose`, `live`
        views may be read in it); TimeoutError naming ``what``."""
        __tracebackhide__ = True
        self._fleet()
        return await _blocking(self.watch.wait_until, predicate, timeout, what)

    async def wait_missions(self, total: int | None = None, *, timeout: float = DEFAULT_TIMEOUT) -> None:
        """Every courier reported its scripted missions done, or (``total``) the couriers together ``total``
        missions (waits on the agents' ``mission`` lines)."""
        __tracebackhide__ = True
        fleet = self._fleet()
        if total is None and self.missions is None:
            raise ValueError("wait_missions(): the missions are random; give total=N")

        def done() -> bool:
            if total is not None:
                return sum(fleet.missions_done(c) for c in fleet.ids) >= total
            return all(fleet.missions_done(c) >= len(m) for c, m in self.missions.items())

        what = f"{total} missions" if total is not None else f"the scripted missions {self.missions}"
        await _blocking(fleet.wait_for, done, timeout, what)

    async def wait_held(self, courier: str, area: str, timeout: float = DEFAULT_TIMEOUT) -> None:
        """``courier`` holds ``area`` (a grant record seen on telemetry, and no release since)."""
        __tracebackhide__ = True
        await self.wait(lambda: area in self.watch.held.get(courier, ()), f"{courier} to hold {area}", timeout)

    async def wait_released(self, courier: str, area: str, timeout: float = DEFAULT_TIMEOUT) -> None:
        """``courier`` does not hold ``area`` (released, or never granted)."""
        __tracebackhide__ = True
        await self.wait(lambda: area not in self.watch.held.get(courier, ()), f"{courier} to release {area}", timeout)

    async def wait_record(self, predicate: Callable[[dict], bool], what: str = "a record",
                          timeout: float = DEFAULT_TIMEOUT) -> dict:
        """The first telemetry record from now on (a dict in the recording format, docs/recording-format.md)
        matching ``predicate``."""
        __tracebackhide__ = True
        self._fleet()
        return await _blocking(self.watch.wait_record, predicate, timeout, what)

    def now(self) -> float:
        """The run's clock t (the records' time base: seconds since the launcher's epoch)."""
        return time.time() - self._fleet().t0

    def held(self, courier: str) -> set[str]:
        """The areas ``courier`` holds as its telemetry tells (a copy)."""
        return set(self.watch.held.get(courier, ())) if self.watch is not None else set()

    def pose(self, courier: str) -> tuple[float, float, float] | None:
        """``courier``'s last pose on telemetry (x, y, θ)."""
        state = self.watch.last_state.get(courier) if self.watch is not None else None
        return tuple(state["x"]) if state else None

    @property
    def live(self) -> Any:
        """The live `Auditor` fed from telemetry (``live.violating()``, ``live.colliding()``, ``live.counts``)."""
        return self.watch.auditor

    def missions_done(self, courier: str) -> int:
        """Missions ``courier`` reported done (over its lives)."""
        return self._fleet().missions_done(courier)

    # --- faults ---------------------------------------------------------------------------------------------
    def kill(self, courier: str) -> None:
        """SIGKILL one courier's process: no clean shutdown; its drive brakes inside its areas, which stay held.
        Returns once the process is reaped; `held` then tells, for each courier of that process, what its own
        recording ends with (it is final, and every release in it was on disk before it was sent), not what the
        telemetry had delivered so far."""
        fleet = self._fleet()
        fleet.kill(courier)
        if self.watch is not None:
            process = fleet.process_of.get(courier, courier)
            for member in [c for c in fleet.ids if fleet.process_of.get(c, c) == process]:
                if fleet.recording(member).exists():
                    self.watch.settle(member, fleet.recording(member))

    async def restart(self, courier: str, timeout: float = DEFAULT_TIMEOUT) -> dict[str, Any]:
        """Start a killed (or stopped) courier again with the same command line and wait until its control loop
        runs; its ``started`` line (``held``, ``pose``, ``incarnation``)."""
        __tracebackhide__ = True
        fleet = self._fleet()
        fleet.restart(courier)
        life = fleet.procs[courier].lives
        await _blocking(fleet.wait_for, lambda: bool(fleet.seen(courier, "started", life)), timeout,
                                f"{courier} to restart")
        started = fleet.seen(courier, "started", life)[0]
        self.watch.seed(courier, started["held"], started["t"], recording=fleet.recording(courier))
        return started

    async def drive_out(self, courier: str, direction: tuple[float, float] = (1.0, 0.0), distance: float = 0.5,
                        timeout: float = 30.0) -> None:
        """Test-only fault: ``courier``'s drive ignores its controller and carries it ``distance`` m along
        ``direction`` (out of the areas it holds). The audit then finds an area violation: say so with
        ``expect("area_violations")`` if the test wants it."""
        __tracebackhide__ = True
        await self._fault(courier, f"drive-out {direction[0]!r} {direction[1]!r} {distance!r}", timeout)

    async def slow(self, courier: str, ms: float, timeout: float = 30.0) -> None:
        """Test-only fault: every control tick of ``courier`` takes ``ms`` ms longer (0 ends it)."""
        __tracebackhide__ = True
        await self._fault(courier, f"slow {ms!r}", timeout)

    async def clear_faults(self, courier: str, timeout: float = 30.0) -> None:
        """End ``courier``'s test-only faults."""
        __tracebackhide__ = True
        await self._fault(courier, "clear", timeout)

    def partition(self, group: Iterable[str], other: Iterable[str] | None = None) -> None:
        """Cut the network between the couriers of ``group`` and those of ``other`` (default: all the rest), both
        ways: the relays between them close their connections and refuse new ones until `heal`. The test process's
        telemetry still reaches every courier."""
        self._fleet()
        group = set(group)
        unknown = group - set(self.ids) | (set(other or ()) - set(self.ids))
        if unknown:
            raise ValueError(f"partition(): no courier {', '.join(sorted(unknown))} in this factory ({self.ids})")
        self.relays.partition(group, set(other) if other is not None else set(self.ids) - group)

    def heal(self) -> None:
        """End every partition (the couriers reconnect on their own within about a second)."""
        self._fleet()
        self.relays.heal()

    async def _fault(self, courier: str, text: str, timeout: float) -> None:
        __tracebackhide__ = True
        fleet = self._fleet()
        child = fleet.procs[courier]
        since = child.mark()
        if not child.try_send(f"fault {text}"):
            raise RuntimeError(f"{courier} does not run: cannot inject 'fault {text}'")
        event = await _blocking(child.wait_event, lambda e: e["event"] == "fault", timeout, since)
        if "error" in event:
            raise ValueError(event["error"])

    # --- the end --------------------------------------------------------------------------------------------
    def finish(self, check: bool = True) -> dict[str, Any] | None:
        """Stop everything, merge and audit the recordings (once); with ``check`` (once), `assert_clean` with the
        expected checks. The summary (None if never started). The plugin calls it when the test body returns."""
        if self.fleet is not None and not self._finished:
            self._finished = True
            fleet = self.fleet
            try:
                if self.watch is not None:
                    self.watch.close()
            finally:
                fleet.stop()
                fleet.supervisor.close()
                self.relays.close()
            merged = self.workdir / "run.jsonl"
            fleet.merge(merged)
            summary = fleet.audit(merged, time.monotonic() - self._began if self._began else None)
            summary["recording"] = str(merged)
            summary["layout"] = str(fleet.spec.layout)
            self.summary = summary
        return self._verdict(check)


async def _blocking(fn: Callable[..., T], *args: Any) -> T:
    """``fn(*args)`` in a worker thread (the event loop keeps running); an error is re-raised without the worker's
    frames, so the test's report shows the call that failed (a wait that timed out, a layout not found)."""
    __tracebackhide__ = True
    try:
        return await asyncio.to_thread(fn, *args)
    except Exception as error:  # the worker's frames say nothing about the test
        raise error.with_traceback(None) from None
