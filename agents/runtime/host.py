"""An agent host (`minifab host SPEC.json`, docs/agents.md "Many couriers per process"): K couriers in one process.

Each hosted courier is a `runtime.agent.Agent`, the same code as a lone agent process: its own identity (and TLS
identity folder), Zenoh session, `ReservationNode` with its own SQLite store, key space, recording, persisted
physical state and life-cycle lines on stdout (every line names its ``courier``). What the process shares:

* one asyncio loop, on which every agent's `Agent.run` is a task;
* one control thread (`runtime.hosted_control.HostedControl`) stepping every courier's loop each period, with the
  planar plants batched (numpy) across the couriers;
* the process's signals (SIGINT/SIGTERM stop every courier) and stdin: ``go`` (every courier's start gate) or
  ``go C1``; ``stop C1`` (that courier alone); ``fault C1 ...`` (a test-only fault of that courier, with
  ``test_faults``); EOF stops every courier (``stop_on_eof``).

Isolation: a courier's failure — its store cannot be written (disk full), another process holds its id, its control
loop crashed, any error of its tasks — ends that courier's `Agent.run` (it stops where it is, holding what it holds,
exactly as a lone agent process exits) and a ``courier_exit`` line with its status (0 clean, 2 the one-line errors
of the CLI, 1 anything else); its neighbours go on. The host exits when every courier has ended, with the worst
status. A SIGKILL of the host is the crash of every courier it hosts: each store and persisted state stays as a
killed lone agent's, and a restart of the host recovers each courier as a restart of its process would.

Sessions: one Zenoh session per hosted courier (its own identity folder with ``tls``), so the factory's identities
and access rules hold unchanged: no process speaks for a courier but with that courier's own certificate.

The spec file (written by the launcher, `runtime.launcher.Fleet`): ``{"version": 1, "realtime": PRIO,
"stop_on_eof": bool, "couriers": [AGENT, ...]}``, each AGENT the `agent.AgentSettings` of one courier in JSON
(`settings_json`, `settings_from_json`), its ``protocol`` the committee the launcher resolved for the whole roster
(`runtime.committee.ProtocolChoice.as_json`; a spec without it: the defaults).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from minifab.agents import recording as rec
from minifab.agents.errors import InputError
from minifab.agents.runtime.agent import REALTIME_NICE, SWITCH_INTERVAL, Agent, AgentSettings, emit
from minifab.agents.runtime.committee import ProtocolChoice
from minifab.agents.runtime.hosted_control import BATCH_FROM, HostedControl
from minifab.control.errors import ControlError
from minifab.layouts.cache import CacheSettings
from minifab.layouts.errors import LayoutError
from minifab.protocol.errors import ProtocolError
from minifab.protocol.zenoh_config import SessionSettings

__all__ = ["SPEC_VERSION", "AgentHost", "HostSpec", "read_spec", "run_host", "settings_from_json", "settings_json",
           "write_spec"]

log = logging.getLogger("minifab.agents.runtime.host")

SPEC_VERSION = 1
#: The one-line errors (exit status 2), as the CLI's.
USER_ERRORS = (InputError, LayoutError, ControlError, ProtocolError)


@dataclass(frozen=True)
class HostSpec:
    """What one host process runs: its couriers' settings, its control thread's priority, stop on stdin EOF."""

    couriers: tuple[AgentSettings, ...]
    realtime: int = 0
    stop_on_eof: bool = True


# --- the spec file ----------------------------------------------------------------------------------------------
def settings_json(settings: AgentSettings, *, tls_folder: Path | None = None, allow_plain: bool = False) -> dict:
    """One courier's settings as JSON (``tls_folder``: its identity folder, loaded by the host)."""
    out: dict[str, Any] = {}
    for f in fields(settings):
        value = getattr(settings, f.name)
        if f.name == "session":
            value = {g.name: getattr(value, g.name) for g in fields(value) if g.name != "tls"}
            value["config_file"] = str(value["config_file"]) if value["config_file"] is not None else None
            value["listen"], value["connect"] = list(value["listen"]), list(value["connect"])
            value["tls"] = None if tls_folder is None else {"folder": str(tls_folder), "allow_plain": allow_plain}
        elif f.name == "cache":
            value = {"directory": str(value.directory) if value.directory is not None else None,
                     "enabled": value.enabled}
        elif f.name == "protocol":
            value = value.as_json()
        elif isinstance(value, Path):
            value = str(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def settings_from_json(data: dict, where: str) -> AgentSettings:
    """The `AgentSettings` of one courier of a spec file (`InputError` naming ``where`` if malformed)."""
    from minifab.protocol.tls import TlsIdentity, TlsSession

    try:
        session = dict(data["session"])
        tls = session.pop("tls", None)
        session["listen"], session["connect"] = tuple(session["listen"]), tuple(session["connect"])
        session["config_file"] = Path(session["config_file"]) if session["config_file"] else None
        courier, factory, roster = str(data["courier"]), str(data["factory"]), tuple(data["roster"])
        if tls is not None:
            identity = TlsIdentity.load(tls["folder"], allow_plain=bool(tls["allow_plain"]))
            identity.expect(courier, "courier")
            session["tls"] = TlsSession(identity, factory, roster)
        cache = data["cache"]
        protocol = ProtocolChoice.from_json(data["protocol"]) if "protocol" in data else ProtocolChoice()
        values = {**data, "session": SessionSettings(**session), "roster": roster, "protocol": protocol,
                  "cache": CacheSettings(Path(cache["directory"]) if cache["directory"] else None,
                                         bool(cache["enabled"]))}
        for name in ("layout", "db", "record"):
            values[name] = Path(values[name])
        if values.get("missions") is not None:
            values["missions"] = tuple(values["missions"])
        return AgentSettings(**values)
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(f"{where}: not an agent's settings ({error!r})") from None


def write_spec(path: Path, couriers: Sequence[dict], *, realtime: int = 0, stop_on_eof: bool = True) -> Path:
    """Write a host's spec file (``couriers``: `settings_json` of each)."""
    path.write_text(json.dumps({"version": SPEC_VERSION, "realtime": realtime, "stop_on_eof": stop_on_eof,
                                "couriers": list(couriers)}, indent=1) + "\n", encoding="utf-8")
    return path


def read_spec(path: Path) -> HostSpec:
    """A host's spec file (`InputError` naming the file and what is wrong)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise InputError(f"{path}: cannot read the host's spec: {error}") from None
    if not isinstance(data, dict) or data.get("version") != SPEC_VERSION or not isinstance(data.get("couriers"), list):
        raise InputError(f"{path}: not a host spec of version {SPEC_VERSION} with a 'couriers' list")
    couriers = tuple(settings_from_json(c, f"{path}: couriers[{i}]") for i, c in enumerate(data["couriers"]))
    if not couriers:
        raise InputError(f"{path}: 'couriers' is empty")
    ids = [c.courier for c in couriers]
    if len(set(ids)) != len(ids):
        raise InputError(f"{path}: a courier is listed twice ({', '.join(ids)})")
    if len({(c.t0, c.dt) for c in couriers}) != 1:
        raise InputError(f"{path}: every courier of one host needs the same t0 and control period")
    return HostSpec(couriers, int(data.get("realtime", 0)), bool(data.get("stop_on_eof", True)))


# --- the host ---------------------------------------------------------------------------------------------------
class AgentHost:
    """The couriers of one process (see the module doc); `run` until every one of them has ended."""

    def __init__(self, spec: HostSpec) -> None:
        self.spec = spec
        first = spec.couriers[0]
        self.clock = rec.RunClock(first.t0)
        self.control = HostedControl(self.clock.now, dt=first.dt, realtime=spec.realtime,
                                     batched=len(spec.couriers) >= BATCH_FROM)
        self.agents: dict[str, Agent] = {}
        self.status: dict[str, int] = {}

    async def run(self) -> int:
        """Run every courier; the worst exit status (0 if all ended cleanly)."""
        loop = asyncio.get_running_loop()
        for settings in self.spec.couriers:
            agent = Agent(settings, host=self)
            agent.stop_event, agent.go = asyncio.Event(), asyncio.Event()
            self.agents[agent.id] = agent
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, self.stop_all)
        self.control.start()
        stdin = asyncio.ensure_future(self._watch_stdin())
        try:
            await asyncio.gather(*(self._run_one(a) for a in self.agents.values()))
        finally:
            stdin.cancel()
            with contextlib.suppress(BaseException):
                await stdin
            self.control.stop()
            await asyncio.to_thread(self.control.join, 2.0)
            emit("host", self.clock.now(), couriers=sorted(self.agents), control=self.control.as_dict(),
                 batched=self.control.batched)
        codes = list(self.status.values())
        return 0 if all(c == 0 for c in codes) else (2 if 2 in codes else 1)

    async def _run_one(self, agent: Agent) -> None:
        """One courier's life; its failure ends it alone (a ``courier_exit`` line says how)."""
        error: str | None = None
        try:
            status = await agent.run()
        except USER_ERRORS as failure:
            status, error = 2, str(failure)
            print(f"minifab host: courier {agent.id}: error: {failure}", file=sys.stderr, flush=True)
        except Exception as failure:
            status, error = 1, repr(failure)
            log.exception("courier %s failed", agent.id)
        self.status[agent.id] = int(status or 0)
        emit("courier_exit", self.clock.now(), courier=agent.id, status=self.status[agent.id],
             **({"error": error} if error else {}))

    def stop_all(self) -> None:
        """Stop every courier (a signal, or EOF on stdin)."""
        for agent in self.agents.values():
            agent.stop_event.set()

    def line(self, text: str) -> None:
        """One stdin line (see the module doc)."""
        word, _, rest = text.strip().partition(" ")
        name, _, tail = rest.strip().partition(" ")
        if word == "go":
            for agent in ([self.agents[name]] if name in self.agents else self.agents.values() if not name else []):
                agent.go.set()
        elif word == "stop" and name in self.agents:
            self.agents[name].stop_event.set()
        elif word == "fault" and name in self.agents:
            self.agents[name]._fault(tail.strip())
        elif word:
            log.warning("stdin line %r ignored (go [C], stop C, fault C ...)", text.strip())

    async def _watch_stdin(self) -> None:
        loop = asyncio.get_running_loop()
        reader = asyncio.StreamReader()
        try:
            await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
        except (OSError, ValueError):  # no readable stdin (a terminal closed, /dev/null): nothing to watch
            return
        while line := await reader.readline():
            self.line(line.decode(errors="replace"))
        if self.spec.stop_on_eof:
            self.stop_all()


def run_host(spec: HostSpec) -> int:
    """Run one host process until all its couriers have ended; its exit status."""
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s")
    sys.setswitchinterval(SWITCH_INTERVAL)
    if spec.realtime > 0:
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, 0, REALTIME_NICE)
    return asyncio.run(AgentHost(spec).run())
