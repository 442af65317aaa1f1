"""A protocol-only agent: one reservation node in its own process, scripted through stdin (`minifab protocol-agent`)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.options import zenoh_options
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.keys import check_name
from minifab.protocol.operator_auth import authority_of
from minifab.protocol.outputs import Deadlock, Granted, Refused, Released
from minifab.protocol.runner import AcquireTimedOut, ForceReleased, NodeRunner, PeerChange, StoreFailed, to_jsonable
from minifab.protocol.transport import ZenohTransport
from minifab.protocol.zenoh_config import SessionSettings, parse_endpoints

log = logging.getLogger("minifab.agents.protocol_agent")


def load_conflicts(path: Path | None, pairs: list[str], extra_areas: list[str] = ()) -> ConflictRelation:
    """The conflict relation from ``--conflicts FILE``, ``--conflict A:B`` and ``--areas`` options."""
    all_pairs: list[tuple[str, str]] = []
    areas: list[str] = list(extra_areas)
    if path is not None:
        try:
            data = json.loads(path.read_text())
        except OSError as error:
            raise InputError(f"{path}: cannot read the conflicts file: {error.strerror}") from None
        except ValueError as error:
            raise InputError(f"{path}: not JSON: {error}") from None
        if isinstance(data, dict) and set(data) <= {"areas", "pairs"} and "pairs" in data:
            areas = list(data.get("areas", []))
            for i, pair in enumerate(data["pairs"]):
                if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(a, str) for a in pair)):
                    raise InputError(f"{path}: pairs[{i}]: a pair is a list of two area ids")
                all_pairs.append((pair[0], pair[1]))
        elif isinstance(data, dict):
            for area, others in data.items():
                if not isinstance(others, list):
                    raise InputError(f"{path}: key {area!r}: the conflicting areas must be a list of ids")
                areas.append(area)
                all_pairs.extend((area, other) for other in others)
        else:
            raise InputError(f"{path}: expected an object (pairs or adjacency)")
    for spec in pairs:
        a, sep, b = spec.partition(":")
        if not sep or not a or not b:
            raise InputError(f"--conflict {spec!r}: expected A:B (two area ids)")
        all_pairs.append((a, b))
    return ConflictRelation(areas=areas, pairs=all_pairs)


def parse_voters(spec: str | None, roster: list[str]) -> tuple[str, ...] | None:
    """``--voters a,b,c``: the committee, checked against the roster (``None``: every roster node votes)."""
    if spec is None:
        return None
    voters = [check_name(v.strip(), "--voters entry") for v in spec.split(",") if v.strip()]
    if not voters:
        raise InputError(f"--voters {spec!r}: name at least one voter")
    if len(set(voters)) != len(voters):
        raise InputError(f"--voters {spec!r}: a voter appears twice")
    strangers = sorted(set(voters) - set(roster))
    if strangers:
        raise InputError(f"--voters {spec!r}: {', '.join(strangers)} not in --roster")
    return tuple(voters)


def build_node(
    node_id: str,
    roster: list[str],
    conflicts: ConflictRelation,
    db: Path,
    retransmit_ms: float | None = None,
    voters: tuple[str, ...] | None = None,
    durability: str = "full",
    lazy_held: bool = False,
    thrifty: bool = False,
    force_authority: Any = None,
) -> Any:
    """The core's `ReservationNode` over a durable `SqliteStore`; ``force_authority``: the check of operators'
    force-release authorizations (`minifab.protocol.operator_auth.authority_of`; None: believe any)."""
    from minifab.protocol.config import NodeConfig
    from minifab.protocol.node import ReservationNode
    from minifab.protocol.store import SqliteStore

    config = NodeConfig(voters=voters, lazy_held=lazy_held, thrifty=thrifty)
    if retransmit_ms is not None:
        config = NodeConfig(retransmit_after=retransmit_ms / 1000, voters=voters, lazy_held=lazy_held, thrifty=thrifty)

    try:
        db.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"--db {db}: cannot create its folder: {error.strerror}") from None
    return ReservationNode(node_id, roster, conflicts, SqliteStore(db, durability), config,
                           force_authority=force_authority)


def emit(event: str, **fields: Any) -> None:
    record = {"event": event, "t": time.monotonic(), **to_jsonable(fields)}
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()


class CountingTransport(ZenohTransport):
    """Counts messages per type tag (a broadcast counts once per other roster peer)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.by_type: Counter[str] = Counter()
        self.put_seconds: list[float] = []

    def send(self, to: str | None, data: bytes) -> None:
        start = time.perf_counter()
        super().send(to, data)
        self.put_seconds.append(time.perf_counter() - start)
        self.by_type[message_tag(data)] += max(1, len(self.roster) - 1) if to is None else 1


def _summary(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    ordered = sorted(values)
    return {
        "n": len(ordered),
        "p50": ordered[len(ordered) // 2],
        "p99": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
        "max": ordered[-1],
        "total": sum(ordered),
    }


def message_tag(data: bytes) -> str:
    """The type tag of a wire message (``"t":"<tag>"``, near the start), without parsing the whole JSON."""
    start = data.find(b'"t":"', 0, 64)
    end = data.find(b'"', start + 5) if start >= 0 else -1
    return data[start + 5 : end].decode(errors="replace") if end > start >= 0 else "?"


class Agent:
    def __init__(self, runner: NodeRunner, roster: list[str], acquire_timeout: float) -> None:
        self.runner = runner
        self.roster = roster
        self.acquire_timeout = acquire_timeout
        self.tags: dict[str, Any] = {}
        self.known: set[Any] = set()  # request ids whose answer a task reports
        self.tasks: set[asyncio.Task[Any]] = set()
        self.done = asyncio.Event()
        self.mesh_complete = False
        self.failed = ""  # the store failed (`StoreFailed`): the process stops, exit status 1

    def on_output(self, event: Any) -> None:
        """Print one JSON line for a node output or runner event (answers of reported requests are printed by
        `report`)."""
        match event:
            case PeerChange():
                emit("peer", peer=event.peer, alive=event.alive)
                complete = set(self.runner.alive_peers) >= set(self.roster) - {self.runner.node_id}
                if complete and not self.mesh_complete:
                    emit("mesh", alive=sorted(self.runner.alive_peers))
                self.mesh_complete = complete
            case ForceReleased():
                emit("force_released", courier=event.courier)
            case StoreFailed():
                emit("store_failed", error=event.message)
                self.failed = event.message
                self.done.set()
            case Released():
                emit("released", areas=sorted(event.areas))
            case Deadlock():
                emit("deadlock", cycle=event.cycle, yielder=event.yielder, request_id=event.request_id)
            case Granted() | Refused():
                if event.request_id not in self.known:  # e.g. refused at restart: pending before a crash
                    emit(
                        type(event).__name__.lower(),
                        tag=None,
                        request_id=event.request_id,
                        areas=sorted(event.areas),
                        reason=getattr(event, "reason", None),
                    )
            case _:
                emit(type(event).__name__.lower(), detail=to_jsonable(getattr(event, "__dict__", str(event))))

    def spawn(self, coro: Any) -> None:
        task = asyncio.ensure_future(coro)
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)

    async def acquire(self, tag: str, areas: list[str]) -> None:
        start = time.monotonic()
        rid = self.runner.submit(areas)
        self.tags[tag] = rid
        self.known.add(rid)
        emit("requested", tag=tag, request_id=rid, areas=sorted(areas))
        result = await self.runner.wait_for(rid, areas, self.acquire_timeout)
        self.report(tag, result, start)

    def report(self, tag: str, result: Any, start: float) -> None:
        latency_ms = (time.monotonic() - start) * 1000
        if isinstance(result, Granted):
            emit("granted", tag=tag, request_id=result.request_id, areas=sorted(result.areas), latency_ms=latency_ms)
        elif isinstance(result, AcquireTimedOut):
            emit("timeout", tag=tag, request_id=result.request_id, areas=sorted(result.areas))
        else:
            emit(
                "refused",
                tag=tag,
                request_id=getattr(result, "request_id", None),
                reason=str(getattr(result, "reason", result)),
            )

    async def loop(self, tag: str, area: str, count: int, hold_ms: float = 0.0, gap_ms: float = 0.0) -> None:
        """Benchmark loop: COUNT × (acquire, hold ``hold_ms``, release, pause ``gap_ms``); latencies measured in this
        process. The pause models a courier's travel between two requests (benchmark pacing, not synchronisation):
        without it every request lands on voters still committing the previous release.

        ``intervals`` lists ``[granted_t, releasing_t]`` of each hold, for exclusion checks."""
        latencies: list[float] = []
        intervals: list[tuple[float, float]] = []
        failures = 0
        begin = time.monotonic()
        for _ in range(count):
            start = time.monotonic()
            rid = self.runner.submit([area])
            self.known.add(rid)
            result = await self.runner.wait_for(rid, [area], self.acquire_timeout)
            self.known.discard(rid)
            if isinstance(result, Granted):
                granted_at = time.monotonic()
                latencies.append((granted_at - start) * 1000)
                if hold_ms > 0:
                    await asyncio.sleep(hold_ms / 1000)  # simulated occupation of the area, not synchronisation
                intervals.append((granted_at, time.monotonic()))
                self.runner.release([area])
                if gap_ms > 0:
                    await asyncio.sleep(gap_ms / 1000)
            else:
                failures += 1
        emit(
            "loop_done",
            tag=tag,
            area=area,
            latencies_ms=latencies,
            intervals=intervals,
            failures=failures,
            duration_s=time.monotonic() - begin,
        )

    def stats(self) -> None:
        transport = self.runner.transport
        emit(
            "stats",
            sent=transport.stats.sent,
            received=transport.stats.received,
            by_type=dict(getattr(transport, "by_type", {})),
            put_ms=_summary([1000 * x for x in getattr(transport, "put_seconds", [])]),
            grants=self.runner.stats.grants,
            refusals=self.runner.stats.refusals,
            node_errors=self.runner.stats.node_errors,
        )

    def command(self, line: str) -> None:
        words = line.split()
        if not words:
            return
        verb, args = words[0], words[1:]
        try:
            if verb == "acquire" and len(args) >= 2:
                self.spawn(self.acquire(args[0], args[1:]))
            elif verb == "release" and args:
                emit("releasing", areas=sorted(args))
                self.runner.release(args)
            elif verb == "withdraw" and len(args) == 1 and args[0] in self.tags:
                self.runner.withdraw(self.tags[args[0]])
                emit("withdrawn", tag=args[0])
            elif verb == "loop" and len(args) in (3, 4, 5) and args[2].isdigit():
                hold, gap = (float(a) for a in [*args[3:], "0", "0"][:2])
                self.spawn(self.loop(args[0], args[1], int(args[2]), hold, gap))
            elif verb == "snapshot":
                emit("snapshot", snapshot=self.runner.snapshot())
            elif verb == "stats":
                self.stats()
            elif verb == "quit":
                self.done.set()
            else:
                emit("error", line=line, reason="unknown command or wrong arguments")
        except Exception as error:  # a bad command never kills the node
            log.exception("command %r failed", line)
            emit("error", line=line, reason=str(error))


async def read_stdin(agent: Agent) -> None:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while True:
        raw = await reader.readline()
        if not raw:
            break
        agent.command(raw.decode(errors="replace").strip())
    agent.done.set()


async def serve(args: argparse.Namespace) -> int:
    node_id = check_name(args.node_id, "--id")
    roster = [check_name(n.strip(), "--roster entry") for n in args.roster.split(",") if n.strip()]
    if node_id not in roster:
        raise InputError(f"--roster {args.roster!r}: must include this node's --id {node_id!r}")
    conflicts = load_conflicts(args.conflicts, args.conflict, [a for a in args.areas.split(",") if a])
    settings = SessionSettings(
        listen=parse_endpoints(args.listen, "--listen"),
        connect=parse_endpoints(args.connect, "--connect"),
        multicast_scouting=args.multicast,
        **zenoh_options(args),
    )
    voters = parse_voters(args.voters, roster)
    node = build_node(
        node_id, roster, conflicts, args.db, args.retransmit_ms, voters, args.durability, args.lazy_held, args.thrifty,
        force_authority=authority_of(settings.tls),
    )
    transport = CountingTransport(args.factory, node_id, roster, settings)
    runner = NodeRunner(node, transport)
    agent = Agent(runner, roster, args.acquire_timeout)
    runner.on_output = agent.on_output
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, agent.done.set)
    await runner.start()
    emit("ready", node=node_id, held=to_jsonable(getattr(node, "held", [])), voters=list(node.voters),
         recovering=to_jsonable(getattr(node, "recovering", {})))
    stdin_task = asyncio.ensure_future(read_stdin(agent))
    try:
        await agent.done.wait()
    finally:
        stdin_task.cancel()
        for task in list(agent.tasks):
            task.cancel()
        await runner.stop()
        with contextlib.suppress(Exception):
            node.store.close()
        emit("bye", node=node_id)
    return 1 if agent.failed else 0
