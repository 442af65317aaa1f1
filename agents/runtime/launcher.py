"""Launch a factory on this machine: N courier agents and a monitor, each its own process (docs/agents.md).

Networking: peer to peer with explicit endpoints and multicast scouting off. Every process listens on
``tcp/HOST:PORT_i`` and connects to every other process's endpoint (a full mesh: Zenoh 1.x peers do not relay for
other peers). The same `agent_command` lines run across machines with each machine's own HOST (docs/agents.md
"A real LAN").

The launcher gives every process the run's epoch (``--t0``), so all records share one clock; it starts processes in
their own session (Ctrl-C reaches the launcher only, which then stops them in order: SIGTERM, a grace period, and
SIGKILL for stragglers), keeps each one's stdin open (agents run with ``--stop-on-eof``, so they also stop if the
launcher dies) and reads their JSON life-cycle lines (`seen`, `wait_for`). The processes themselves are a
`supervisor.Supervisor`'s children.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.planning.missions import courier_ids, start_places
from minifab.agents.runtime.agent import agent_command
from minifab.agents.runtime.defaults import DEFAULT_PLANT
from minifab.agents.runtime.supervisor import EXITED, Child, ChildExited, Supervisor
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import load_layout
from minifab.layouts.model import Layout
from minifab.protocol.zenoh_config import free_ports

__all__ = ["CONTRACT_KEYS", "STOP_GRACE", "Fleet", "FleetSpec", "ordered_summary",
           "run_fleet", "start_spec"]

#: Seconds a process gets to stop after SIGTERM before it is killed.
STOP_GRACE = 15.0


@dataclass(frozen=True)
class FleetSpec:
    """What to launch. ``missions``: scripted stations per courier (else random from ``seed``, else none);
    ``starts``: start spec per courier (station id or ``AREA@X,Y,THETA``; default: conflict-free places)."""

    layout: Path
    couriers: int
    factory: str = ""
    workdir: Path | None = None
    seed: int | None = 0
    missions: Mapping[str, Sequence[str]] | None = None
    starts: Mapping[str, str] | None = None
    host: str = "127.0.0.1"
    ports: Sequence[int] | None = None  # couriers + 1 (the monitor's last)
    monitor: bool = True
    realtime: int = 0
    stats_every: float = 0.0
    monitor_progress: float = 2.0
    ids: Sequence[str] | None = None
    plant: str = DEFAULT_PLANT  # the agents' simulated plant (`minifab agent --plant`)
    plant_seed: int = 0
    test_faults: bool = False  # agents accept test-only faults on stdin (`minifab agent --test-faults`)
    connect: Mapping[str, Sequence[str]] | None = None  # per courier: its --connect (default: every other process)
    gossip: bool = True  # Zenoh gossip scouting of the agents (off: only the --connect endpoints)


def start_spec(place: Any) -> str:
    """The ``--start`` of a start place: its station, or ``AREA@X,Y,THETA``."""
    if place.station is not None:
        return place.station
    x, y, theta = place.pose
    return f"{place.area}@{x!r},{y!r},{theta!r}"


class Fleet:
    """A launched factory; use as a context manager (stops everything on exit)."""

    def __init__(self, spec: FleetSpec, *, layout: Layout | None = None,
                 on_line: Callable[[str, str], None] | None = None) -> None:
        if spec.couriers < 1:
            raise InputError(f"--couriers {spec.couriers}: must be at least 1")
        self.spec = spec
        self.layout = layout or load_layout(spec.layout, certify_goals=False)
        self.ids = list(spec.ids) if spec.ids else courier_ids(spec.couriers)
        self.factory = spec.factory or f"run{os.getpid()}x{int(time.time() * 1000) % 10**8}"
        # Children in their own session (Ctrl-C reaches the launcher only); the run folder is kept.
        self.supervisor = Supervisor(workdir=spec.workdir, temp_prefix="minifab-run-", keep_temp=True,
                                     new_session=True, on_line=on_line)
        self.workdir = self.supervisor.workdir
        leftovers = sorted(p.name for p in self.workdir.iterdir() if p.suffix in (".db", ".jsonl")
                           or p.name.endswith(".courier.json"))
        if leftovers:
            raise InputError(f"{self.workdir}: holds the state of an earlier run ({', '.join(leftovers[:4])}"
                             f"{', ...' if len(leftovers) > 4 else ''}); its agents would recover from it: use an "
                             "empty folder")
        self.cancel = self.supervisor.cancel  # set (e.g. by Ctrl-C) to abandon any wait
        ports = list(spec.ports) if spec.ports else free_ports(len(self.ids) + 1)
        if len(ports) < len(self.ids) + 1:
            raise InputError(f"--base-port: need {len(self.ids) + 1} ports, got {len(ports)}")
        self.endpoints = [f"tcp/{spec.host}:{p}" for p in ports[: len(self.ids) + 1]]
        if spec.starts is not None:
            self.starts = {c: spec.starts[c] for c in self.ids}
        else:
            places = start_places(self.layout, len(self.ids), conflict_relation(self.layout), spec.seed or 0)
            self.starts = {c: start_spec(p) for c, p in zip(self.ids, places, strict=True)}
        self.t0 = time.time()
        self.procs: dict[str, Child] = self.supervisor.children
        for index, cid in enumerate(self.ids):
            self.supervisor.add(cid, self._agent_cmd(index, cid), self.workdir / f"{cid}.log")
        if spec.monitor:
            self.supervisor.add("monitor", self._monitor_cmd(), self.workdir / "monitor.log")

    # --- command lines ------------------------------------------------------------------------------------
    def db(self, cid: str) -> Path:
        """The agent's protocol store (its physical state is kept beside it)."""
        return self.workdir / f"{cid}.db"

    def recording(self, cid: str) -> Path:
        """The agent's own recording."""
        return self.workdir / f"{cid}.jsonl"

    @property
    def monitor_json(self) -> Path:
        """The live monitor's summary file."""
        return self.workdir / "monitor.json"

    def _agent_cmd(self, index: int, cid: str) -> list[str]:
        spec = self.spec
        others = [e for i, e in enumerate(self.endpoints) if i != index and (spec.monitor or i < len(self.ids))]
        if spec.connect is not None:
            others = [*spec.connect[cid], *self.endpoints[len(self.ids):len(self.ids) + spec.monitor]]
        missions = spec.missions.get(cid, ()) if spec.missions is not None else None
        return agent_command(spec.layout, cid, self.ids, self.starts[cid], factory=self.factory,
                             listen=[self.endpoints[index]], connect=others, db=self.db(cid),
                             record=self.recording(cid), t0=self.t0, missions=missions,
                             seed=spec.seed if spec.missions is None else None, stop_on_eof=True,
                             stats_every=spec.stats_every, realtime=spec.realtime, wait_go=True,
                             plant=spec.plant, plant_seed=spec.plant_seed, test_faults=spec.test_faults,
                             gossip=spec.gossip)

    def _monitor_cmd(self) -> list[str]:
        cmd = [sys.executable, "-m", "minifab.agents", "monitor", "--factory", self.factory, "--layout",
               str(self.spec.layout), "--listen", self.endpoints[-1], "--json", str(self.monitor_json),
               "--progress", repr(self.spec.monitor_progress)]
        for endpoint in self.endpoints[: len(self.ids)]:
            cmd += ["--connect", endpoint]
        return cmd

    def commands(self) -> dict[str, list[str]]:
        """Every process's command line, by name."""
        return {name: list(p.cmd) for name, p in self.procs.items()}

    # --- processes ----------------------------------------------------------------------------------------
    def spawn(self, name: str) -> None:
        """Start a new life of one process (RuntimeError if it still runs)."""
        self.procs[name].spawn()

    def start(self) -> Fleet:
        """Spawn every process (if one cannot be spawned, stop those that were and re-raise)."""
        try:
            for name in self.procs:
                self.spawn(name)
        except BaseException:
            self.stop()
            self.supervisor.close()
            raise
        return self

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.supervisor.close()

    def send(self, name: str, line: str) -> None:
        """One line to a running process's stdin (nothing if it does not run)."""
        self.procs[name].try_send(line)

    def go(self, timeout: float = 180.0) -> None:
        """The start gate: once every courier holds its start area, let them all move."""
        def placed() -> bool:
            for cid in self.ids:
                if not self.seen(cid, "placed") and self.seen(cid, EXITED, self.procs[cid].lives):
                    raise ChildExited(f"{cid} exited before it held its start area (run folder {self.workdir}); "
                                      f"stderr: {self.procs[cid].log_tail()}")
            return all(self.seen(c, "placed") for c in self.ids)

        self.wait_for(placed, timeout, "every courier to hold its start area")
        for cid in self.ids:
            self.send(cid, "go")
        self.wait_started(timeout)

    def restart(self, name: str) -> None:
        """Start a (killed or stopped) agent again with the same command line: it recovers its persisted state."""
        self.spawn(name)
        self.send(name, "go")  # only used if it died before it ever started

    def kill(self, name: str) -> None:
        """SIGKILL one process (crash test): no clean shutdown at all."""
        self.procs[name].kill()

    def seen(self, name: str, event: str, life: int | None = None) -> list[dict]:
        """The ``event`` lines of one process (of one life, if given)."""
        return self.procs[name].select(lambda e: e["event"] == event and (life is None or e["life"] == life))

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str = "condition") -> None:
        """Block until ``predicate()`` holds, re-checked on every event line of any process; TimeoutError,
        InterruptedError once `cancel` is set."""
        self.supervisor.wait_until(predicate, timeout, what, describe=lambda: (
            f"timed out after {timeout:g} s waiting for {what} (run folder {self.workdir}); {self.status()}"))

    def status(self) -> str:
        """One line per process: alive or not, its life and its last few events (for a timeout's message)."""
        lines = []
        for name, proc in self.procs.items():
            last = [e.get("event") for e in proc.events[-4:]]
            lines.append(f"{name}: {'running' if proc.alive() else 'not running'}, life {proc.lives}, last events "
                         f"{last}")
        return "processes: " + "; ".join(lines)

    def wait_started(self, timeout: float = 120.0, names: Sequence[str] | None = None) -> None:
        """Every agent of ``names`` (default: all) reported ``started`` in its current life."""
        names = list(names or self.ids)
        self.wait_for(lambda: all(self.seen(n, "started", self.procs[n].lives) for n in names), timeout,
                      f"agents {', '.join(names)} to start")

    def missions_done(self, name: str) -> int:
        """The missions one agent reported done (over its lives)."""
        done = [e.get("done", 0) for e in self.seen(name, "mission")]
        return max(done, default=0)

    def alive(self, name: str) -> bool:
        """Whether the process runs now."""
        return self.procs[name].alive()

    def stop(self, names: Sequence[str] | None = None, grace: float = STOP_GRACE) -> dict[str, int | None]:
        """SIGTERM (agents first, the monitor last), wait, SIGKILL stragglers; return exit codes."""
        order = list(names) if names is not None else [*self.ids, *(["monitor"] if "monitor" in self.procs else [])]
        codes: dict[str, int | None] = {}
        for group in ([n for n in order if n != "monitor"], [n for n in order if n == "monitor"]):
            codes.update(self.supervisor.stop(group, grace))
        return codes

    # --- results ------------------------------------------------------------------------------------------
    def loop_stats(self) -> dict[str, Any]:
        """Control-loop counters of every agent life (from their ``bye`` lines; a killed life has none)."""
        out: dict[str, Any] = {}
        overruns = periods = 0
        for cid in self.ids:
            lives = [e["loop"] for e in self.seen(cid, "bye") if e.get("loop")]
            out[cid] = lives
            for loop in lives:
                overruns += loop["overruns"]
                periods += loop["periods"]
        out["total"] = {"overruns": overruns, "periods": periods,
                        "overrun_fraction": round(overruns / periods, 6) if periods else None}
        return out

    def merge(self, out: str | Path) -> int:
        """Merge the agents' own recordings into ``out``; the number of records."""
        from minifab.agents.recording import write_merged

        files = [self.recording(c) for c in self.ids if self.recording(c).exists()]
        return write_merged(files, out)

    def audit(self, merged: str | Path, duration: float | None = None) -> dict[str, Any]:
        """The summary JSON of the run (the Auditor on the merged recording) plus launcher details."""
        from minifab.agents.monitor.auditor import AuditSettings
        from minifab.agents.monitor.report import audit_files

        summary, _ = audit_files([str(merged)], str(self.spec.layout), AuditSettings())
        if duration:  # throughput_per_min stays the Auditor's: missions divided by the recorded span
            summary["run_seconds"] = round(duration, 3)
        summary["control_loop"] = self.loop_stats()
        summary["factory"] = self.factory
        summary["workdir"] = str(self.workdir)
        summary["endpoints"] = dict(zip([*self.ids, "monitor"], self.endpoints, strict=False))
        if self.monitor_json.exists():
            with contextlib.suppress(ValueError, OSError):
                live = json.loads(self.monitor_json.read_text())
                summary["live_monitor"] = {k: live.get(k) for k in (
                    "clean", "missions_completed", "collisions", "area_violations", "reservation_overlaps", "live")}
        return summary


CONTRACT_KEYS = ("missions_completed", "collisions", "area_violations", "reservation_overlaps", "deadlocks_detected",
                 "deadlocks_resolved", "longest_wait_s", "acquire_latency_ms", "throughput_per_min")


def ordered_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The issue's keys first, then the rest."""
    return {**{k: summary[k] for k in CONTRACT_KEYS if k in summary},
            **{k: v for k, v in summary.items() if k not in CONTRACT_KEYS}}


def run_fleet(spec: FleetSpec, duration: float, *, record: str | Path | None = None,
              progress: Callable[[str], None] | None = None, stop: threading.Event | None = None,
              start_timeout: float = 180.0) -> dict[str, Any]:
    """Launch, wait until every agent runs, run ``duration`` s (or until ``stop``), stop, merge, audit."""
    def on_line(name: str, line: str) -> None:
        if progress is not None and name == "monitor" and line.startswith("monitor "):
            progress(line)

    fleet = Fleet(spec, on_line=on_line)
    stop = stop or threading.Event()
    with fleet:
        if progress is not None:
            progress(f"factory {fleet.factory}: {len(fleet.ids)} couriers, run folder {fleet.workdir}")
        watcher = threading.Thread(target=lambda: (stop.wait(), fleet.cancel.set()), daemon=True)
        watcher.start()
        with contextlib.suppress(InterruptedError):  # stopped during start-up: still stop, merge and audit
            fleet.go(start_timeout)
        began = time.monotonic()
        if progress is not None:
            progress(f"all {len(fleet.ids)} agents running; {duration:g} s of missions")
        next_line = began + 5.0
        while not stop.is_set():
            left = began + duration - time.monotonic()
            if left <= 0:
                break
            stop.wait(min(left, max(0.0, next_line - time.monotonic()), 0.5))  # a period, not synchronisation
            if progress is not None and time.monotonic() >= next_line:
                next_line += 5.0
                done = sum(fleet.missions_done(c) for c in fleet.ids)
                progress(f"t = {time.monotonic() - began:5.1f} s: {done} missions done")
        ran = time.monotonic() - began
        fleet.stop()
    merged = Path(record) if record else fleet.workdir / "run.jsonl"
    merged.parent.mkdir(parents=True, exist_ok=True)
    fleet.merge(merged)
    summary = fleet.audit(merged, ran)
    summary["recording"] = str(merged)
    return ordered_summary(summary)
