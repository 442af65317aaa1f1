"""The fleet state the live view draws: records in (the monitor's `Auditor` plus what a picture needs), JSON out.

`FleetState` is pure (no I/O, no clock): it is fed the same records as the monitor, in t order, and answers
`FleetState.state`, the JSON of ``/api/state`` and of every WebSocket frame:

* ``couriers``: per courier its pose ``x`` [x, y, θ], velocity ``v``, controller ``mode`` and active ``area``,
  the areas it holds (from its grant and release records, as the monitor counts them), the areas it has asked for
  and not yet been granted (``waits_for``) with the couriers holding a conflicting area (``blocked_by``), its
  current mission (``mission``: the station it is going to, or null) and missions done;
* ``cycles``: wait-for cycles, from the couriers' own ``deadlock detected`` records still open and from the
  wait-for graph of the pending requests (courier → holder of a conflicting area);
* ``metrics``: missions, missions per minute (missions divided by the recorded span, stated as such), the acquire
  latency percentiles, control-loop overruns;
* ``verdict``: the monitor's counts (collisions, area violations, reservation overlaps, stuck) and ``alarms``,
  one line per offending episode naming the couriers; ``clean`` false turns the page red. Live, the view may start
  after the couriers' first grants: a courier's first state then seeds its holdings with what it says it holds.

`layout_json` is the static part (platen tiles, areas, stations, footprint), sent once.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from minifab.agents.monitor.auditor import AuditGeometry, Auditor, AuditSettings
from minifab.agents.recording import Deadlock, Header, Mission, Overrun, Record, Request, Reservation, State, Withdraw

__all__ = ["FleetState", "layout_json"]

#: Seconds between recomputations of the latency percentiles (a sort of every sample).
METRICS_PERIOD = 1.0


def layout_json(layout: Any) -> dict[str, Any]:
    """The static picture of a layout: platen tiles, areas (polygons), stations (poses), the courier footprint."""
    x0, y0, x1, y1 = layout.platen.bounds
    return {
        "name": layout.name,
        "bounds": [x0, y0, x1, y1],
        "tiles": [list(tile) for tile in layout.tiles],
        "areas": [{"id": a.id, "polygon": [list(p) for p in a.polygon]} for a in layout.areas],
        "stations": [{"id": s.id, "pose": list(s.pose), "area": s.area} for s in layout.stations],
        "footprint": list(layout.courier.footprint),
    }


def _round(value: float, digits: int = 5) -> float:
    return round(float(value), digits)


class FleetState:
    """Records in (`feed`), the view's JSON out (`state`)."""

    def __init__(self, geometry: AuditGeometry, settings: AuditSettings | None = None, *,
                 join_late: bool = False) -> None:
        self.geometry = geometry
        self.auditor = Auditor(geometry, settings)
        self.join_late = join_late  # live: the view may start after the couriers were granted their first areas
        self._granted: set[str] = set()  # couriers whose holdings the auditor knows (a grant, or seeded)
        self.couriers: list[str] = []
        self._states: dict[str, State] = {}
        self._pending: dict[str, dict[str, float]] = {}  # courier -> area -> t requested
        self._mission: dict[str, str | None] = {}
        self._done: dict[str, int] = {}
        self._deadlocks: dict[frozenset[str], dict[str, Any]] = {}
        self._overruns: dict[str, tuple[int, int]] = {}
        self._latency: dict[str, float | None] = {"p50": None, "p99": None}
        self._latency_n = 0
        self._latency_t = -math.inf
        self.t: float | None = None
        self.snapshots: dict[str, Any] | None = None  # the nodes' own reservation snapshots (live only)

    # --- feeding ------------------------------------------------------------------------------------------
    def _courier(self, name: str) -> None:
        if name not in self._done:
            self.couriers.append(name)
            self._done[name] = 0
            self._mission[name] = None
            self._pending[name] = {}

    def feed(self, record: Record) -> None:
        """Account for one record (any type), in t order.

        With ``join_late`` (a live view that may have missed the couriers' first grants), the first state of a
        courier whose grants were never seen first tells the auditor what that state says the courier holds
        (one grant per area), so a courier already in the factory is not reported outside its areas."""
        if isinstance(record, Reservation) and record.kind == "grant":
            self._granted.add(record.courier)
        elif self.join_late and isinstance(record, State) and record.courier not in self._granted:
            self._granted.add(record.courier)
            for area in record.held:
                self.auditor.feed(Reservation("grant", record.t, record.courier, area))
        self.auditor.feed(record)
        if isinstance(record, Header):
            for name in record.couriers:
                self._courier(name)
            return
        self._courier(record.courier)
        self.t = record.t if self.t is None else max(self.t, record.t)
        name = record.courier
        if isinstance(record, State):
            self._states[name] = record
        elif isinstance(record, Request):
            self._pending[name].setdefault(record.area, record.t)
        elif isinstance(record, Reservation | Withdraw):
            if not isinstance(record, Reservation) or record.kind == "grant":
                self._pending[name].pop(record.area, None)
        elif isinstance(record, Mission):
            if record.event == "start":
                self._mission[name] = record.to
            else:
                self._mission[name] = None
                self._done[name] += 1
        elif isinstance(record, Deadlock):
            key = frozenset(record.cycle)
            if record.event == "detected":
                self._deadlocks.setdefault(key, {"cycle": list(record.cycle), "since": record.t,
                                                 "yielder": record.yielder, "reported_by": name})
            else:
                self._deadlocks.pop(key, None)
        elif isinstance(record, Overrun):
            self._overruns[name] = (record.overruns, record.ticks)

    # --- views --------------------------------------------------------------------------------------------
    def _blocked_by(self, name: str, area: str, holders: dict[str, set[str]]) -> list[str]:
        found = set()
        for other in self.geometry.conflicts.neighbours(area):
            found |= holders.get(other, set())
        found.discard(name)
        return sorted(found)

    def wait_for_cycles(self, edges: dict[str, set[str]]) -> list[list[str]]:
        """Elementary cycles of the wait-for graph ``edges`` (courier → couriers it waits for), each once."""
        import networkx as nx

        graph = nx.DiGraph([(a, b) for a, targets in edges.items() for b in targets])
        cycles = []
        for cycle in nx.simple_cycles(graph):
            start = cycle.index(min(cycle))
            cycles.append(cycle[start:] + cycle[:start])
        return sorted(cycles)

    def _metrics(self) -> dict[str, Any]:
        a = self.auditor
        samples = a.latencies_ms
        if len(samples) != self._latency_n and (self.t is None or self.t - self._latency_t >= METRICS_PERIOD):
            p50, p99 = np.percentile(samples, [50, 99])
            self._latency = {"p50": _round(p50, 3), "p99": _round(p99, 3)}
            self._latency_n, self._latency_t = len(samples), self.t or 0.0
        span = 0.0 if a.t_first is None or a.t_last is None else a.t_last - a.t_first
        missions = a.counts["missions_completed"]
        overruns = sum(o for o, _ in self._overruns.values())
        ticks = sum(k for _, k in self._overruns.values())
        return {
            "missions": missions,
            "span_s": _round(span, 3),
            "missions_per_min": _round(60.0 * missions / span, 3) if span > 0 else 0.0,
            "acquire_latency_ms": dict(self._latency, count=len(samples)),
            "longest_wait_s": _round(a.longest_wait, 3),
            "overruns": overruns,
            "ticks": ticks,
            "overrun_fraction": _round(overruns / ticks, 6) if ticks else None,
            "deadlocks_detected": a.counts["deadlocks_detected"],
            "deadlocks_resolved": a.counts["deadlocks_resolved"],
        }

    def _verdict(self) -> dict[str, Any]:
        a = self.auditor
        alarms = []
        for event in a.examples["collisions"]:
            alarms.append(f"collision of {' and '.join(event['couriers'])} at t = {event['t']:.2f} s")
        for event in a.examples["area_violations"]:
            alarms.append(f"area violation: {event['courier']} outside its held areas "
                          f"({', '.join(event.get('held_by_grants', [])) or 'none'}) at t = {event['t']:.2f} s")
        for event in a.examples["reservation_overlaps"]:
            other = event.get("conflicts_with", {})
            alarms.append(f"reservation overlap: {event['courier']} granted {event['area']} while "
                          f"{other.get('courier')} holds {other.get('area')} at t = {event['t']:.2f} s")
        for event in a.examples["stuck"]:
            alarms.append(f"{event['courier']} stuck on its mission to {event.get('mission_to')} "
                          f"since t = {event.get('since', event['t']):.2f} s")
        c = a.counts
        return {
            "clean": a.violations == 0,
            "collisions": c["collisions"], "area_violations": c["area_violations"],
            "reservation_overlaps": c["reservation_overlaps"], "stuck": c["stuck"],
            "colliding_now": sorted(a.colliding()), "violating_now": sorted(a.violating()),
            "alarms": alarms,
        }

    def state(self) -> dict[str, Any]:
        """The JSON of ``/api/state``: couriers, poses, holdings, queues, missions, cycles, metrics, verdict."""
        held = self.auditor.held()
        holders: dict[str, set[str]] = {}
        for name, areas in held.items():
            for area in areas:
                holders.setdefault(area, set()).add(name)
        couriers = {}
        edges: dict[str, set[str]] = {}
        for name in self.couriers:
            state = self._states.get(name)
            waits = sorted(self._pending.get(name, {}))
            blocked = sorted({b for area in waits for b in self._blocked_by(name, area, holders)})
            if blocked:
                edges[name] = set(blocked)
            couriers[name] = {
                "t": None if state is None else state.t,
                "x": None if state is None else [_round(v, 6) for v in state.x],
                "v": None if state is None else [_round(v, 4) for v in state.v],
                "mode": None if state is None else state.mode,
                "area": None if state is None else state.area,
                "held": sorted(held.get(name, ())),
                "waits_for": waits,
                "waiting_since": min(self._pending.get(name, {}).values(), default=None),
                "blocked_by": blocked,
                "mission": self._mission.get(name),
                "missions_done": self._done.get(name, 0),
            }
        cycles = [{"cycle": c, "source": "wait-for graph"} for c in self.wait_for_cycles(edges)]
        for report in self._deadlocks.values():
            cycles.append({**report, "source": "deadlock record"})
        out = {"t": self.t, "couriers": couriers, "cycles": cycles, "metrics": self._metrics(),
               "verdict": self._verdict()}
        if self.snapshots is not None:
            out["reservations"] = self.snapshots
        return out
