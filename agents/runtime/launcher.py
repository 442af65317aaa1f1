"""Launch a factory on this machine: N courier agents and a monitor, each its own process (docs/agents.md), or
with ``per_process`` K > 1 the couriers K to an agent host process (`runtime.host`, ``minifab host``).

Networking: peer to peer with explicit endpoints and multicast scouting off. Every process listens on
``tcp/HOST:PORT_i`` and connects to every other process's endpoint (a full mesh: Zenoh 1.x peers do not relay for
other peers). The same `agent_command` lines run across machines with each machine's own HOST (docs/agents.md
"A real LAN").

The launcher gives every process the run's epoch (``--t0``), so all records share one clock; it starts processes in
their own session (Ctrl-C reaches the launcher only, which then stops them in order: SIGTERM, a grace period, and
SIGKILL for stragglers), keeps each one's stdin open (agents run with ``--stop-on-eof``, so they also stop if the
launcher dies) and reads their JSON life-cycle lines (`seen`, `wait_for`). The processes themselves are a
`supervisor.Supervisor`'s children.

Hosted couriers (``per_process`` > 1): processes ``host1``, ``host2``, ... each run K couriers (the last one the
rest), every courier still with its own endpoint, identity, store and recording. The methods that take a courier
(`seen`, `kill`, `restart`, `alive`, `stop`, ...) act on the process that hosts it and see that courier's lines
only: killing or restarting a courier kills or restarts its whole host (the crash of each of its couriers).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.planning.missions import courier_ids, start_places
from minifab.agents.runtime.agent import AgentSettings, agent_command
from minifab.agents.runtime.committee import ProtocolChoice
from minifab.agents.runtime.defaults import DEFAULT_PLANT
from minifab.agents.runtime.hosts import MONITOR, HostsPlan
from minifab.agents.runtime.supervisor import EXITED, Child, ChildExited, Supervisor
from minifab.layouts.cache import CacheSettings, CacheState, default_cache_dir, load_layout_cached, plant_layout_cached
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import load_layout
from minifab.layouts.model import Layout
from minifab.protocol.zenoh_config import free_ports

__all__ = ["CONTRACT_KEYS", "REALTIME_LIMIT", "STOP_GRACE", "Fleet", "FleetSpec", "ordered_summary",
           "print_host_commands", "realtime_line", "run_fleet", "start_spec", "startup_line"]


#: Seconds a process gets to stop after SIGTERM before it is killed.
STOP_GRACE = 15.0
#: A run is real time when fewer than this fraction of its control periods were missed (`realtime_line`).
REALTIME_LIMIT = 0.01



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
    cache: CacheSettings = field(default_factory=CacheSettings)  # the certification cache of launcher and agents
    zenoh_config: Path | None = None  # every process's --zenoh-config (a Zenoh JSON5 file)
    mode: str | None = None  # every process's --mode (peer, client: then they neither listen nor list each other)
    hosts: HostsPlan | None = None  # which host runs each process (`runtime.hosts`; the commands are printed)
    tls: Path | None = None  # the factory PKI folder (`minifab pki init`): mutual TLS, identity folder tls/<name> each
    per_process: int = 1  # couriers per process: 1 each (the default); K > 1: agent hosts of K (`runtime.host`)
    protocol: ProtocolChoice = field(default_factory=ProtocolChoice)  # committee, lazy held, thrifty (`committee`)
    park: bool = True  # idle couriers drive to a parking station (False: `minifab agent --no-park`, they stay)


def start_spec(place: Any) -> str:
    """The ``--start`` of a start place: its station, or ``AREA@X,Y,THETA``."""
    if place.station is not None:
        return place.station
    x, y, theta = place.pose
    return f"{place.area}@{x!r},{y!r},{theta!r}"


class Fleet:
    """A launched factory; use as a context manager (stops everything on exit)."""

    def __init__(self, spec: FleetSpec, *, layout: Layout | None = None,
                 on_line: Callable[[str, str], None] | None = None,
                 progress: Callable[[str], None] | None = None) -> None:
        self.launched = time.monotonic()  # start-up figures (`startup`) count from here
        self.progress = progress  # one line per start-up phase
        #: Start-up figures: cache state, seconds to certify, to every agent running, to the first mission.
        self.startup: dict[str, Any] = {}
        if spec.couriers < 1:
            raise InputError(f"--couriers {spec.couriers}: must be at least 1")
        if spec.per_process < 1 or (spec.per_process > 1 and spec.hosts is not None):
            raise InputError(f"--per-process {spec.per_process}: must be at least 1 (and 1 with --hosts)")
        if spec.mode == "client" and spec.zenoh_config is None:
            raise InputError("--mode client: clients reach each other only through a router; give --zenoh-config "
                             "FILE whose connect/endpoints name it (docs/deployment.md)")
        self.spec = spec
        # one cache directory for the launcher and its agents, resolved here (not by each agent's environment)
        self.cache = spec.cache if spec.cache.directory is not None or not spec.cache.enabled else \
            CacheSettings(directory=default_cache_dir())
        self.layout = layout or load_layout(spec.layout, certify_goals=False)
        self.ids = list(spec.ids) if spec.ids else courier_ids(spec.couriers)
        #: The committee and fast paths of every agent, resolved once for the roster and passed to each explicitly.
        self.protocol = spec.protocol.resolved(self.ids)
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
        if spec.hosts is not None:  # each process listens on its host's address
            self.endpoints = [f"tcp/{spec.hosts.host_of(n).address}:{p}"
                              for n, p in zip([*self.ids, MONITOR], ports, strict=False)]
        self.identities = self._issue_identities()
        if spec.starts is not None:
            self.starts = {c: spec.starts[c] for c in self.ids}
        else:
            places = start_places(self.layout, len(self.ids), conflict_relation(self.layout), spec.seed or 0)
            self.starts = {c: start_spec(p) for c, p in zip(self.ids, places, strict=True)}
        self.t0 = time.time()
        self.procs: dict[str, Child] = self.supervisor.children
        #: The process that runs each courier (itself, or its agent host ``hostN``).
        self.process_of: dict[str, str] = {cid: cid for cid in self.ids}
        k = spec.per_process
        if k == 1:
            for index, cid in enumerate(self.ids):
                self.supervisor.add(cid, self._agent_cmd(index, cid), self.workdir / f"{cid}.log")
        for number, first in enumerate(range(0, len(self.ids) if k > 1 else 0, k), 1):
            name, members = f"host{number}", self.ids[first:first + k]
            self.process_of.update(dict.fromkeys(members, name))
            self.supervisor.add(name, self._host_cmd(name, first, members), self.workdir / f"{name}.log")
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
        elif spec.hosts is not None:
            others = spec.hosts.connect_for(cid, self._listening())
        missions = spec.missions.get(cid, ()) if spec.missions is not None else None
        listen = [self.endpoints[index]]
        if spec.mode == "client":  # a client listens nowhere and reaches the others through its router (the file)
            listen, others = [], []
        return agent_command(spec.layout, cid, self.ids, self.starts[cid], factory=self.factory,
                             listen=listen, connect=others, db=self.db(cid),
                             record=self.recording(cid), t0=self.t0, missions=missions,
                             seed=spec.seed if spec.missions is None else None, stop_on_eof=True,
                             stats_every=spec.stats_every, realtime=spec.realtime, wait_go=True,
                             plant=spec.plant, plant_seed=spec.plant_seed, test_faults=spec.test_faults,
                             gossip=spec.gossip, zenoh_args=[*self._zenoh_args(), *self._tls_args(cid)],
                             cache=self.cache, protocol=self.protocol.argv(self.ids), park=spec.park)

    def _host_cmd(self, name: str, first: int, members: Sequence[str]) -> list[str]:
        """The command line of agent host ``name`` (couriers ``members``, the first at index ``first``): its spec
        file, with each courier's settings as `_agent_cmd` would pass them to a lone agent."""
        from minifab.agents.runtime.host import settings_json, write_spec
        from minifab.protocol.zenoh_config import SessionSettings, file_mode

        spec = self.spec
        couriers = []
        for index, cid in enumerate(members, first):
            argv = self._agent_cmd(index, cid)
            listen = [argv[i + 1] for i, a in enumerate(argv) if a == "--listen"]
            connect = [argv[i + 1] for i, a in enumerate(argv) if a == "--connect"]
            mode = spec.mode or file_mode(spec.zenoh_config) or "peer"
            missions = spec.missions.get(cid, ()) if spec.missions is not None else None
            settings = AgentSettings(
                layout=spec.layout, courier=cid, roster=tuple(self.ids), start=self.starts[cid], db=self.db(cid),
                record=self.recording(cid), factory=self.factory, t0=self.t0, stop_on_eof=True, wait_go=True,
                session=SessionSettings(listen=tuple(listen), connect=tuple(connect), mode=mode,
                                        gossip_scouting=spec.gossip, config_file=spec.zenoh_config),
                missions=tuple(missions) if missions is not None else None,
                seed=spec.seed if spec.missions is None else None, stats_every=spec.stats_every,
                realtime=spec.realtime, plant=spec.plant, plant_seed=spec.plant_seed, test_faults=spec.test_faults,
                cache=self.cache, protocol=self.protocol, park=spec.park)
            couriers.append(settings_json(settings, tls_folder=self.identities.get(cid)))
        path = write_spec(self.workdir / f"{name}.json", couriers, realtime=spec.realtime)
        return [sys.executable, "-m", "minifab.agents", "host", str(path)]

    def proc(self, name: str) -> Child:
        """The process of ``name``: a courier's (itself or its host), the monitor, or a host by its name."""
        return self.procs[self.process_of.get(name, name)]

    def hosted(self, name: str) -> bool:
        """Whether courier ``name`` shares its process (an agent host) with others."""
        return self.process_of.get(name, name) != name

    def _issue_identities(self) -> dict[str, Path]:
        """With ``spec.tls``: every process's identity folder (issued now if missing), endpoints made ``tls/``."""
        spec = self.spec
        if spec.tls is None:
            return {}
        from minifab.agents.pki.authority import ensure_identities

        self.endpoints = ["tls/" + e.split("/", 1)[1] for e in self.endpoints]
        names = [*self.ids, *([MONITOR] if spec.monitor else [])]
        hosts = {n: [spec.host] if spec.hosts is None else [spec.hosts.host_of(n).address] for n in names}
        return ensure_identities(spec.tls, {n: "courier" if n in self.ids else "viewer" for n in names}, hosts)

    def _tls_args(self, name: str) -> list[str]:
        """``--tls`` of process ``name`` (its identity folder), none without TLS."""
        folder = self.identities.get(name)
        return [] if folder is None else ["--tls", str(folder)]

    def _zenoh_args(self) -> list[str]:
        from minifab.agents.options import zenoh_argv

        return zenoh_argv(self.spec.zenoh_config, self.spec.mode)

    def _monitor_cmd(self) -> list[str]:
        cmd = [sys.executable, "-m", "minifab.agents", "monitor", "--factory", self.factory, "--layout",
               str(self.spec.layout), "--json", str(self.monitor_json), "--progress", repr(self.spec.monitor_progress)]
        if self.spec.mode != "client":
            cmd += ["--listen", self.endpoints[-1]]
            connect = self.endpoints[: len(self.ids)]
            if self.spec.hosts is not None:
                connect = self.spec.hosts.connect_for(MONITOR, self._listening())
            for endpoint in connect:
                cmd += ["--connect", endpoint]
        return cmd + self._zenoh_args() + self._tls_args(MONITOR)

    def _listening(self) -> dict[str, str]:
        """Every process's listen endpoint by name (the monitor's only if there is one)."""
        names = [*self.ids, *([MONITOR] if self.spec.monitor else [])]
        return dict(zip(names, self.endpoints, strict=False))

    def commands(self) -> dict[str, list[str]]:
        """Every process's command line, by name."""
        return {name: list(p.cmd) for name, p in self.procs.items()}

    # --- processes ----------------------------------------------------------------------------------------
    def spawn(self, name: str) -> None:
        """Start a new life of one process (RuntimeError if it still runs)."""
        self.proc(name).spawn()

    def _say(self, line: str) -> None:
        if self.progress is not None:
            self.progress(line)

    def certify(self) -> None:
        """Validate and certify the layout for the agents' plant once, into the cache the agents read, before any
        agent starts (each then loads the certificates instead of computing them). Nothing without a cache."""
        spec = self.spec
        cache = self.cache.open()
        if cache is None:
            self.startup.update(cache=str(CacheState.OFF), certify_s=None)
            self._say(f"layout {self.layout.name!r}: no certification cache (--no-cache): every agent certifies it")
            return
        began = time.monotonic()
        self._say(f"certifying layout {self.layout.name!r} for the {spec.plant} plant ...")
        if spec.plant == "ideal":
            result = load_layout_cached(spec.layout, cache=cache)
        else:
            result = plant_layout_cached(spec.layout, cache=cache)
        took = time.monotonic() - began
        self.startup.update(cache=str(result.state), certify_s=round(took, 3))
        stored = "cached" if result.state == CacheState.WARM else f"{result.state} cache, stored in {cache.directory}"
        self._say(f"certified layout {self.layout.name!r} in {took:.2f} s ({stored})")

    def start(self) -> Fleet:
        """Certify the layout (`certify`), then spawn every process (if one cannot be spawned, stop those that were
        and re-raise)."""
        try:
            self.certify()
            self._say(f"starting {len(self.ids)} agents" + (" and a monitor" if self.spec.monitor else ""))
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
        self.proc(name).try_send(line)

    def go(self, timeout: float = 180.0) -> None:
        """The start gate: once every courier holds its start area, let them all move."""
        def placed() -> bool:
            for cid in self.ids:
                if not self.seen(cid, "placed") and self.seen(cid, EXITED, self.proc(cid).lives):
                    raise ChildExited(f"{cid} exited before it held its start area (run folder {self.workdir}); "
                                      f"stderr: {self.proc(cid).log_tail()}")
            return all(self.seen(c, "placed") for c in self.ids)

        self.wait_for(placed, timeout, "every courier to hold its start area")
        for name in dict.fromkeys(self.process_of[c] for c in self.ids):
            self.send(name, "go")
        self.wait_started(timeout)
        self.startup["all_running_s"] = round(time.monotonic() - self.launched, 3)
        ready = [e["ready_s"] for c in self.ids for e in self.seen(c, "ready") if "ready_s" in e]
        if ready:
            self.startup["agent_ready_s"] = [min(ready), max(ready)]
        self._say(f"all {len(self.ids)} agents running after {self.startup['all_running_s']:.1f} s")

    def restart(self, name: str) -> None:
        """Start a (killed or stopped) agent again with the same command line: it recovers its persisted state."""
        self.spawn(name)
        self.send(name, "go")  # only used if it died before it ever started

    def kill(self, name: str) -> None:
        """SIGKILL one process (crash test): no clean shutdown at all (a hosted courier's: its whole host)."""
        self.proc(name).kill()

    def seen(self, name: str, event: str, life: int | None = None) -> list[dict]:
        """The ``event`` lines of one process (of one life, if given); of a hosted courier, its own lines (and its
        host's ``exited``; a ``courier_exit`` of it counts as its ``exited``)."""
        if not self.hosted(name):
            return self.proc(name).select(lambda e: e["event"] == event and (life is None or e["life"] == life))
        events = (event, "courier_exit") if event == EXITED else (event,)
        return self.proc(name).select(lambda e: e["event"] in events and (life is None or e["life"] == life)
                                      and e.get("courier", name) == name)

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str = "condition") -> None:
        """Block until ``predicate()`` holds, re-checked on every event line of any process; TimeoutError,
        InterruptedError once `cancel` is set."""
        self.supervisor.wait_until(predicate, timeout, what, describe=lambda: (
            f"timed out after {timeout:g} s waiting for {what} (run folder {self.workdir}); {self.status()}"))

    def status(self) -> str:
        """One line per process: alive or not, its life and its last few events, and for a courier where its own
        recording last put it (for a timeout's message)."""
        lines = []
        for name, proc in self.procs.items():
            last = [e.get("event") for e in proc.events[-4:]]
            where = self._whereabouts(name) if name in self.ids else ""
            lines.append(f"{name}: {'running' if proc.alive() else 'not running'}, life {proc.lives}, last events "
                         f"{last}{where}")
        return "processes: " + "; ".join(lines)

    def _whereabouts(self, name: str, tail_bytes: int = 64 * 1024) -> str:
        """From the end of the courier's own recording: its last state (t, area, held) and its last protocol
        records (request, grant, withdraw, deadlock), or "" when there is none yet."""
        path = self.workdir / f"{name}.jsonl"
        try:
            with path.open("rb") as file:
                file.seek(max(0, path.stat().st_size - tail_bytes))
                lines = file.read().decode("utf-8", "replace").splitlines()[1:]
        except OSError:
            return ""
        state, protocol = None, []
        for line in lines:
            try:
                record = json.loads(line)
            except ValueError:
                continue
            kind = record.get("type")
            if kind == "state":
                state = record
            elif kind in ("request", "grant", "release", "withdraw", "deadlock"):
                protocol.append(f"{record.get('t', 0):.1f} {kind} {record.get('area', record.get('event', ''))}")
        found = []
        if state is not None:
            found.append(f"at t={state.get('t', 0):.2f} in {state.get('area')} holding {state.get('held')}")
        if protocol:
            found.append(f"last {', '.join(protocol[-4:])}")
        return f" ({'; '.join(found)})" if found else ""

    def wait_started(self, timeout: float = 120.0, names: Sequence[str] | None = None) -> None:
        """Every agent of ``names`` (default: all) reported ``started`` in its current life."""
        names = list(names or self.ids)
        self.wait_for(lambda: all(self.seen(n, "started", self.proc(n).lives) for n in names), timeout,
                      f"agents {', '.join(names)} to start")

    def missions_done(self, name: str) -> int:
        """The missions one agent reported done (over its lives)."""
        done = [e.get("done", 0) for e in self.seen(name, "mission")]
        return max(done, default=0)

    def alive(self, name: str) -> bool:
        """Whether the process runs now (a hosted courier: its host, and it has not ended alone)."""
        return self.proc(name).alive() and not (self.hosted(name) and
                                                self.seen(name, "courier_exit", self.proc(name).lives))

    def stop(self, names: Sequence[str] | None = None, grace: float = STOP_GRACE) -> dict[str, int | None]:
        """SIGTERM (agents first, the monitor last), wait, SIGKILL stragglers; return exit codes (by process)."""
        order = list(names) if names is not None else [*self.ids, *(["monitor"] if "monitor" in self.procs else [])]
        order = list(dict.fromkeys(self.process_of.get(n, n) for n in order))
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
        fraction = overruns / periods if periods else None
        out["total"] = {"overruns": overruns, "periods": periods,
                        "overrun_fraction": round(fraction, 6) if fraction is not None else None,
                        "real_time": fraction is not None and fraction < REALTIME_LIMIT}
        return out

    def merge(self, out: str | Path) -> int:
        """Merge the agents' own recordings into ``out``; the number of records."""
        from minifab.agents.recording import write_merged

        files = [self.recording(c) for c in self.ids if self.recording(c).exists()]
        return write_merged(files, out)

    def merged_audit(self, out: str | Path | None = None) -> dict[str, Any]:
        """`merge` the agents' recordings (into ``out``, default ``run.jsonl`` in the run folder) and `audit` them:
        the authoritative check of a run, after `stop`."""
        merged = Path(out) if out is not None else self.workdir / "run.jsonl"
        self.merge(merged)
        return self.audit(merged)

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


def realtime_line(summary: dict[str, Any]) -> str:
    """The run's timing verdict in one plain line (separate from the safety verdict): the control loops' overrun
    fraction and whether the run was real time (under `REALTIME_LIMIT` of the periods missed)."""
    total = summary["control_loop"]["total"]
    if not total["periods"]:
        return "timing: no control-loop counters (no agent life ended cleanly): real time unknown"
    fraction = total["overrun_fraction"]
    what = f"{total['overruns']} of {total['periods']} control periods missed ({100 * fraction:.2f} %)"
    if total["real_time"]:
        return f"timing: real time: {what}, under the {100 * REALTIME_LIMIT:g} % limit"
    return (f"timing: NOT REAL TIME: {what}, over the {100 * REALTIME_LIMIT:g} % limit; the machine could not keep "
            "the 1 kHz loops (the safety verdict still holds for the run as it happened; the drives held or braked "
            "over the missed periods)")


def startup_line(startup: dict[str, Any]) -> str:
    """The start-up figures of a run (`Fleet.startup`) in one line."""
    parts = [f"certification cache {startup.get('cache', 'n/a')}"]
    if startup.get("certify_s") is not None:
        parts.append(f"layout certified in {startup['certify_s']:.2f} s")
    if "agent_ready_s" in startup:
        low, high = startup["agent_ready_s"]
        parts.append(f"agents ready {low:.2f}–{high:.2f} s after their start")
    if "all_running_s" in startup:
        parts.append(f"all agents running after {startup['all_running_s']:.2f} s")
    if "first_mission_s" in startup:
        parts.append(f"first mission done after {startup['first_mission_s']:.2f} s")
    return "start-up: " + ", ".join(parts)


def ordered_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The issue's keys first, then the rest."""
    return {**{k: summary[k] for k in CONTRACT_KEYS if k in summary},
            **{k: v for k, v in summary.items() if k not in CONTRACT_KEYS}}


def print_host_commands(spec: FleetSpec, out: Callable[[str], None] = print) -> int:
    """A fleet on several hosts (``spec.hosts``): each host's router and process command lines
    (`hosts.host_lines`), for the operator to run there; nothing is started. Exit status 0."""
    from minifab.agents.runtime.hosts import host_lines

    if spec.hosts is None:
        raise InputError("--print-commands of several hosts needs --hosts FILE")
    router_tls: dict[str, Path] = {}
    if spec.tls is not None:  # router identities first: every process reads the identity table once, at start
        from minifab.agents.pki.authority import ensure_identities
        from minifab.agents.runtime.hosts import router_identities

        names, addresses = router_identities(spec.hosts)
        folders = ensure_identities(spec.tls, dict.fromkeys(names.values(), "router"), addresses)
        router_tls = {host: folders[name] for host, name in names.items()}
    fleet = Fleet(spec)
    try:
        for line in host_lines(spec.hosts, fleet.commands(), fleet.factory, router_tls=router_tls):
            out(line)
    finally:
        fleet.supervisor.close()
    return 0


def run_fleet(spec: FleetSpec, duration: float, *, record: str | Path | None = None,
              progress: Callable[[str], None] | None = None, stop: threading.Event | None = None,
              start_timeout: float = 180.0) -> dict[str, Any]:
    """Launch, wait until every agent runs, run ``duration`` s (or until ``stop``), stop, merge, audit."""
    def on_line(name: str, line: str) -> None:
        if progress is not None and name == "monitor" and line.startswith("monitor "):
            progress(line)

    fleet = Fleet(spec, on_line=on_line, progress=progress)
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
            progress(f"{duration:g} s of missions")
        next_line = began + 5.0
        while not stop.is_set():
            left = began + duration - time.monotonic()
            if left <= 0:
                break
            stop.wait(min(left, max(0.0, next_line - time.monotonic()), 0.5))  # a period, not synchronisation
            if "first_mission_s" not in fleet.startup and any(fleet.missions_done(c) for c in fleet.ids):
                fleet.startup["first_mission_s"] = round(time.monotonic() - fleet.launched, 3)
                if progress is not None:
                    progress(f"first mission done after {fleet.startup['first_mission_s']:.1f} s")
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
    summary["startup"] = dict(fleet.startup)
    return ordered_summary(summary)

