"""Launch a factory on this machine: N courier agents and a monitor, each its own process (docs/agents.md).

Networking: peer to peer with explicit endpoints and multicast scouting off. Every process listens on
``tcp/HOST:PORT_i`` and connects to every other process's endpoint (a full mesh: Zenoh 1.x peers do not relay for
other peers). The same `agent_command` lines run across machines with each machine's own HOST (docs/agents.md
"A real LAN").

The launcher gives every process the run's epoch (``--t0``), so all records share one clock; it starts processes in
their own session (Ctrl-C reaches the launcher only, which then stops them in order: SIGTERM, a grace period, and
SIGKILL for stragglers), keeps each one's stdin open (agents run with ``--stop-on-eof``, so they also stop if the
launcher dies) and reads their JSON life-cycle lines (`events`, `wait_for`).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from minifab.agents.agent import DEFAULT_PLANT, agent_command
from minifab.agents.courier_routing import conflict_relation
from minifab.agents.errors import InputError
from minifab.agents.layout import Layout, load_layout
from minifab.agents.missions import courier_ids, start_places
from minifab.protocol.zenoh_config import free_ports

#: SCHED_FIFO priority of the agents' control threads (agents fall back to normal scheduling if not permitted).
DEFAULT_REALTIME = 10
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


@dataclass
class Proc:
    name: str
    cmd: list[str]
    popen: subprocess.Popen | None = None
    lives: int = 0
    events: list[dict] = field(default_factory=list)
    log: Path | None = None


def start_spec(place) -> str:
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
        self.workdir = Path(spec.workdir) if spec.workdir else Path(tempfile.mkdtemp(prefix="minifab-run-"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        leftovers = sorted(p.name for p in self.workdir.iterdir() if p.suffix in (".db", ".jsonl")
                           or p.name.endswith(".courier.json"))
        if leftovers:
            raise InputError(f"{self.workdir}: holds the state of an earlier run ({', '.join(leftovers[:4])}"
                             f"{', ...' if len(leftovers) > 4 else ''}); its agents would recover from it: use an "
                             "empty folder")
        self.on_line = on_line
        self.cancel = threading.Event()  # set (e.g. by Ctrl-C) to abandon any wait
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
        self.events: queue.Queue[tuple[str, dict]] = queue.Queue()
        self.procs: dict[str, Proc] = {}
        self._lock = threading.Lock()
        for index, cid in enumerate(self.ids):
            self.procs[cid] = Proc(cid, self._agent_cmd(index, cid), log=self.workdir / f"{cid}.log")
        if spec.monitor:
            self.procs["monitor"] = Proc("monitor", self._monitor_cmd(), log=self.workdir / "monitor.log")

    # --- command lines ------------------------------------------------------------------------------------
    def db(self, cid: str) -> Path:
        return self.workdir / f"{cid}.db"

    def recording(self, cid: str) -> Path:
        return self.workdir / f"{cid}.jsonl"

    @property
    def monitor_json(self) -> Path:
        return self.workdir / "monitor.json"

    def _agent_cmd(self, index: int, cid: str) -> list[str]:
        spec = self.spec
        others = [e for i, e in enumerate(self.endpoints) if i != index and (spec.monitor or i < len(self.ids))]
        missions = spec.missions.get(cid, ()) if spec.missions is not None else None
        return agent_command(spec.layout, cid, self.ids, self.starts[cid], factory=self.factory,
                             listen=[self.endpoints[index]], connect=others, db=self.db(cid),
                             record=self.recording(cid), t0=self.t0, missions=missions,
                             seed=spec.seed if spec.missions is None else None, stop_on_eof=True,
                             stats_every=spec.stats_every, realtime=spec.realtime, wait_go=True,
                             plant=spec.plant, plant_seed=spec.plant_seed)

    def _monitor_cmd(self) -> list[str]:
        cmd = [sys.executable, "-m", "minifab.agents", "monitor", "--factory", self.factory, "--layout",
               str(self.spec.layout), "--listen", self.endpoints[-1], "--json", str(self.monitor_json),
               "--progress", repr(self.spec.monitor_progress)]
        for endpoint in self.endpoints[: len(self.ids)]:
            cmd += ["--connect", endpoint]
        return cmd

    def commands(self) -> dict[str, list[str]]:
        return {name: list(p.cmd) for name, p in self.procs.items()}

    # --- processes ----------------------------------------------------------------------------------------
    def spawn(self, name: str) -> None:
        proc = self.procs[name]
        if proc.popen is not None and proc.popen.poll() is None:
            raise RuntimeError(f"{name} is still running")
        log = proc.log.open("ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc.popen = subprocess.Popen(proc.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                                      start_new_session=True, env=env)
        log.close()
        proc.lives += 1
        threading.Thread(target=self._read, args=(proc, proc.popen), daemon=True, name=f"read-{name}").start()

    def _read(self, proc: Proc, popen: subprocess.Popen) -> None:
        for raw in popen.stdout:
            line = raw.decode(errors="replace").rstrip("\n")
            event = None
            if line.startswith("{"):
                with contextlib.suppress(ValueError):
                    event = json.loads(line)
            if isinstance(event, dict) and "event" in event:
                event["life"] = proc.lives
                with self._lock:
                    proc.events.append(event)
                self.events.put((proc.name, event))
            elif self.on_line is not None:
                self.on_line(proc.name, line)
        popen.stdout.close()
        self.events.put((proc.name, {"event": "exit", "life": proc.lives}))

    def start(self) -> Fleet:
        for name in self.procs:
            self.spawn(name)
        return self

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def send(self, name: str, line: str) -> None:
        popen = self.procs[name].popen
        if popen is not None and popen.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                popen.stdin.write(line.encode() + b"\n")
                popen.stdin.flush()

    def go(self, timeout: float = 180.0) -> None:
        """The start gate: once every courier holds its start area, let them all move."""
        self.wait_for(lambda: all(self.seen(c, "placed") for c in self.ids), timeout,
                      "every courier to hold its start area")
        for cid in self.ids:
            self.send(cid, "go")
        self.wait_started(timeout)

    def restart(self, name: str) -> None:
        """Start a (killed or stopped) agent again with the same command line: it recovers its persisted state."""
        self.spawn(name)
        self.send(name, "go")  # only used if it died before it ever started

    def kill(self, name: str) -> None:
        """SIGKILL one process (crash test): no clean shutdown at all."""
        popen = self.procs[name].popen
        if popen is not None and popen.poll() is None:
            popen.kill()
            popen.wait(10)

    def seen(self, name: str, event: str, life: int | None = None) -> list[dict]:
        with self._lock:
            return [e for e in self.procs[name].events if e["event"] == event and (life is None or e["life"] == life)]

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str = "condition") -> None:
        """Block until ``predicate()`` holds, re-checked on every event line of any process; TimeoutError."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if self.cancel.is_set():
                raise InterruptedError(f"stopped while waiting for {what}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what} (run folder {self.workdir})")
            with contextlib.suppress(queue.Empty):
                self.events.get(timeout=min(left, 0.5))

    def wait_started(self, timeout: float = 120.0, names: Sequence[str] | None = None) -> None:
        names = list(names or self.ids)
        self.wait_for(lambda: all(self.seen(n, "started", self.procs[n].lives) for n in names), timeout,
                      f"agents {', '.join(names)} to start")

    def missions_done(self, name: str) -> int:
        done = [e.get("done", 0) for e in self.seen(name, "mission")]
        return max(done, default=0)

    def alive(self, name: str) -> bool:
        popen = self.procs[name].popen
        return popen is not None and popen.poll() is None

    def stop(self, names: Sequence[str] | None = None, grace: float = STOP_GRACE) -> dict[str, int | None]:
        """SIGTERM (agents first, the monitor last), wait, SIGKILL stragglers; return exit codes."""
        order = list(names) if names is not None else [*self.ids, *(["monitor"] if "monitor" in self.procs else [])]
        codes: dict[str, int | None] = {}
        for group in ([n for n in order if n != "monitor"], [n for n in order if n == "monitor"]):
            for name in group:
                popen = self.procs[name].popen
                if popen is not None and popen.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        popen.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace
            for name in group:
                popen = self.procs[name].popen
                if popen is None:
                    continue
                try:
                    popen.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    popen.kill()
                    popen.wait(10)
                with contextlib.suppress(Exception):
                    popen.stdin.close()
                codes[name] = popen.returncode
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
        from minifab.agents.recording import write_merged

        files = [self.recording(c) for c in self.ids if self.recording(c).exists()]
        return write_merged(files, out)

    def audit(self, merged: str | Path, duration: float | None = None) -> dict[str, Any]:
        """The summary JSON of the run (the Auditor on the merged recording) plus launcher details."""
        from minifab.agents.commands.audit import audit_files
        from minifab.agents.monitor import AuditSettings

        summary, _ = audit_files([str(merged)], str(self.spec.layout), AuditSettings())
        if duration:
            summary["throughput_per_min"] = round(60.0 * summary["missions_completed"] / duration, 4)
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
