"""The run monitor's checks (docs/recording-format.md, "How the monitor checks"): a pure `Auditor` fed records one by
one, so the same code audits a recording (`minifab audit`) and a live run (`minifab monitor`).

Checks, each counted in episodes (a pair or a courier entering the bad condition counts once until it leaves it),
with the first offending events kept as examples:

* ``collisions``: the footprints of two couriers overlap (by more than `AuditSettings.contact_area`). States are
  not synchronised between couriers, so each new state of a courier is compared with the *last* state of every
  other courier, if that one is at most `AuditSettings.sync_window` (10 ms) older or newer, or was standing still
  (then it is held there, even if that courier fell silent); a bounding-circle broad phase (numpy) and a
  separating-axis test leave only touching pairs for the exact overlap (shapely).
* ``area_violations``: a footprint not covered by the union of the areas its courier holds, as given by the grant
  and release records (tolerance `AuditSettings.area_tolerance`). Fast path: all four corners inside one held
  (convex) area; otherwise a prepared shapely union per distinct held set.
* ``reservation_overlaps``: a grant making two couriers hold conflicting areas (interiors intersect, from the
  layout; an area conflicts with itself).
* ``stuck``: a courier on a mission (between ``start`` and ``done``) that stays within `stuck_distance` of one
  point for longer than `stuck_bound` seconds.

The footprint is the rectangle of the layout's ``[courier] footprint`` (width along x, depth along y) rotated by θ
about the reference point (x, y) (layout_geometry; the domains of eqs. 5–7 are built from the same rectangle).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.prepared import prep

from minifab.agents.recording import (
    Deadlock,
    Header,
    Mission,
    Overrun,
    Record,
    Request,
    Reservation,
    Restart,
    State,
    Withdraw,
)
from minifab.layouts.conflicts import layout_conflicts
from minifab.layouts.geometry import footprint_corners, rectangles_separated
from minifab.protocol.conflicts import ConflictRelation


@dataclass(frozen=True)
class AuditSettings:
    """Bounds and tolerances of the checks."""

    stuck_bound: float = 30.0  # s on a mission without moving more than stuck_distance
    stuck_distance: float = 0.005  # m
    sync_window: float = 0.010  # s: states of two couriers at most this far apart are compared
    contact_area: float = 1e-9  # m²: footprints overlapping by more than this collide
    area_tolerance: float = 1e-6  # m: a footprint may stick out of its held areas by this much
    max_examples: int = 10  # first offending events kept per check
    state_gap: float = 0.05  # s: a gap between two states of a courier longer than this is reported
    still_speed: float = 1e-3  # m/s: a courier whose last state is this slow is held there (silent or not)


@dataclass(frozen=True)
class AuditGeometry:
    """What the checks need from a layout: area polygons (convex, ccw), the footprint, the conflict relation."""

    areas: dict[str, tuple[tuple[float, float], ...]]
    footprint: tuple[float, float]
    conflicts: ConflictRelation
    layout_path: str = ""

    @classmethod
    def from_layout(cls, layout: Any) -> AuditGeometry:
        """From a `minifab.layouts.loader.Layout` (its areas' polygons and ``courier.footprint``)."""
        areas = {area.id: tuple(tuple(p) for p in area.polygon) for area in layout.areas}
        return cls(areas, tuple(layout.courier.footprint), layout_conflicts(areas), str(layout.path))


def load_audit_layout(path: Any) -> Any:
    """The layout for the monitor: validated, but without certifying goals (the checks only need geometry)."""
    from minifab.layouts.loader import load_layout

    return load_layout(path, certify_goals=False)


class _ConvexArea:
    """Inward half-planes of a convex ccw polygon, for fast point-in-area tests."""

    __slots__ = ("planes",)

    def __init__(self, points: tuple[tuple[float, float], ...]) -> None:
        planes = []
        n = len(points)
        for i in range(n):
            (px, py), (qx, qy) = points[i], points[(i + 1) % n]
            length = math.hypot(qx - px, qy - py)
            nx, ny = -(qy - py) / length, (qx - px) / length  # inward for ccw
            planes.append((nx, ny, nx * px + ny * py))
        self.planes = tuple(planes)

    def covers(self, corners: list[tuple[float, float]], tolerance: float) -> bool:
        for nx, ny, c in self.planes:
            limit = c - tolerance
            for x, y in corners:
                if nx * x + ny * y < limit:
                    return False
        return True


@dataclass
class _Courier:
    index: int
    state: State | None = None
    corners: list[tuple[float, float]] | None = None
    polygon: Polygon | None = None
    held: set[str] = field(default_factory=set)
    ever_held: bool = False
    first_xy: tuple[float, float] | None = None
    mission: Mission | None = None
    anchor: tuple[float, float, float] | None = None  # x, y, t where it last moved
    stuck: bool = False
    violating: bool = False
    states: int = 0
    max_gap: float = 0.0
    gaps: int = 0
    missions_completed: int = 0
    longest_wait: float = 0.0
    overrun_base: tuple[int, int] = (0, 0)
    overrun_last: tuple[int, int] = (0, 0)

    def footprint(self) -> Polygon:
        if self.polygon is None:
            self.polygon = Polygon(self.corners)
        return self.polygon


def _example(record: Any, **extra: Any) -> dict[str, Any]:
    out = record.as_dict() if hasattr(record, "as_dict") else dict(record)
    out.update(extra)
    return out


def _round(value: float | None, digits: int = 6) -> float | None:
    return None if value is None else round(float(value), digits)


class Auditor:
    """Feed records in (approximately) t order with `feed`; read `summary()` at any time."""

    def __init__(self, geometry: AuditGeometry, settings: AuditSettings | None = None) -> None:
        self.geometry = geometry
        self.settings = settings or AuditSettings()
        self.footprint = (float(geometry.footprint[0]), float(geometry.footprint[1]))
        self._convex = {area_id: _ConvexArea(points) for area_id, points in geometry.areas.items()}
        self._shapes = {area_id: Polygon(points) for area_id, points in geometry.areas.items()}
        self._unions: dict[frozenset[str], Any] = {}
        self._reach = math.hypot(*self.footprint)  # two footprints farther apart than this cannot touch
        self._couriers: dict[str, _Courier] = {}
        self._xy = np.full((0, 2), np.nan)
        self._t = np.full(0, -np.inf)
        self._still = np.zeros(0, dtype=bool)
        self._names: list[str] = []
        self._holders: dict[str, set[str]] = {}
        self._pending: dict[tuple[str, str], float] = {}
        self._colliding: set[frozenset[str]] = set()
        self._overlapping: set[frozenset[tuple[str, str]]] = set()
        self._deadlocks: dict[frozenset[str], tuple[float, set[str]]] = {}
        self.header: Header | None = None
        self.counts: Counter[str] = Counter()
        self.by_type: Counter[str] = Counter()
        self.warnings: Counter[str] = Counter()
        self.examples: dict[str, list[dict[str, Any]]] = {
            "collisions": [], "area_violations": [], "reservation_overlaps": [], "stuck": [],
            "deadlocks": [], "warnings": [],
        }
        self.latencies_ms: list[float] = []
        self.longest_wait = 0.0
        self.longest_wait_example: dict[str, Any] | None = None
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.records = 0

    # --- bookkeeping --------------------------------------------------------------------------------------
    def _courier(self, name: str) -> _Courier:
        courier = self._couriers.get(name)
        if courier is None:
            courier = _Courier(len(self._names))
            self._couriers[name] = courier
            self._names.append(name)
            self._xy = np.vstack([self._xy, [[np.nan, np.nan]]])
            self._t = np.append(self._t, -np.inf)
            self._still = np.append(self._still, False)
        return courier

    def _keep(self, check: str, example: dict[str, Any]) -> None:
        examples = self.examples[check]
        if len(examples) < self.settings.max_examples:
            examples.append(example)

    def _warn(self, kind: str, example: dict[str, Any]) -> None:
        self.warnings[kind] += 1
        if self.warnings[kind] == 1:
            self._keep("warnings", {"warning": kind, **example})

    # --- feeding ------------------------------------------------------------------------------------------
    def feed_all(self, records: Iterable[Record]) -> Auditor:
        for record in records:
            self.feed(record)
        return self

    def feed(self, record: Record) -> None:
        """Account for one record (any type)."""
        self.records += 1
        self.by_type[record.type] += 1
        if isinstance(record, Header):
            self._on_header(record)
            return
        t = record.t
        if self.t_first is None or t < self.t_first:
            self.t_first = t
        if self.t_last is None or t > self.t_last:
            self.t_last = t
        if isinstance(record, State):
            self._on_state(record)
        elif isinstance(record, Reservation):
            if record.kind == "grant":
                self._on_grant(record)
            else:
                self._on_release(record)
        elif isinstance(record, Request):
            self._on_request(record)
        elif isinstance(record, Withdraw):
            self._on_withdraw(record)
        elif isinstance(record, Mission):
            self._on_mission(record)
        elif isinstance(record, Deadlock):
            self._on_deadlock(record)
        elif isinstance(record, Overrun):
            self._on_overrun(record)
        elif isinstance(record, Restart):
            self._courier(record.courier)
            self.counts["restarts"] += 1

    def _on_header(self, header: Header) -> None:
        if self.header is None:
            self.header = header
        for name in header.couriers:
            self._courier(name)
        if tuple(header.footprint) != self.footprint:
            self._warn("footprint_mismatch", {"header_footprint": list(header.footprint),
                                              "layout_footprint": list(self.footprint)})

    # states -------------------------------------------------------------------------------------------------
    def _on_state(self, state: State) -> None:
        courier = self._courier(state.courier)
        previous = courier.state
        if previous is not None and state.t < previous.t:
            self._warn("out_of_order_states", _example(state, previous_t=previous.t))
            return
        if previous is not None:
            gap = state.t - previous.t
            if gap > courier.max_gap:
                courier.max_gap = gap
            if gap > self.settings.state_gap:
                courier.gaps += 1
        courier.states += 1
        x, y, theta = state.x
        courier.state = state
        courier.corners = footprint_corners(x, y, theta, self.footprint)
        courier.polygon = None
        if courier.first_xy is None:
            courier.first_xy = (x, y)
        if set(state.held) != courier.held:
            self.warnings["held_mismatches"] += 1
        self._check_area(state, courier)
        self._check_collisions(state, courier)
        self._check_stuck(state, courier)
        self._xy[courier.index] = (x, y)
        self._t[courier.index] = state.t
        v = state.v
        speed = math.hypot(v[0], v[1]) if len(v) >= 2 else abs(v[0])
        self._still[courier.index] = speed <= self.settings.still_speed

    def _covered(self, courier: _Courier) -> bool:
        tolerance = self.settings.area_tolerance
        corners = courier.corners
        held = courier.held
        for area_id in held:
            convex = self._convex.get(area_id)
            if convex is not None and convex.covers(corners, tolerance):
                return True
        if len(held) < 2:
            return False
        key = frozenset(a for a in held if a in self._shapes)
        union = self._unions.get(key)
        if union is None:
            shape = shapely.union_all([self._shapes[a] for a in key]).buffer(tolerance, join_style="mitre")
            union = self._unions[key] = prep(shape)
        return union.covers(courier.footprint())

    def _check_area(self, state: State, courier: _Courier) -> None:
        if not courier.ever_held:
            fx, fy = courier.first_xy
            if math.hypot(state.x[0] - fx, state.x[1] - fy) <= self.settings.stuck_distance:
                self.counts["states_before_first_grant"] += 1
                return  # not yet in the factory: placed, waiting for its first area
        covered = self._covered(courier)
        if not covered and not courier.violating:
            self.counts["area_violations"] += 1
            self._keep("area_violations", _example(state, held_by_grants=sorted(courier.held),
                                                   footprint=[list(map(_round, c)) for c in courier.corners]))
        courier.violating = not covered

    def _check_collisions(self, state: State, courier: _Courier) -> None:
        if len(self._names) < 2:
            return
        x, y = state.x[0], state.x[1]
        # Comparable: the other's last state is at most sync_window away in t, or it was standing still then
        # (a stopped courier stays where it is even if it falls silent, e.g. its process was killed).
        comparable = (np.abs(self._t - state.t) <= self.settings.sync_window) | self._still
        near = comparable & (np.hypot(self._xy[:, 0] - x, self._xy[:, 1] - y) < self._reach)
        near[courier.index] = False
        me = state.courier
        candidates = set(np.flatnonzero(near).tolist())
        # Pairs in contact are re-examined whenever comparable, so an episode ends once they are apart.
        for pair in [p for p in self._colliding if me in p]:
            (other,) = pair - {me}
            index = self._couriers[other].index
            if comparable[index] and index not in candidates:
                self._colliding.discard(pair)
        for index in candidates:
            name = self._names[index]
            other = self._couriers[name]
            if rectangles_separated(courier.corners, other.corners):
                overlap = 0.0
            else:  # rare: measure the overlap exactly
                overlap = courier.footprint().intersection(other.footprint()).area
            pair = frozenset((me, name))
            if overlap > self.settings.contact_area:
                if pair not in self._colliding:
                    self._colliding.add(pair)
                    self.counts["collisions"] += 1
                    self._keep("collisions", {
                        "t": state.t, "couriers": sorted(pair), "overlap_m2": _round(overlap, 9),
                        "states": {me: state.as_dict(), name: other.state.as_dict()},
                    })
            else:
                self._colliding.discard(pair)

    def _check_stuck(self, state: State, courier: _Courier) -> None:
        x, y = state.x[0], state.x[1]
        anchor = courier.anchor
        if courier.mission is None or anchor is None or (
            math.hypot(x - anchor[0], y - anchor[1]) > self.settings.stuck_distance
        ):
            courier.anchor = (x, y, state.t)
            courier.stuck = False
            return
        if not courier.stuck and state.t - anchor[2] > self.settings.stuck_bound:
            courier.stuck = True
            self.counts["stuck"] += 1
            self._keep("stuck", _example(state, since=anchor[2], mission_to=courier.mission.to,
                                         held_by_grants=sorted(courier.held)))

    # reservations -----------------------------------------------------------------------------------------
    def _on_request(self, request: Request) -> None:
        self._courier(request.courier)
        key = (request.courier, request.area)
        if key in self._pending:
            self.warnings["repeated_requests"] += 1
            return
        self._pending[key] = request.t
        if request.area not in self.geometry.areas:
            self._warn("unknown_areas", request.as_dict())

    def _end_wait(self, record: Reservation | Withdraw) -> float | None:
        started = self._pending.pop((record.courier, record.area), None)
        if started is None:
            return None
        wait = record.t - started
        self._note_wait(record.courier, wait, started, record)
        return wait

    def _note_wait(self, name: str, wait: float, started: float, record: Any) -> None:
        courier = self._courier(name)
        courier.longest_wait = max(courier.longest_wait, wait)
        if wait > self.longest_wait:
            self.longest_wait = wait
            self.longest_wait_example = {"courier": name, "area": record.area, "requested_t": started,
                                         "wait_s": _round(wait), "ended_by": record.type}

    def _on_grant(self, record: Reservation) -> None:
        courier = self._courier(record.courier)
        wait = self._end_wait(record)
        if wait is not None:
            self.latencies_ms.append(1000.0 * wait)
        else:
            self.counts["grants_without_request"] += 1
        if record.area not in self.geometry.areas:
            self._warn("unknown_areas", record.as_dict())
        if record.area in courier.held:
            self.warnings["repeated_grants"] += 1
            return
        me = record.courier
        for area in self.geometry.conflicts.neighbours(record.area):
            for holder in self._holders.get(area, ()):
                if holder == me:
                    continue
                pair = frozenset(((me, record.area), (holder, area)))
                if pair not in self._overlapping:
                    self._overlapping.add(pair)
                    self.counts["reservation_overlaps"] += 1
                    self._keep("reservation_overlaps", _example(record, conflicts_with={
                        "courier": holder, "area": area}))
        courier.held.add(record.area)
        courier.ever_held = True
        self._holders.setdefault(record.area, set()).add(me)
        self._progress_deadlocks(me, record.t)

    def _on_release(self, record: Reservation) -> None:
        courier = self._courier(record.courier)
        if record.area not in courier.held:
            self._warn("releases_of_unheld_areas", record.as_dict())
            return
        courier.held.discard(record.area)
        self._holders[record.area].discard(record.courier)
        mine = (record.courier, record.area)
        self._overlapping = {p for p in self._overlapping if mine not in p}

    def _on_withdraw(self, record: Withdraw) -> None:
        self._courier(record.courier)
        if self._end_wait(record) is None:
            self._warn("withdraws_without_request", record.as_dict())
        self.counts["withdrawn_requests"] += 1

    # missions, deadlocks, overruns ------------------------------------------------------------------------
    def _on_mission(self, record: Mission) -> None:
        courier = self._courier(record.courier)
        if record.event == "start":
            self.counts["missions_started"] += 1
            courier.mission = record
            if courier.state is not None:
                courier.anchor = (courier.state.x[0], courier.state.x[1], record.t)
            courier.stuck = False
            return
        self.counts["missions_completed"] += 1
        courier.missions_completed += 1
        if courier.mission is None or courier.mission.to != record.to:
            self._warn("missions_done_without_start", record.as_dict())
        courier.mission = None
        courier.stuck = False

    def _on_deadlock(self, record: Deadlock) -> None:
        self._courier(record.courier)
        key = frozenset(record.cycle)
        if record.event == "detected":
            if key not in self._deadlocks:
                self._deadlocks[key] = (record.t, set(record.cycle))
                self.counts["deadlocks_detected"] += 1
                self._keep("deadlocks", record.as_dict())
            return
        if self._deadlocks.pop(key, None) is not None:
            self.counts["deadlocks_resolved"] += 1

    def _progress_deadlocks(self, name: str, t: float) -> None:
        """A deadlock is resolved once every courier of its cycle has been granted an area since detection."""
        for key in [k for k, (since, _) in self._deadlocks.items() if name in k and t >= since]:
            waiting = self._deadlocks[key][1]
            waiting.discard(name)
            if not waiting:
                del self._deadlocks[key]
                self.counts["deadlocks_resolved"] += 1

    def _on_overrun(self, record: Overrun) -> None:
        courier = self._courier(record.courier)
        last = courier.overrun_last
        if record.ticks < last[1] or record.overruns < last[0]:  # counters restarted with the process
            courier.overrun_base = (courier.overrun_base[0] + last[0], courier.overrun_base[1] + last[1])
        courier.overrun_last = (record.overruns, record.ticks)

    # --- views --------------------------------------------------------------------------------------------
    def colliding(self) -> set[str]:
        """Couriers currently in contact with another one."""
        return {name for pair in self._colliding for name in pair}

    def violating(self) -> set[str]:
        """Couriers whose footprint is currently outside their held areas."""
        return {name for name, c in self._couriers.items() if c.violating}

    def held(self) -> dict[str, frozenset[str]]:
        return {name: frozenset(c.held) for name, c in self._couriers.items()}

    def poses(self) -> dict[str, tuple[float, float, float]]:
        return {name: c.state.x for name, c in self._couriers.items() if c.state is not None}

    @property
    def violations(self) -> int:
        c = self.counts
        return c["collisions"] + c["area_violations"] + c["reservation_overlaps"] + c["stuck"]

    def progress_line(self) -> str:
        c = self.counts
        t = 0.0 if self.t_last is None else self.t_last
        return (f"t={t:8.2f}s records={self.records} missions={c['missions_completed']} "
                f"collisions={c['collisions']} area_violations={c['area_violations']} "
                f"overlaps={c['reservation_overlaps']} stuck={c['stuck']} "
                f"deadlocks={c['deadlocks_detected']}/{c['deadlocks_resolved']} "
                f"longest_wait={self.longest_wait:.3f}s")

    def summary(self) -> dict[str, Any]:
        """The summary JSON (contract keys first, then details)."""
        c = self.counts
        end = self.t_last if self.t_last is not None else 0.0
        longest_wait = self.longest_wait
        longest_example = self.longest_wait_example
        for (name, area), started in self._pending.items():  # requests still waiting count up to the end
            wait = end - started
            if wait > longest_wait:
                longest_wait = wait
                longest_example = {"courier": name, "area": area, "requested_t": started, "wait_s": _round(wait),
                                   "ended_by": "end of recording"}
        duration = 0.0 if self.t_first is None else end - self.t_first
        if self.latencies_ms:
            p50, p99 = np.percentile(self.latencies_ms, [50, 99])
            latency = {"p50": _round(p50, 3), "p99": _round(p99, 3), "max": _round(max(self.latencies_ms), 3),
                       "count": len(self.latencies_ms)}
        else:
            latency = {"p50": None, "p99": None, "max": None, "count": 0}
        overruns = ticks = 0
        per_courier = {}
        for name, courier in self._couriers.items():
            o = courier.overrun_base[0] + courier.overrun_last[0]
            k = courier.overrun_base[1] + courier.overrun_last[1]
            overruns, ticks = overruns + o, ticks + k
            per_courier[name] = {
                "missions_completed": courier.missions_completed, "states": courier.states,
                "max_state_gap_s": _round(courier.max_gap), "state_gaps": courier.gaps,
                "longest_wait_s": _round(max(courier.longest_wait, max(
                    (end - s for (n, _), s in self._pending.items() if n == name), default=0.0))),
                "overruns": o, "ticks": k, "held_at_end": sorted(courier.held),
            }
        return {
            "clean": self.violations == 0,
            "missions_completed": c["missions_completed"],
            "collisions": c["collisions"],
            "area_violations": c["area_violations"],
            "reservation_overlaps": c["reservation_overlaps"],
            "deadlocks_detected": c["deadlocks_detected"],
            "deadlocks_resolved": c["deadlocks_resolved"],
            "longest_wait_s": _round(longest_wait),
            "acquire_latency_ms": latency,
            "throughput_per_min": _round(60.0 * c["missions_completed"] / duration, 4) if duration > 0 else 0.0,
            "stuck": c["stuck"],
            "violations": self.violations,
            "missions_started": c["missions_started"],
            "duration_s": _round(duration),
            "t_first": _round(self.t_first),
            "t_last": _round(self.t_last),
            "couriers": len(self._couriers),
            "records": self.records,
            "records_by_type": dict(sorted(self.by_type.items())),
            "withdrawn_requests": c["withdrawn_requests"],
            "grants_without_request": c["grants_without_request"],
            "pending_requests_at_end": len(self._pending),
            "deadlocks_open_at_end": len(self._deadlocks),
            "restarts": c["restarts"],
            "states_before_first_grant": c["states_before_first_grant"],
            "overruns": {"overruns": overruns, "ticks": ticks,
                         "fraction": _round(overruns / ticks, 6) if ticks else None},
            "longest_wait": longest_example,
            "warnings": dict(sorted(self.warnings.items())),
            "first_events": {k: v for k, v in self.examples.items() if v},
            "per_courier": per_courier,
            "layout": self.geometry.layout_path,
            "settings": asdict(self.settings),
        }
