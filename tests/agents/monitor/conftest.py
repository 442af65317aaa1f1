"""Synthetic recordings for the monitor tests: scripted couriers on the `two-lanes.toml` test layout.

A `Script` gives a courier's path as (t, x, y) key frames (linear in between, held before and after) and its
non-state records; `synthesise` samples every courier's state at 100 Hz (each with its own phase, so states of
different couriers are not synchronised) with ``held`` taken from the script's grants and releases.
"""

from __future__ import annotations

import bisect
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from minifab.agents.monitor.auditor import AuditGeometry
from minifab.agents.recording import Header, Mission, Record, Request, Reservation, State, write_records
from minifab.layouts.loader import load_layout

HERE = Path(__file__).parent
LAYOUT = HERE / "two-lanes.toml"
FOOTPRINT = (0.12, 0.12)


@dataclass
class Script:
    courier: str
    keyframes: list[tuple[float, float, float]]
    events: list[Record] = field(default_factory=list)
    phase: float = 0.0

    def pose(self, t: float) -> tuple[float, float, float]:
        times = [k[0] for k in self.keyframes]
        i = bisect.bisect_right(times, t)
        if i == 0:
            return (self.keyframes[0][1], self.keyframes[0][2], 0.0)
        if i == len(times):
            return (self.keyframes[-1][1], self.keyframes[-1][2], 0.0)
        (t0, x0, y0), (t1, x1, y1) = self.keyframes[i - 1], self.keyframes[i]
        a = (t - t0) / (t1 - t0)
        return (x0 + a * (x1 - x0), y0 + a * (y1 - y0), 0.0)

    def velocity(self, t: float, h: float = 1e-4) -> tuple[float, float, float]:
        (x0, y0, _), (x1, y1, _) = self.pose(t - h), self.pose(t + h)
        return ((x1 - x0) / (2 * h), (y1 - y0) / (2 * h), 0.0)

    def held(self, t: float) -> tuple[str, ...]:
        held: list[str] = []
        for e in self.events:
            if isinstance(e, Reservation) and e.t <= t:
                if e.kind == "grant" and e.area not in held:
                    held.append(e.area)
                elif e.kind == "release" and e.area in held:
                    held.remove(e.area)
        return tuple(held)

    def acquire(self, area: str, t_request: float, latency: float = 0.02) -> Script:
        self.events += [Request(t_request, self.courier, area), Reservation("grant", t_request + latency,
                                                                             self.courier, area)]
        return self

    def release(self, area: str, t: float) -> Script:
        self.events.append(Reservation("release", t, self.courier, area))
        return self

    def mission(self, to: str, start: float, done: float | None) -> Script:
        self.events.append(Mission(start, self.courier, "start", to))
        if done is not None:
            self.events.append(Mission(done, self.courier, "done", to))
        return self


def header(couriers, source: str | None = None) -> Header:
    return Header(layout=str(LAYOUT), footprint=FOOTPRINT, couriers=tuple(couriers), factory="test", source=source)


def courier_records(script: Script, duration: float, dt: float = 0.01) -> list[Record]:
    """One courier's records in t order (as its agent would write them)."""
    records: list[Record] = list(script.events)
    k = 0
    while (t := round(script.phase + k * dt, 9)) <= duration:
        x = script.pose(t)
        area = script.held(t)[-1] if script.held(t) else None
        records.append(State(t, script.courier, x, script.velocity(t), "v", area, script.held(t)))
        k += 1
    order = {"request": 0, "grant": 1, "release": 2, "mission": 3, "state": 4}
    records.sort(key=lambda r: (r.t, order.get(r.type, 5)))
    return records


def synthesise(scripts: list[Script], duration: float, dt: float = 0.01) -> list[Record]:
    """A merged recording: the header, then every courier's records by t (stable)."""
    events = [r for s in scripts for r in courier_records(s, duration, dt)]
    events.sort(key=lambda r: r.t)
    return [header(s.courier for s in scripts), *events]


def clean_scripts() -> list[Script]:
    """C1 drives sw → se along the south lane, C2 nw → ne along the north lane, each with reserve-ahead."""
    c1 = Script("C1", [(0.5, 0.15, 0.15), (2.5, 0.8, 0.15)])
    c1.acquire("sw", 0.0, 0.004).mission("s2", 0.1, 2.6).acquire("se", 0.2).release("sw", 1.6)
    c2 = Script("C2", [(0.5, 0.15, 0.45), (2.5, 0.8, 0.45)], phase=0.005)
    c2.acquire("nw", 0.0, 0.004).mission("n2", 0.1, 2.6).acquire("ne", 0.2).release("nw", 1.6)
    return [c1, c2]


@pytest.fixture(scope="session")
def layout():
    return load_layout(LAYOUT, certify_goals=False)


@pytest.fixture(scope="session")
def geometry(layout) -> AuditGeometry:
    return AuditGeometry.from_layout(layout)


@pytest.fixture
def write(tmp_path):
    def _write(records, name: str = "run.jsonl") -> Path:
        return write_records(tmp_path / name, records)

    return _write


@pytest.fixture(scope="session")
def synth():
    """This module: `Script`, `synthesise`, `courier_records`, `clean_scripts`, `header`, `LAYOUT`."""
    return sys.modules[__name__]
