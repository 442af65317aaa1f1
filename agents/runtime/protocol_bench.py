"""The measurements of `minifab bench protocol`: reservation latency, messages and grants/s of N protocol agents
in separate processes on loopback (a `protocol_fleet.Fleet`).

Latencies are measured inside the requesting process (request → ``Granted``). Phases of `bench_one`, per N:

* uncontended: a few agents, one at a time, acquire and release their own area (no conflicts) repeatedly;
  latency p50/p99 and messages per acquisition (every message sent by every agent during the phase / grants;
  a broadcast counts once per recipient), split into the acquisition path and the release path;
* throughput: every agent at once loops on its own area; ``grants_per_s`` = all grants / wall time;
* contended: every agent at once loops on the same area; latency p50/p99 (includes waiting for the others).

With ``voters`` K < N the last K agents are the committee (the uncontended probers are then non-voters: 2K messages
per acquisition).

`bench_flood` (`minifab bench flood`): one agent's uncontended acquisitions without and then under a flood of
malformed messages from a rogue session (`Flooder`), and the ratio of the medians.
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from minifab.agents.runtime.protocol_fleet import AgentProcess, Event, Fleet, count_overlaps
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.zenoh_config import SessionSettings, build_config, loopback_endpoint

__all__ = ["ACQUIRE_PATH", "FLOOD_PAYLOADS", "RELEASE_PATH", "Flooder", "bench_flood", "bench_one", "committee_of",
           "percentile"]

#: Message types of the acquisition path and of the release path.
ACQUIRE_PATH = ("req", "grant", "queued", "inquire", "relinquish", "held", "probe")
RELEASE_PATH = ("release", "release_ack")


def percentile(values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (``q`` in 0..100); NaN for no values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    rank = max(1, min(len(ordered), round(q / 100 * len(ordered) + 0.5)))
    return ordered[rank - 1]


def _message_totals(fleet: Fleet) -> dict[str, int]:
    """Messages sent so far by every agent, by type."""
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
    """Every agent loops ``count`` times on its area at once; their ``loop_done`` lines."""
    marks = [a.mark() for a in agents]
    for agent, area in zip(agents, areas, strict=True):
        agent.send(f"loop bench {area} {count} 0 {gap_ms}")
    return [a.wait("loop_done", timeout, m) for a, m in zip(agents, marks, strict=True)]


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
    progress: Callable[[str], None] | None = None,
    tls: bool = False,
) -> dict[str, Any]:
    """One row of the benchmark: a fleet of ``size`` agents through the three phases (module docstring).
    ``progress`` gets one line per phase; ``tls``: the agents run with mutual TLS and the factory's access control
    (a fresh factory CA for the row)."""

    def _progress(size: int, t0: float, what: str) -> None:
        if progress is not None:
            progress(f"  [{size} agents, {time.monotonic() - t0:6.1f} s] {what}")

    areas = [f"U{i}" for i in range(size)] + ["X"]
    committee = committee_of(size, voters)
    t_start = time.monotonic()
    args = [*agent_args, "--durability", durability, *(["--lazy-held"] if lazy_held else [])]
    args += ["--thrifty"] if thrifty else []
    if committee is not None:
        args += ["--voters", ",".join(committee)]
    with contextlib.ExitStack() as stack:
        workdir = None if db_dir is None else Path(stack.enter_context(tempfile.TemporaryDirectory(dir=db_dir)))
        pki = None
        if tls:
            from minifab.agents.pki.authority import init_ca

            pki = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="minifab-bench-pki-"))) / "pki"
            init_ca(pki, "bench")
        fleet = stack.enter_context(Fleet(size, areas=areas, extra=args, workdir=workdir, tls=pki))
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
        c_messages = sum(v for k, v in c_types.items() if k != "view")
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
        "tls": tls,
        "message_bound": 2 * (size - 1) if committee is None else 2 * voter_count,
        "uncontended_ms": {"p50": percentile(latencies, 50), "p99": percentile(latencies, 99), "n": len(latencies)},
        "contended_ms": {"p50": percentile(c_lat, 50), "p99": percentile(c_lat, 99), "n": len(c_lat)},
        "messages_per_acquire": acquire_msgs / grants if grants else float("nan"),
        "messages_per_release": release_msgs / grants if grants else float("nan"),
        "messages_per_cycle": (sum(v for k, v in messages.items() if k != "view") / grants if grants
                               else float("nan")),  # the protocol's own; occupancy views (planning) apart:
        "views_per_cycle": messages.get("view", 0) / grants if grants else float("nan"),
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


# ------------------------------------------------------------------------------------------------ flood

#: Kinds of malformed payload the flooder cycles through (each is dropped by a different check of the receiver).
FLOOD_PAYLOADS = (
    b"\x00\xffnot json",  # not UTF-8 JSON
    b'{"v":2,"t":"req","s":"%s","c":1}',  # the right version and type, keys missing
    b'{"v":99,"t":"req"}',  # another wire version
    b"[1,2,3]",  # JSON, not an object
)


class Flooder:
    """A rogue Zenoh session linked to every agent that publishes ``rate`` malformed messages per second on the
    protocol key space, paced in 10 ms slices, until `stop`: on the broadcast keys of every roster name and of an
    unknown one, and on the keys directed to the first agent (the prober of `bench_flood`), so that every message
    reaches the prober. A thread of the benchmark process (not an agent's): its CPU competes with the agents like
    any load."""

    def __init__(self, fleet: Fleet, rate: float) -> None:
        self.rate = rate
        self.sent = 0
        self.behind_s = 0.0  # how far the flooder fell behind its schedule in total (it could not keep the rate)
        keys = FactoryKeys(fleet.factory)
        senders = [*fleet.names, "intruder"]
        target = fleet.names[0]  # the prober: every flood message reaches it (broadcasts reach the others too)
        key_list = [keys.broadcast(s) for s in senders] + [keys.directed(target, s) for s in senders if s != target]
        self._session = zenoh.open(build_config(SessionSettings(connect=tuple(loopback_endpoint(p)
                                                                              for p in fleet.ports))))
        self._publishers = [self._session.declare_publisher(k, congestion_control=zenoh.CongestionControl.DROP)
                            for k in key_list]
        self._payloads = [p.replace(b"%s", s.encode()) if b"%s" in p else p
                          for s in senders for p in FLOOD_PAYLOADS]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flooder", daemon=True)

    def start(self) -> Flooder:
        self._thread.start()
        return self

    def _run(self) -> None:
        per_slice = max(1, round(self.rate * 0.01))
        publishers, payloads = self._publishers, self._payloads
        n_pub, n_pay = len(publishers), len(payloads)
        i = 0
        next_at = time.monotonic()
        while not self._stop.is_set():
            for _ in range(per_slice):
                publishers[i % n_pub].put(payloads[i % n_pay])
                i += 1
            self.sent = i
            next_at += per_slice / self.rate
            delay = next_at - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)  # pacing of the load, not synchronisation
            else:
                self.behind_s = -delay

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for pub in self._publishers:
            with contextlib.suppress(Exception):
                pub.undeclare()
        self._session.close()


def _drops(fleet: Fleet) -> dict[str, int]:
    """Every agent's drop counters (node and transport), summed."""
    totals: dict[str, int] = {}
    for agent in fleet.agents:
        snap = agent.request("snapshot", "snapshot", 30)["snapshot"]
        counted = {k: v for k, v in snap["counters"].items() if k in ("malformed", "wrong_version", "unknown_sender",
                                                                       "out_of_bounds")}
        counted.update({f"transport_{k}": v for k, v in snap.get("transport", {}).items() if k.startswith("dropped")})
        for key, value in counted.items():
            totals[key] = totals.get(key, 0) + value
    return totals


def bench_flood(
    rate: float,
    *,
    size: int = 3,
    samples: int = 200,
    gap_ms: float = 5.0,
    db_dir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Uncontended acquisitions of one agent of a fleet of ``size``, without and then under a flood of ``rate``
    malformed messages per second (`Flooder`); their medians and the ratio (docs/performance.md)."""
    say = progress or (lambda line: None)
    areas = [f"U{i}" for i in range(size)]
    with contextlib.ExitStack() as stack:
        workdir = None if db_dir is None else Path(stack.enter_context(tempfile.TemporaryDirectory(dir=db_dir)))
        fleet = stack.enter_context(Fleet(size, areas=areas, workdir=workdir))
        fleet.wait_mesh(timeout=30 + 2 * size)
        prober = fleet.agents[0]
        _run_loops([prober], areas[:1], 5, 120)  # warm-up
        say("  quiet: uncontended acquisitions")
        (quiet,) = _run_loops([prober], areas[:1], samples, 300, gap_ms=gap_ms)
        before = _drops(fleet)
        say(f"  flood of {rate:.0f} malformed messages/s: uncontended acquisitions")
        flooder = Flooder(fleet, rate).start()
        begin = time.monotonic()
        try:
            (flooded,) = _run_loops([prober], areas[:1], samples, 300, gap_ms=gap_ms)
        finally:
            wall = time.monotonic() - begin
            flooder.stop()
        dropped = _diff(_drops(fleet), before)
    q50, f50 = percentile(quiet["latencies_ms"], 50), percentile(flooded["latencies_ms"], 50)
    return {
        "agents": size,
        "flood_rate_per_s": rate,
        "flood_sent": flooder.sent,
        "flood_achieved_per_s": flooder.sent / wall if wall > 0 else float("nan"),
        "quiet_ms": {"p50": q50, "p99": percentile(quiet["latencies_ms"], 99), "n": len(quiet["latencies_ms"])},
        "flood_ms": {"p50": f50, "p99": percentile(flooded["latencies_ms"], 99), "n": len(flooded["latencies_ms"])},
        "median_ratio": f50 / q50 if q50 else float("nan"),
        "dropped": dropped,
        "failures": quiet["failures"] + flooded["failures"],
    }
