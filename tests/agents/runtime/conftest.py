"""Fixtures of the real-time integration tests: real agent processes, real Zenoh on loopback (free ports, multicast
scouting off), waits on the agents' life-cycle lines and telemetry, never on sleeps."""

from __future__ import annotations

import json
import queue
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from minifab.agents.brain.actions import HOLD, BrainOutput
from minifab.agents.recording import State, merge_recordings
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.loader import bundled_layout
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.zenoh_config import SessionSettings, build_config

HERE = Path(__file__).parent
CONTRACT = ("missions_completed", "collisions", "area_violations", "reservation_overlaps", "deadlocks_detected",
            "deadlocks_resolved", "longest_wait_s", "acquire_latency_ms", "throughput_per_min")


def layout_path(name: str) -> Path:
    local = HERE / f"{name}.toml"
    return local if local.exists() else bundled_layout(name)


@pytest.fixture
def launch(tmp_path: Path) -> Iterator[Callable[..., Fleet]]:
    """``launch(layout_name, starts={...}, missions={...})`` → a started `Fleet` (stopped at teardown)."""
    fleets: list[Fleet] = []

    def start(layout: str, *, starts: dict[str, str], missions: dict[str, list[str]], monitor: bool = False) -> Fleet:
        ids = sorted(starts, key=lambda c: int(c[1:]))
        spec = FleetSpec(layout=layout_path(layout), couriers=len(ids), ids=ids, workdir=tmp_path / layout,
                         seed=None, missions=missions, starts=starts, monitor=monitor)
        fleet = Fleet(spec)
        fleets.append(fleet)
        return fleet.start()

    yield start
    for fleet in fleets:
        fleet.stop()


def audit(fleet: Fleet) -> dict:
    """Merge the agents' own recordings and audit them (the authoritative check)."""
    summary = fleet.merged_audit()
    for key in CONTRACT:
        assert key in summary, key
    return summary


def records(fleet: Fleet) -> list:
    return list(merge_recordings([fleet.workdir / "run.jsonl"]))[1:]


def wait_missions(fleet: Fleet, missions: dict[str, list[str]], timeout: float) -> None:
    """Every courier reported its scripted missions done (it may drive on to park afterwards)."""
    fleet.wait_for(lambda: all(fleet.missions_done(c) >= len(m) for c, m in missions.items()), timeout,
                   "every courier to finish its missions")


class Telemetry:
    """A Zenoh subscriber to the fleet's telemetry (the test process joins the mesh by connecting to the agents)."""

    def __init__(self, fleet: Fleet) -> None:
        settings = SessionSettings(connect=tuple(fleet.endpoints[: len(fleet.ids)]))
        self.session = zenoh.open(build_config(settings))
        self.queue: queue.Queue = queue.Queue()
        selector = f"{FactoryKeys(fleet.factory).prefix}/telemetry/**"
        self.subscriber = self.session.declare_subscriber(selector, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh thread: hand over only
        self.queue.put(sample.payload.to_bytes())

    def wait(self, predicate: Callable[[dict], bool], timeout: float) -> dict:
        import time

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no telemetry record matched in time")
            try:
                record = json.loads(self.queue.get(timeout=left))
            except queue.Empty:
                continue
            if predicate(record):
                return record

    def close(self) -> None:
        self.subscriber.undeclare()
        self.session.close()


@dataclass
class FakeBrain:
    """Enough of `CourierBrain` for the control loop: commands nothing (holds still / the plant coasts), counts
    steps."""

    id: str = "C1"
    phase: str = "idle"
    area: str | None = "A"
    target: str | None = None
    station: str | None = None
    held: set = field(default_factory=lambda: {"A"})
    current_leg: object = None
    controller: object = None
    steps: int = 0

    def step(self, t, x, v):
        self.steps += 1
        return BrainOutput(HOLD)

    def on_protocol(self, t, item, occupancy=None):
        return BrainOutput()

    def state_record(self, t, x, v, mode):
        return State(t, self.id, tuple(x), tuple(v), mode, self.area, tuple(sorted(self.held)))


@pytest.fixture
def rt():
    """The helpers above, for the test modules (which cannot import this conftest)."""
    import types

    return types.SimpleNamespace(audit=audit, records=records, wait_missions=wait_missions, Telemetry=Telemetry,
                                 layout_path=layout_path, FakeBrain=FakeBrain)
