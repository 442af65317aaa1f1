"""`minifab bench protocol`: reservation latency and cost for N agents in separate processes on loopback.

Each agent is a `minifab protocol-agent` process (its own Zenoh peer session, full mesh on 127.0.0.1, multicast
scouting off, SQLite store with synchronous writes). Latencies are measured inside the requesting process
(request → ``Granted``). Phases, per N:

* uncontended: a few agents, one at a time, acquire and release their own area (no conflicts) repeatedly;
  latency p50/p99 and messages per acquisition (every message sent by every agent during the phase / grants;
  a broadcast counts once per recipient), split into the acquisition path and the release path;
* throughput: every agent at once loops on its own area; ``grants_per_s`` = all grants / wall time;
* contended: every agent at once loops on the same area; latency p50/p99 (includes waiting for the others).

Each fleet size runs with every agent a voter and, with ``--voters K`` (K < N), again with a committee of the last K
agents (the uncontended probers are then non-voters: 2K messages per acquisition); ``--durability full,process``
repeats every row with the stores at ``synchronous=FULL`` and ``NORMAL``.

`AgentProcess` and `Fleet` (process handling, waiting on output lines with timeouts) are shared with the
integration tests.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.protocol.zenoh_config import free_ports, loopback_endpoint

Event = dict[str, Any]
ACQUIRE_PATH = ("req", "grant", "queued", "inquire", "relinquish", "held", "probe")
RELEASE_PATH = ("release", "release_ack")


class AgentProcess:
    """One `minifab protocol-agent` child process; its stdout JSON lines are collected by a reader thread."""

    def __init__(
        self,
        factory: str,
        node_id: str,
        roster: Sequence[str],
        listen_port: int,
        connect_ports: Sequence[int],
        db: Path,
        areas: Sequence[str],
        log_dir: Path,
        extra: Sequence[str] = (),
        cond: threading.Condition | None = None,
    ) -> None:
        self.node_id = node_id
        self.argv = [
            sys.executable, "-m", "minifab.agents.commands.protocol_agent",
            "--factory", factory, "--id", node_id, "--roster", ",".join(roster),
            "--areas", ",".join(areas), "--listen", loopback_endpoint(listen_port),
            *[arg for port in connect_ports for arg in ("--connect", loopback_endpoint(port))],
            "--db", str(db), *extra,
        ]  # fmt: skip
        self.log_dir = log_dir
        self.events: list[Event] = []
        self.cond = cond or threading.Condition()
        self.proc: subprocess.Popen[str] | None = None
        self.starts = 0

    def start(self) -> AgentProcess:
        self.starts += 1
        stderr = open(self.log_dir / f"{self.node_id}.{self.starts}.stderr", "w")  # noqa: SIM115 - child owns it
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr, text=True, bufsize=1, env=env
        )
        stderr.close()
        threading.Thread(target=self._read, args=(self.proc,), daemon=True).start()
        return self

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            try:
                event = json.loads(line)
            except ValueError:
                event = {"event": "garbage", "line": line}
            event["incarnation_of_process"] = self.starts
            with self.cond:
                self.events.append(event)
                self.cond.notify_all()
        with self.cond:
            self.events.append({"event": "exited", "t": time.monotonic(), "incarnation_of_process": self.starts})
            self.cond.notify_all()

    def send(self, line: str) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def mark(self) -> int:
        """An index into `events`: pass it to `wait` to see only later events."""
        with self.cond:
            return len(self.events)

    def wait(self, predicate: Callable[[Event], bool] | str, timeout: float = 10.0, since: int = 0) -> Event:
        """The first event at index ≥ ``since`` matching ``predicate`` (or with that ``event`` name)."""
        if isinstance(predicate, str):
            name = predicate
            predicate = lambda e: e.get("event") == name  # noqa: E731
        deadline = time.monotonic() + timeout
        index = since
        with self.cond:
            while True:
                while index < len(self.events):
                    event = self.events[index]
                    index += 1
                    if predicate(event):
                        return event
                    if event.get("event") == "exited" and event.get("incarnation_of_process") == self.starts:
                        raise RuntimeError(f"{self.node_id} exited; stderr: {self.stderr_tail()}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(
                        f"{self.node_id}: no matching event within {timeout} s; last: {self.events[-5:]}"
                    )
                self.cond.wait(remaining)

    def stderr_tail(self, chars: int = 2000) -> str:
        path = self.log_dir / f"{self.node_id}.{self.starts}.stderr"
        with contextlib.suppress(OSError):
            return path.read_text()[-chars:]
        return ""

    def seen(self, predicate: Callable[[Event], bool], since: int = 0) -> bool:
        """Whether some event at index ≥ ``since`` matches, now (no waiting)."""
        with self.cond:
            return any(predicate(e) for e in self.events[since:])

    def poll_snapshot(self, predicate: Callable[[Event], bool], timeout: float = 10.0) -> Event:
        """Ask for snapshots until one satisfies ``predicate`` (condition polling, bounded by ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            snapshot = self.request("snapshot", "snapshot", max(0.1, deadline - time.monotonic()))["snapshot"]
            if predicate(snapshot):
                return snapshot
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.node_id}: no matching snapshot within {timeout} s; last: {snapshot}")
            with self.cond:  # wait for any new output of any agent (or 20 ms) before asking again
                self.cond.wait(0.02)

    def request(self, line: str, answer: str, timeout: float = 10.0) -> Event:
        """Send a command and wait for its answer event."""
        since = self.mark()
        self.send(line)
        return self.wait(answer, timeout, since)

    def kill(self) -> None:
        """SIGKILL: no clean close, its liveliness token vanishes when the links drop."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        with contextlib.suppress(BrokenPipeError, OSError):
            self.send("quit")
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()


class Fleet:
    """N agents of one factory in a full mesh on loopback (``groups`` restricts who connects to whom)."""

    def __init__(
        self,
        size: int,
        *,
        areas: Sequence[str] = ("A",),
        factory: str = "bench",
        groups: Sequence[Sequence[int]] | None = None,
        workdir: Path | None = None,
        extra: Sequence[str] = (),
    ) -> None:
        self.names = [f"n{i:02d}" for i in range(size)]
        self._tmp = None if workdir is not None else tempfile.TemporaryDirectory(prefix="minifab-fleet-")
        self.dir = Path(workdir or self._tmp.name)  # type: ignore[union-attr]
        self.cond = threading.Condition()
        self.factory = factory
        self.ports = ports = free_ports(size)
        group_of = {i: set(range(size)) for i in range(size)}
        for group in groups or ():
            for i in group:
                group_of[i] = set(group)
        self.agents = [
            AgentProcess(
                factory, name, self.names, ports[i], [ports[j] for j in sorted(group_of[i]) if j != i],
                self.dir / f"{name}.sqlite", areas, self.dir, extra, self.cond,
            )
            for i, name in enumerate(self.names)
        ]  # fmt: skip
        self.group_of = group_of

    def marks(self) -> dict[str, int]:
        return {agent.node_id: agent.mark() for agent in self.agents}

    def wait_any(
        self, predicate: Callable[[AgentProcess, Event], bool], timeout: float, since: dict[str, int]
    ) -> tuple[AgentProcess, Event]:
        """The first (agent, event) after ``since`` marks matching ``predicate``, over all agents."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for agent in self.agents:
                    for event in agent.events[since.get(agent.node_id, 0) :]:
                        if predicate(agent, event):
                            return agent, event
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no agent produced a matching event within {timeout} s")
                self.cond.wait(remaining)

    def __enter__(self) -> Fleet:
        for agent in self.agents:
            agent.start()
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

    def __exit__(self, *exc: object) -> None:
        for agent in self.agents:
            with contextlib.suppress(BrokenPipeError, OSError):
                if agent.proc is not None and agent.proc.poll() is None:
                    agent.send("quit")
        deadline = time.monotonic() + 15
        for agent in self.agents:
            agent.stop(max(0.1, deadline - time.monotonic()))
        if self._tmp is not None:
            self._tmp.cleanup()


def _collect_peers(event: Event, seen: set[str]) -> set[str]:
    if event.get("event") == "peer" and event.get("alive"):
        seen.add(event["peer"])
    return seen


# --------------------------------------------------------------------------------------------------- statistics
def percentile(values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (``q`` in 0..100); NaN for no values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    rank = max(1, min(len(ordered), round(q / 100 * len(ordered) + 0.5)))
    return ordered[rank - 1]


def _message_totals(fleet: Fleet) -> dict[str, int]:
    totals: dict[str, int] = {}
    for agent in fleet.agents:
        stats = agent.request("stats", "stats", 10)
        for tag, count in stats["by_type"].items():
            totals[tag] = totals.get(tag, 0) + count
    return totals


def _diff(after: dict[str, int], before: dict[str, int]) -> dict[str, int]:
    return {k: v - before.get(k, 0) for k, v in after.items() if v - before.get(k, 0)}


def _run_loops(
    agents: Sequence[AgentProcess], areas: Sequence[str], count: int, timeout: float, gap_ms: float = 0.0
) -> list[Event]:
    marks = [a.mark() for a in agents]
    for agent, area in zip(agents, areas, strict=True):
        agent.send(f"loop bench {area} {count} 0 {gap_ms}")
    return [a.wait("loop_done", timeout, m) for a, m in zip(agents, marks, strict=True)]


def _progress(size: int, t0: float, what: str) -> None:
    print(f"  [{size} agents, {time.monotonic() - t0:6.1f} s] {what}", flush=True)


def bench_one(
    size: int,
    *,
    samples: int,
    contended_count: int,
    throughput_count: int,
    contended_timeout: float = 300.0,
    agent_args: Sequence[str] = (),
    db_dir: Path | None = None,
    voters: int | None = None,
    durability: str = "full",
    gap_ms: float = 5.0,
    lazy_held: bool = False,
    thrifty: bool = False,
) -> dict[str, Any]:
    areas = [f"U{i}" for i in range(size)] + ["X"]
    committee = committee_of(size, voters)
    t_start = time.monotonic()
    args = [*agent_args, "--durability", durability, *(["--lazy-held"] if lazy_held else [])]
    args += ["--thrifty"] if thrifty else []
    if committee is not None:
        args += ["--voters", ",".join(committee)]
    with contextlib.ExitStack() as stack:
        workdir = None if db_dir is None else Path(stack.enter_context(tempfile.TemporaryDirectory(dir=db_dir)))
        fleet = stack.enter_context(Fleet(size, areas=areas, extra=args, workdir=workdir))
        fleet.wait_mesh(timeout=30 + 2 * size)
        setup_s = time.monotonic() - t_start
        _progress(size, t_start, "mesh up; warm-up")
        # warm-up (first messages over fresh links, SQLite pages)
        _run_loops(fleet.agents, areas[:size], 3, 120)
        _progress(size, t_start, "uncontended, one agent at a time")
        probers = fleet.agents[: min(size, 5)]
        per = max(1, samples // len(probers))
        before = _message_totals(fleet)
        latencies: list[float] = []
        grants = 0
        for i, agent in enumerate(probers):
            (done,) = _run_loops([agent], [areas[i]], per, 120, gap_ms=gap_ms)
            latencies += done["latencies_ms"]
            grants += len(done["latencies_ms"])
        messages = _diff(_message_totals(fleet), before)
        acquire_msgs = sum(v for k, v in messages.items() if k in ACQUIRE_PATH)
        release_msgs = sum(v for k, v in messages.items() if k in RELEASE_PATH)
        _progress(size, t_start, "throughput, every agent on its own area")
        begin = time.monotonic()
        done_all = _run_loops(fleet.agents, areas[:size], throughput_count, 300)
        wall = time.monotonic() - begin
        total = sum(len(d["latencies_ms"]) for d in done_all)
        _progress(size, t_start, f"contended, every agent on the same area ({contended_count} each)")
        before = _message_totals(fleet)
        begin = time.monotonic()
        try:
            contended = _run_loops(fleet.agents, ["X"] * size, contended_count, contended_timeout)
            contended_error = None
        except TimeoutError:
            contended, contended_error = [], f"not finished within {contended_timeout:.0f} s"
        contended_wall = time.monotonic() - begin
        c_lat = [x for d in contended for x in d["latencies_ms"]]
        c_types = _diff(_message_totals(fleet), before) if contended else {}
        c_messages = sum(c_types.values())
        overlaps = count_overlaps([tuple(iv) for d in contended for iv in d["intervals"]])
    voter_count = size if committee is None else len(committee)
    return {
        "agents": size,
        "voters": voter_count,
        "committee": committee,
        "durability": durability,
        "uncontended_gap_ms": gap_ms,
        "lazy_held": lazy_held,
        "thrifty": thrifty,
        "message_bound": 2 * (size - 1) if committee is None else 2 * voter_count,
        "uncontended_ms": {"p50": percentile(latencies, 50), "p99": percentile(latencies, 99), "n": len(latencies)},
        "contended_ms": {"p50": percentile(c_lat, 50), "p99": percentile(c_lat, 99), "n": len(c_lat)},
        "messages_per_acquire": acquire_msgs / grants if grants else float("nan"),
        "messages_per_release": release_msgs / grants if grants else float("nan"),
        "messages_per_cycle": sum(messages.values()) / grants if grants else float("nan"),
        "message_types": messages,
        "message_bound_2n_minus_2": 2 * (size - 1),
        "grants_per_s": total / wall if wall > 0 else float("nan"),
        "contended_grants_per_s": len(c_lat) / contended_wall if c_lat else float("nan"),
        "contended_messages_per_grant": c_messages / len(c_lat) if c_lat else float("nan"),
        "contended_error": contended_error,
        "contended_message_types": c_types,
        "contended_overlaps": overlaps,
        "failures": sum(d["failures"] for d in [*done_all, *contended]),
        "setup_s": setup_s,
        "db_dir": str(db_dir) if db_dir is not None else tempfile.gettempdir(),
    }


def committee_of(size: int, voters: int | None) -> list[str] | None:
    """The committee of a fleet row: the last ``voters`` agents (None: every agent votes)."""
    if voters is None or voters >= size:
        return None
    return [f"n{i:02d}" for i in range(size - voters, size)]


def count_overlaps(intervals: Sequence[tuple[float, float]]) -> int:
    """How many holds of one area started before the previous hold ended (must be 0)."""
    ordered = sorted(intervals)
    return sum(1 for (_, end), (start, _) in itertools.pairwise(ordered) if start < end)


def print_table(rows: Sequence[dict[str, Any]]) -> None:
    header = (
        f"{'agents':>6} {'voters':>6} {'durab.':>7} {'lazy':>4} {'unc p50':>8} {'unc p99':>8} "
        f"{'con p50':>8} {'con p99':>8} "
        f"{'msg/acq':>8} {'bound':>6} {'msg/cycle':>9} {'grants/s':>9} {'con g/s':>8} {'con msg/g':>9}"
    )
    print(header)
    for r in rows:
        print(
            f"{r['agents']:>6} {r['voters']:>6} {r['durability']:>7} {'yes' if r.get('lazy_held') else 'no':>4} "
            f"{r['uncontended_ms']['p50']:>8.2f} "
            f"{r['uncontended_ms']['p99']:>8.2f} {r['contended_ms']['p50']:>8.2f} {r['contended_ms']['p99']:>8.2f} "
            f"{r['messages_per_acquire']:>8.1f} {r['message_bound']:>6} {r['messages_per_cycle']:>9.1f} "
            f"{r['grants_per_s']:>9.1f} {r['contended_grants_per_s']:>8.1f} {r['contended_messages_per_grant']:>9.1f}"
        )
        if r["contended_error"]:
            print(f"       contended phase at N={r['agents']}: {r['contended_error']}")
    print("latencies in ms (request → Granted, measured in the requesting process); msg/acq counts the")
    print("acquisition path (req, grant, queued, inquire, relinquish, held, probe); msg/cycle adds release+ack;")
    print("bound: 2(N-1) with every agent a voter, 2K for a non-voter with a committee of K.")
    for label, group in _growth_groups(rows):
        if len(group) < 2:
            continue
        first = group[0]
        print(f"cost growth with N ({label}), relative to N = {first['agents']}:")
        for r in group[1:]:
            ratio_n = r["agents"] / first["agents"]
            print(
                f"  N={r['agents']:>3} (x{ratio_n:.1f}): uncontended p50 x{_ratio(r, first, 'uncontended_ms')}, "
                f"p99 x{_ratio(r, first, 'uncontended_ms', 'p99')}, contended p50 x{_ratio(r, first, 'contended_ms')}, "
                f"messages/acquire x{r['messages_per_acquire'] / first['messages_per_acquire']:.1f}, "
                f"grants/s x{r['grants_per_s'] / first['grants_per_s']:.2f}"
            )


def _growth_groups(rows: Sequence[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Rows grouped by configuration (all voters / committee of K, durability), in order of N."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        kind = "all voters" if r["voters"] == r["agents"] else f"committee of {r['voters']}"
        kind += ", lazy held" if r.get("lazy_held") else ""
        groups.setdefault((kind, r["durability"]), []).append(r)
    return [(f"{kind}, durability {dur}", sorted(g, key=lambda r: r["agents"])) for (kind, dur), g in groups.items()]


def _ratio(row: dict[str, Any], base: dict[str, Any], key: str, q: str = "p50") -> str:
    value, ref = row[key][q], base[key][q]
    return f"{value / ref:.1f}" if ref and value == value and ref == ref else "n/a"


def _no_nan(value: Any) -> Any:
    """JSON has no NaN: unmeasured figures become null."""
    if isinstance(value, float) and value != value:
        return None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_no_nan(v) for v in value]
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("protocol", help="reservation latency, messages and grants/s for N agents")
    parser.add_argument("--agents", default="3,10,30", help="comma-separated fleet sizes (default 3,10,30)")
    parser.add_argument("--samples", type=int, default=200, help="uncontended acquisitions per fleet size")
    parser.add_argument(
        "--contended", type=int, default=60, help="acquisitions of the shared area, all agents together (≥ 1 each)"
    )
    parser.add_argument("--contended-timeout", type=float, default=300.0, help="seconds before giving up")
    parser.add_argument(
        "--gap-ms",
        type=float,
        default=5.0,
        help="uncontended probers pause this long after each release before the next request (default 5; "
        "0: back to back, so every request meets voters still committing the previous release)",
    )
    parser.add_argument("--throughput", type=int, default=10, help="acquisitions of its own area per agent")
    parser.add_argument("--retransmit-ms", type=float, help="passed to every protocol-agent (node default if unset)")
    parser.add_argument(
        "--db-dir", type=Path, help="folder of the agents' SQLite stores (default: a temporary folder on disk)"
    )
    parser.add_argument(
        "--voters",
        type=int,
        default=5,
        metavar="K",
        help="also run every fleet larger than K with a committee of K voters (default 5; 0: all voters only)",
    )
    parser.add_argument(
        "--durability",
        default="full",
        help="comma-separated store durabilities to run: full (fsync each commit), process (default: full)",
    )
    parser.add_argument(
        "--lazy-held",
        default="off",
        choices=["off", "on", "both"],
        help="NodeConfig.lazy_held for every agent: a grant is reported one fsync earlier (default off)",
    )
    parser.add_argument(
        "--thrifty", action="store_true", help="NodeConfig.thrifty: a new request goes to a quorum of voters first"
    )
    parser.add_argument("--json", type=Path, help="write the rows as JSON to this file")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        sizes = [int(s) for s in args.agents.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--agents {args.agents!r}: expected comma-separated integers, e.g. 3,10,30") from None
    if not sizes or any(s < 1 or s > 64 for s in sizes):
        raise InputError(f"--agents {args.agents!r}: each size must be 1..64")
    if args.db_dir is not None and not args.db_dir.is_dir():
        raise InputError(f"--db-dir {args.db_dir}: not a folder")
    if args.gap_ms < 0:
        raise InputError(f"--gap-ms {args.gap_ms}: a pause cannot be negative")
    if args.voters < 0:
        raise InputError(f"--voters {args.voters}: the committee size is 0 (all voters only) or more")
    durabilities = [d.strip() for d in args.durability.split(",") if d.strip()]
    if not durabilities or any(d not in ("full", "process") for d in durabilities):
        raise InputError(f"--durability {args.durability!r}: expected a comma-separated list of full, process")
    rows = []
    lazies = {"off": [False], "on": [True], "both": [False, True]}[args.lazy_held]
    for durability, lazy in itertools.product(durabilities, lazies):
        for size in sizes:
            for voters in [None] + ([args.voters] if 0 < args.voters < size else []):
                label = "all voters" if voters is None else f"committee of {voters}"
                label += ", lazy held" if lazy else ""
                label += ", thrifty" if args.thrifty else ""
                print(f"bench protocol: {size} agents, {label}, durability {durability} ...", flush=True)
                rows.append(
                    bench_one(
                        size,
                        samples=args.samples,
                        contended_count=max(1, round(args.contended / size)),
                        throughput_count=args.throughput,
                        contended_timeout=args.contended_timeout,
                        agent_args=[] if args.retransmit_ms is None else ["--retransmit-ms", str(args.retransmit_ms)],
                        db_dir=args.db_dir,
                        voters=voters,
                        durability=durability,
                        gap_ms=args.gap_ms,
                        lazy_held=lazy,
                        thrifty=args.thrifty,
                    )
                )
    print_table(rows)
    if any(r["contended_overlaps"] for r in rows):
        print("SAFETY VIOLATION: overlapping holds of the shared area", file=sys.stderr)
    if args.json is not None:
        args.json.write_text(json.dumps(_no_nan(rows), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 1 if any(r["contended_overlaps"] for r in rows) else 0
