"""The floor of a grant, measured in the same run as the protocol (`minifab bench protocol`, issue 14).

Two baselines, each as the agents meet it:

* `zenoh_round_trip`: the raw Zenoh round trip between two processes on loopback, asyncio wake-up included on both
  sides. The echo process (``python -m minifab.agents.runtime.baselines echo PORT``) hands every ping from Zenoh's
  callback thread to its asyncio loop with ``call_soon_threadsafe`` and publishes the pong from there, exactly as an
  agent's transport hands a message to its node (`minifab.protocol.transport`); the measuring side wakes its own
  loop the same way. Reliable, blocking-congestion publishers, as the agents declare theirs.
* `durable_commit`: one SQLite commit in WAL mode with ``synchronous=FULL`` (an fsync), as a store commits a vote or
  a grant, in the folder where the benchmark puts the agents' stores.

`Baseline.floor_ms` is their sum: the physical floor of one acquisition (one round trip to the voters in parallel
plus one durable commit at the requester), to which `minifab bench protocol` states every latency as a ratio.
"""

from __future__ import annotations

import asyncio
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import zenoh

from minifab.agents.runtime.protocol_bench import percentile
from minifab.protocol.zenoh_config import SessionSettings, build_config, free_ports, loopback_endpoint

__all__ = ["Baseline", "Quantiles", "durable_commit", "measure_baseline", "quantiles", "zenoh_round_trip"]

PING_KEY = "minifab-bench/baseline/ping"
PONG_KEY = "minifab-bench/baseline/pong"
#: Seconds the measuring side keeps pinging before the first pong (links and declarations still propagating).
LINK_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class Quantiles:
    """Milliseconds: median, 99th percentile and the count of samples."""

    p50: float
    p99: float
    n: int


@dataclass(frozen=True)
class Baseline:
    """The two floors measured in this run (milliseconds)."""

    round_trip_ms: Quantiles
    commit_ms: Quantiles
    gap_ms: float = 0.0  # idle time before each sample

    @property
    def floor_ms(self) -> float:
        """One round trip plus one durable commit (medians): the floor of an uncontended acquisition."""
        return self.round_trip_ms.p50 + self.commit_ms.p50

    def as_json(self) -> dict[str, object]:
        return {**asdict(self), "floor_ms": self.floor_ms}


def quantiles(values_ms: Sequence[float]) -> Quantiles:
    """Nearest-rank p50 and p99 of ``values_ms`` (NaN for none)."""
    return Quantiles(percentile(values_ms, 50), percentile(values_ms, 99), len(values_ms))


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
    )


async def _echo(port: int) -> None:
    """The echo side: every ping's payload back as a pong, published from the asyncio loop; until stdin closes."""
    loop = asyncio.get_running_loop()
    session = zenoh.open(build_config(SessionSettings(listen=(loopback_endpoint(port),))))
    try:
        pong = _publisher(session, PONG_KEY)
        subscriber = session.declare_subscriber(
            PING_KEY, lambda sample: loop.call_soon_threadsafe(pong.put, sample.payload.to_bytes())
        )
        print("ready", flush=True)
        await loop.run_in_executor(None, sys.stdin.read)
        subscriber.undeclare()
    finally:
        session.close()


async def _pinger(port: int, samples: int, gap_ms: float = 0.0) -> list[float]:
    """The measuring side: ``samples`` round trips (ms), one ping at a time with ``gap_ms`` idle between them (as
    the benchmark's probers pause between acquisitions), after the link answers once."""
    loop = asyncio.get_running_loop()
    session = zenoh.open(build_config(SessionSettings(connect=(loopback_endpoint(port),))))
    waiting: dict[bytes, asyncio.Future[float]] = {}

    def arrived(payload: bytes) -> None:
        future = waiting.pop(payload, None)
        if future is not None and not future.done():
            future.set_result(time.perf_counter())

    try:
        session.declare_subscriber(PONG_KEY, lambda s: loop.call_soon_threadsafe(arrived, s.payload.to_bytes()))
        ping = _publisher(session, PING_KEY)

        async def one(tag: bytes, timeout: float) -> float:
            future = loop.create_future()
            waiting[tag] = future
            sent = time.perf_counter()
            ping.put(tag)
            try:
                return (await asyncio.wait_for(future, timeout) - sent) * 1000.0
            finally:
                waiting.pop(tag, None)

        deadline = time.monotonic() + LINK_TIMEOUT_S
        attempt = 0
        while True:  # the first pong: the route exists both ways
            attempt += 1
            try:
                await one(b"link-%d" % attempt, 0.25)
                break
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"no pong from the echo process within {LINK_TIMEOUT_S:.0f} s") from None
        for i in range(max(10, samples // 10)):  # warm-up
            await one(b"warm-%d" % i, 5.0)
        times = []
        for i in range(samples):
            times.append(await one(b"%d" % i, 5.0))
            if gap_ms > 0:
                await asyncio.sleep(gap_ms / 1000.0)  # pacing of the probe (idle time), not synchronisation
        return times
    finally:
        session.close()


def zenoh_round_trip(samples: int = 500, gap_ms: float = 0.0) -> Quantiles:
    """The raw Zenoh round trip (ms) between this process and an echo process on loopback (module docstring), one
    ping at a time with ``gap_ms`` idle between them: idle processes wake up slower (measured here: p50 0.34 ms back
    to back, 0.67 ms with 5 ms gaps, 0.95 ms with 20 ms gaps), so the floor of an acquisition is measured with the
    benchmark's own pause."""
    (port,) = free_ports(1)
    child = subprocess.Popen(
        [sys.executable, "-m", "minifab.agents.runtime.baselines", "echo", str(port)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert child.stdout is not None and child.stdin is not None
        if child.stdout.readline().strip() != b"ready":
            child.kill()
            _, err = child.communicate(timeout=10)
            raise RuntimeError(f"the echo process did not start: {err.decode(errors='replace')[-500:]}")
        return quantiles(asyncio.run(_pinger(port, samples, gap_ms)))
    finally:
        if child.stdin is not None:
            child.stdin.close()
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def durable_commit(samples: int = 200, folder: Path | None = None, gap_ms: float = 0.0) -> Quantiles:
    """One small SQLite transaction committed with WAL + ``synchronous=FULL`` (ms), in ``folder`` (default: the
    temporary folder, where `minifab bench protocol` puts the agents' stores unless told ``--db-dir``), with
    ``gap_ms`` idle between commits."""
    with tempfile.TemporaryDirectory(dir=folder, prefix="minifab-commit-") as tmp:
        db = sqlite3.connect(Path(tmp) / "commit.db", isolation_level=None)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=FULL")
            db.execute("CREATE TABLE votes (k INTEGER PRIMARY KEY, v BLOB)")
            times = []
            for i in range(max(10, samples // 10) + samples):
                begin = time.perf_counter()
                db.execute("BEGIN")
                db.execute("INSERT OR REPLACE INTO votes VALUES (?, ?)", (i % 64, b"x" * 96))
                db.execute("COMMIT")
                times.append((time.perf_counter() - begin) * 1000.0)
                if gap_ms > 0:
                    time.sleep(gap_ms / 1000.0)  # pacing (idle time between commits), not synchronisation
            return quantiles(times[max(10, samples // 10):])
        finally:
            db.close()


def measure_baseline(*, samples: int = 500, folder: Path | None = None, gap_ms: float = 0.0) -> Baseline:
    """Both floors of this run, each sample after ``gap_ms`` idle (the benchmark's pause between acquisitions)."""
    return Baseline(round_trip_ms=zenoh_round_trip(samples, gap_ms), commit_ms=durable_commit(samples, folder, gap_ms),
                    gap_ms=gap_ms)


def main(argv: Sequence[str]) -> int:
    """``echo PORT``: run the echo side until stdin closes."""
    if len(argv) != 2 or argv[0] != "echo" or not argv[1].isdigit():
        print("usage: python -m minifab.agents.runtime.baselines echo PORT", file=sys.stderr)
        return 2
    asyncio.run(_echo(int(argv[1])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
