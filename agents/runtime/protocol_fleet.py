"""A fleet of protocol-only agents (`minifab protocol-agent` processes) on loopback, for `minifab bench protocol`
and the integration tests.

Every agent is its own process with its own Zenoh peer session (full mesh on 127.0.0.1 unless ``groups`` cut it,
multicast scouting off) and SQLite store, driven through stdin lines and observed through its stdout JSON lines
(the protocol agent's commands and events: `minifab.agents.commands.protocol_agent`). The processes are the
children of one `supervisor.Supervisor`: an `AgentProcess` is one child with the waits the tests need (a line
after a mark, a command's answer, a snapshot condition), `Fleet` the group (mesh, waits over every agent, stop).
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from minifab.agents.runtime.supervisor import Child, Event, Supervisor
from minifab.protocol.zenoh_config import free_ports, loopback_endpoint

__all__ = ["STOP_GRACE", "AgentProcess", "Event", "Fleet", "count_overlaps", "protocol_agent_command"]

#: Seconds the agents get, together, to quit before they are killed.
STOP_GRACE = 15.0
#: The key of an event's process life (1 for the first start, 2 after a restart, ...).
LIFE_KEY = "incarnation_of_process"


def protocol_agent_command(factory: str, node_id: str, roster: Sequence[str], listen_port: int,
                           connect_ports: Sequence[int], db: Path, areas: Sequence[str],
                           extra: Sequence[str] = (), tls: Path | None = None) -> list[str]:
    """The command line of one protocol agent (the module itself: faster than the CLI's command discovery);
    ``tls``: its identity folder (then its endpoints are ``tls/127.0.0.1:P``)."""
    def endpoint(port: int) -> str:
        return loopback_endpoint(port) if tls is None else f"tls/127.0.0.1:{port}"

    return [
        sys.executable, "-m", "minifab.agents.commands.protocol_agent",
        "--factory", factory, "--id", node_id, "--roster", ",".join(roster),
        "--areas", ",".join(areas), "--listen", endpoint(listen_port),
        *[arg for port in connect_ports for arg in ("--connect", endpoint(port))],
        "--db", str(db), *(("--tls", str(tls)) if tls is not None else ()), *extra,
    ]  # fmt: skip


def _quit(child: Child) -> None:
    child.send("quit")


class AgentProcess:
    """One protocol agent: a supervised child (stderr in ``LOG_DIR/ID.LIFE.stderr``) and waits on its lines."""

    def __init__(self, child: Child) -> None:
        self.child = child
        self.node_id = child.name

    @property
    def events(self) -> list[Event]:
        """Every event so far, of every life (the exits as ``exited``)."""
        return self.child.events

    @property
    def argv(self) -> list[str]:
        return self.child.cmd

    @property
    def starts(self) -> int:
        """How many times it was started."""
        return self.child.lives

    @property
    def proc(self) -> subprocess.Popen[bytes] | None:
        """The current life's `subprocess.Popen` (None before the first start)."""
        return self.child.popen

    def start(self) -> AgentProcess:
        """Start (or restart, with the same command line and store) the process."""
        self.child.spawn()
        return self

    def send(self, line: str) -> None:
        self.child.send(line)

    def mark(self) -> int:
        """An index into `events`: pass it to `wait` to see only later events."""
        return self.child.mark()

    def wait(self, predicate: Callable[[Event], bool] | str, timeout: float = 10.0, since: int = 0) -> Event:
        """The first event at index ≥ ``since`` matching ``predicate`` (or with that ``event`` name); RuntimeError
        if the process exits first, TimeoutError."""
        if isinstance(predicate, str):
            name = predicate
            predicate = lambda e: e.get("event") == name  # noqa: E731
        return self.child.wait_event(predicate, timeout, since)

    def stderr_tail(self, chars: int = 2000) -> str:
        return self.child.log_tail(chars)

    def seen(self, predicate: Callable[[Event], bool], since: int = 0) -> bool:
        """Whether some event at index ≥ ``since`` matches, now (no waiting)."""
        return bool(self.child.select(predicate, since))

    def poll_snapshot(self, predicate: Callable[[dict], bool], timeout: float = 10.0) -> dict:
        """Ask for snapshots until one satisfies ``predicate`` (condition polling, bounded by ``timeout``)."""
        cond = self.child.supervisor.cond
        deadline = time.monotonic() + timeout
        while True:
            snapshot = self.request("snapshot", "snapshot", max(0.1, deadline - time.monotonic()))["snapshot"]
            if predicate(snapshot):
                return snapshot
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.node_id}: no matching snapshot within {timeout} s; last: {snapshot}")
            with cond:  # wait for any new output of any agent (or 20 ms) before asking again
                cond.wait(0.02)

    def request(self, line: str, answer: str, timeout: float = 10.0) -> Event:
        """Send a command and wait for its answer event."""
        since = self.mark()
        self.send(line)
        return self.wait(answer, timeout, since)

    def kill(self) -> None:
        """SIGKILL: no clean close, its liveliness token vanishes when the links drop."""
        self.child.kill()

    def stop(self, timeout: float = 10.0) -> None:
        """``quit``, then SIGKILL if it has not exited within ``timeout`` s."""
        self.child.supervisor.stop([self.node_id], timeout, ask=_quit)


class Fleet:
    """N agents of one factory in a full mesh on loopback (``groups`` restricts who connects to whom); a context
    manager: started on entry, stopped (``quit``, a grace period, SIGKILL) and cleaned up on exit."""

    def __init__(
        self,
        size: int,
        *,
        areas: Sequence[str] = ("A",),
        factory: str = "bench",
        groups: Sequence[Sequence[int]] | None = None,
        workdir: Path | None = None,
        extra: Sequence[str] = (),
        tls: Path | None = None,
    ) -> None:
        """``tls``: a factory PKI folder (`minifab pki init`): every agent runs with mutual TLS and its own identity
        folder ``tls/<name>`` (issued now if missing)."""
        self.names = [f"n{i:02d}" for i in range(size)]
        self.tls = tls
        identities: dict[str, Path | None] = dict.fromkeys(self.names)
        if tls is not None:
            from minifab.agents.pki.authority import ensure_identity

            identities = {name: ensure_identity(tls, name, "courier") for name in self.names}
        self.supervisor = Supervisor(workdir=workdir, temp_prefix="minifab-fleet-", life_key=LIFE_KEY,
                                     keep_garbage=True)
        self.dir = self.supervisor.workdir
        self.cond = self.supervisor.cond
        self.factory = factory
        self.ports = ports = free_ports(size)
        group_of = {i: set(range(size)) for i in range(size)}
        for group in groups or ():
            for i in group:
                group_of[i] = set(group)
        self.agents = [
            AgentProcess(self.supervisor.add(
                name,
                protocol_agent_command(factory, name, self.names, ports[i],
                                       [ports[j] for j in sorted(group_of[i]) if j != i],
                                       self.dir / f"{name}.sqlite", areas, extra, identities[name]),
                self.dir / f"{name}.stderr", log_per_life=True))
            for i, name in enumerate(self.names)
        ]  # fmt: skip
        self.group_of = group_of

    def marks(self) -> dict[str, int]:
        """Every agent's `AgentProcess.mark`, by id."""
        return {agent.node_id: agent.mark() for agent in self.agents}

    def wait_any(
        self, predicate: Callable[[AgentProcess, Event], bool], timeout: float, since: dict[str, int]
    ) -> tuple[AgentProcess, Event]:
        """The first (agent, event) after ``since`` marks matching ``predicate``, over all agents."""

        def scan() -> tuple[AgentProcess, Event] | None:
            for agent in self.agents:
                for event in agent.events[since.get(agent.node_id, 0) :]:
                    if predicate(agent, event):
                        return agent, event
            return None

        return self.supervisor.wait_until(
            scan, timeout, "a matching event",
            describe=lambda: f"no agent produced a matching event within {timeout} s")

    def __enter__(self) -> Fleet:
        try:
            for agent in self.agents:
                agent.start()
        except BaseException:
            self.close()
            raise
        return self

    def wait_mesh(self, timeout: float = 60.0) -> None:
        """Every agent saw the liveliness token of every agent it is connected to."""
        for i, agent in enumerate(self.agents):
            expected = {self.names[j] for j in self.group_of[i]} - {agent.node_id}
            if len(expected) == len(self.names) - 1:
                agent.wait("mesh", timeout)
            else:
                seen: set[str] = set()
                agent.wait(lambda e, seen=seen, exp=expected: _collect_peers(e, seen) >= exp, timeout)

    def close(self, grace: float = STOP_GRACE) -> None:
        """``quit`` to every agent, ``grace`` s for all of them, SIGKILL the rest; remove the temporary folder."""
        self.supervisor.stop(None, grace, ask=_quit)
        self.supervisor.close()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _collect_peers(event: Event, seen: set[str]) -> set[str]:
    if event.get("event") == "peer" and event.get("alive"):
        seen.add(event["peer"])
    return seen


def count_overlaps(intervals: Sequence[tuple[float, float]]) -> int:
    """How many holds of one area started before the previous hold ended (must be 0)."""
    ordered = sorted(intervals)
    return sum(1 for (_, end), (start, _) in itertools.pairwise(ordered) if start < end)
