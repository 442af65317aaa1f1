"""Virtual-time fleet simulation (`minifab simulate-fleet`, docs/fleet-sim.md): many couriers in one process.

Every courier runs the real `CourierBrain` and a real `ReservationNode` (with a `MemoryStore`); the nodes talk over
`protocol.simnet`'s seeded `SimNetwork` on one `EventLoop` (virtual clock). Motion is the real hybrid controller's,
at the agent's control period, but taken from a `TrajectoryCache` instead of stepping every courier every period:

* a courier at rest (dwelling, waiting for a grant, booting) costs nothing until an event wakes it;
* a moving courier follows a cached `Trajectory` of its leg from its exact entry state; the simulation schedules the
  one event that ends the segment: the hand-over (first step at which the next area is held and the state is in the
  next controller's domain) or the arrival (settling rule; the state is then snapped to the goal at rest);
* a grant arriving after the first step at which the hand-over could have happened ("late") hands over at the next
  step that is a multiple of `FleetConfig.handover_quantum` control periods (10 ms), which bounds the number of
  distinct entry states; on-time grants hand over exactly where the real agent would.

Protocol: by default the real agents' (`runtime.committee`): a committee of 5 voters drawn by `default_committee`,
lazy held and thrifty on (`FleetConfig.voters`, `FleetConfig.node`). Every brain plans with its own node's
`occupancy_view` (`runtime.occupancy_feed.OccupancyFeed`, as a real agent): outside the committee, the views the
committee publishes over the simulated network, never another courier's memory.

Checks: every record (grant/release/request/withdraw/mission/deadlock, and states every 10 ms when
``audit="records"``) goes through the monitor's `Auditor`. For large runs (``audit="fast"``) state records are not
generated; collisions are checked vectorised at every 10 ms sample (bounding boxes, then the exact separating-axis
test), area containment per trajectory segment (every sampled state's margin in the active area's domain ≥ 0 and that
area held by the node throughout), reservation overlaps both from the records (Auditor) and from the nodes.
"""

from __future__ import annotations

import math
import multiprocessing
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from minifab.agents import recording as rec
from minifab.agents.brain.actions import BrainOutput, ReleaseAreas, RequestAreas, WithdrawRequest
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.config import BrainConfig
from minifab.agents.errors import InputError
from minifab.agents.fleet.trajectories import MODE_CODES, Trajectory, TrajectoryCache
from minifab.agents.monitor.auditor import AuditGeometry, Auditor, AuditSettings
from minifab.agents.planning.missions import RandomMissions, StartPlace, courier_ids, start_places
from minifab.agents.planning.planner import RoutePlanner
from minifab.agents.runtime.committee import DEFAULT_LAZY_HELD, DEFAULT_THRIFTY, ProtocolChoice
from minifab.agents.runtime.occupancy_feed import OccupancyFeed
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.geometry import footprint_corners, rectangles_separated
from minifab.layouts.model import Layout
from minifab.protocol.config import DEFAULT_COMMITTEE_SIZE, NodeConfig
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Deadlock, Send
from minifab.protocol.simnet import EventLoop, NetConfig, SimNetwork
from minifab.protocol.store import MemoryStore

#: The simulated network of the fleet: no loss (Zenoh is reliable hop by hop on one machine), loopback-like delays.
FLEET_NET = NetConfig(drop=0.0, duplicate=0.0, delay_min=0.0002, delay_max=0.002)
#: Couriers above which `audit="auto"` stops generating state records (fast vectorised checks instead).
AUTO_RECORD_LIMIT = 8


@dataclass(frozen=True)
class FleetConfig:
    couriers: int
    sim_seconds: float
    seed: int = 0
    control_period: float = 1e-3  # s, the agent's 1 kHz loop
    sample_period: float = 0.01  # s, state records and collision samples (100 Hz)
    handover_quantum: int = 10  # control periods: late hand-overs happen on this grid
    window: float = 1.0  # s of samples checked (and written) at once
    net: NetConfig = FLEET_NET
    # the agents' defaults (`runtime.committee`): lazy held and thrifty on; the committee is ``voters``
    node: NodeConfig = field(default_factory=lambda: NodeConfig(lazy_held=DEFAULT_LAZY_HELD, thrifty=DEFAULT_THRIFTY))
    brain: BrainConfig = field(default_factory=BrainConfig)
    audit: str = "auto"  # "records" | "fast" | "auto"
    wait_bound: float = 60.0  # s: the documented bound on any single wait for a grant
    # the voter committee, as the real agents': K couriers drawn by `default_committee` (default 5, or all when there
    # are at most 5), these couriers (a tuple of ids), or None: every courier votes; see `committee`
    voters: int | tuple[str, ...] | None = DEFAULT_COMMITTEE_SIZE
    progress: Callable[[str], None] | None = None


class _Unit:
    """One simulated courier: its brain, node and where it is."""

    def __init__(self, cid: str, brain: CourierBrain, node: ReservationNode, place: StartPlace) -> None:
        self.id = cid
        self.brain = brain
        self.node = node
        self.place = place
        self.rest = place.pose  # pose when not moving
        self.traj: Trajectory | None = None
        self.t0 = 0  # ms index of the trajectory's step 0
        self.leg = None  # the brain leg the trajectory belongs to
        self.token = 0
        self.pieces: list[tuple] = [(0, None, place.pose, place.area)]  # (start ms, traj, pose, area)
        self.placed = False  # has held its start area
        self.timer_token = 0
        self.timer_at: float | None = None


class FleetSim:
    """Build with a layout and a config, then `run()` → the summary dict (keys of issue 6 first)."""

    def __init__(self, layout: Layout, config: FleetConfig, *, missions=None, places: list[StartPlace] | None = None,
                 sink: Callable[[rec.Record], None] | None = None) -> None:
        if config.couriers < 1 or not config.sim_seconds > 0:
            raise InputError("simulate-fleet: --couriers must be ≥ 1 and --sim-seconds > 0")
        self.layout = layout
        self.config = config
        self.dt = config.control_period
        self.sample_steps = round(config.sample_period / self.dt)
        self.conflicts = conflict_relation(layout)
        self.planner = RoutePlanner(layout)
        self.cache = TrajectoryCache(self.dt)
        self.ids = courier_ids(config.couriers)
        self.missions = missions or RandomMissions(layout, config.seed)
        places = places or start_places(layout, config.couriers, self.conflicts, config.seed)
        if len(places) != config.couriers:
            raise InputError(f"simulate-fleet: {len(places)} start places for {config.couriers} couriers")
        for i, a in enumerate(places):
            for b in places[i + 1:]:
                if self.conflicts.conflicts(a.area, b.area):
                    raise InputError(f"{layout.path}: start places in areas {a.area!r} and {b.area!r} conflict: "
                                     "each courier must hold its start area alone")
        self.loop = EventLoop()
        self.network = SimNetwork(self.loop, random.Random(config.seed), config.net)
        self.sink = sink
        audit = config.audit
        if audit == "auto":
            audit = "records" if (config.couriers <= AUTO_RECORD_LIMIT or sink is not None) else "fast"
        self.audit_states = audit == "records"
        self.geometry = AuditGeometry.from_layout(layout)
        self.auditor = Auditor(self.geometry, AuditSettings(stuck_bound=config.wait_bound))
        self.header = rec.Header(layout=str(layout.path), footprint=tuple(layout.courier.footprint),
                                 couriers=tuple(self.ids), source="simulate-fleet",
                                 extra={"seed": config.seed, "virtual_time": True})
        self._emit(self.header)
        self.units: dict[str, _Unit] = {}
        self.voters = committee(self.ids, config.voters)
        checkers: dict = {}
        for cid, place in zip(self.ids, places, strict=True):
            brain = CourierBrain(layout, cid, self.missions, planner=self.planner, conflicts=self.conflicts,
                                 config=config.brain, controllers=checkers, wait_for_go=True)
            node = ReservationNode(cid, self.ids, self.conflicts, MemoryStore(), config.node, voters=self.voters)
            self.units[cid] = _Unit(cid, brain, node, place)
        # Every brain plans with its own node's occupancy view, as a real agent's (`runtime.occupancy_feed`): a
        # committee voter's own grants and queue, a non-member's as the committee publishes them to it over the
        # simulated network (docs/fleet-sim.md, "Voter committee").
        self.feeds = {cid: OccupancyFeed(unit.node, cid) for cid, unit in self.units.items()}
        for cid, unit in self.units.items():
            unit.brain.occupancy_source = self.feeds[cid].refresh
        self._records: list[tuple[float, int, rec.Record]] = []
        self._seq = 0
        self.node_overlaps = 0
        self.fast_collisions = 0
        self.fast_area_violations = 0
        self.examples: list[dict] = []
        self._colliding: set[tuple[str, str]] = set()
        self.handovers = {"on_time": 0, "late": 0, "at_rest": 0}
        self.window_end = 0.0
        self._held_view: dict[str, set[str]] = {}

    @staticmethod
    def conflicts_of(layout: Layout):
        return conflict_relation(layout)

    # --- plumbing -------------------------------------------------------------------------------------------
    def _emit(self, record: rec.Record) -> None:
        if isinstance(record, rec.Header):
            self.auditor.feed(record)
            if self.sink is not None:
                self.sink(record)
            return
        self._records.append((record.t, self._seq, record))
        self._seq += 1

    def _ms(self, t: float) -> int:
        """The control tick at or after t."""
        return math.ceil(t / self.dt - 1e-9)

    def _execute(self, unit: _Unit, out: BrainOutput) -> None:
        for record in out.records:
            self._emit(record)
        now = self.loop.now
        for action in out.actions:
            if isinstance(action, RequestAreas):
                _, outs = unit.node.request(action.areas, now)
                if unit.node.flush_after_request:  # lazy held: the record is written while the request travels,
                    outs = [*outs, *unit.node.flush(now)]  # as `NodeRunner.submit` does
            elif isinstance(action, ReleaseAreas):
                outs = unit.node.release(action.areas, now)
            elif isinstance(action, WithdrawRequest):
                rid = action.request_id
                pending = unit.node.pending_requests()
                if rid not in pending:
                    rid = next((r for r, a in pending.items() if a == action.areas), None)
                outs = unit.node.withdraw(rid, now) if rid is not None else []
            else:  # pragma: no cover
                raise TypeError(action)
            self._outputs(unit, outs)  # arms the node's timer (only actions change the node here)
        self._motion(unit)

    def _outputs(self, unit: _Unit, outs: list) -> None:
        for item in outs:
            if isinstance(item, Send):
                targets = [p for p in self.ids if p != unit.id] if item.to is None else [item.to]
                for target in targets:
                    self.network.send(unit.id, target, item.data, self._deliver)
                continue
            busy = None
            if isinstance(item, Deadlock):
                busy = self.feeds[unit.id].refresh()
            before = frozenset(unit.node.held)
            self._execute(unit, unit.brain.on_protocol(self.loop.now, item, busy))
            if unit.node.held - before:
                unit.placed = True
                self._check_node_overlap(unit)
        self._arm(unit)

    def _deliver(self, sender: str, to: str, data: bytes) -> None:
        unit = self.units[to]
        self._outputs(unit, unit.node.receive(data, sender, self.loop.now))
        self._check_holding(unit)

    def _arm(self, unit: _Unit) -> None:
        deadline = unit.node.next_deadline()
        if deadline is None or unit.timer_at == deadline:
            return
        unit.timer_token += 1
        token = unit.timer_token
        unit.timer_at = deadline

        def fire() -> None:
            if unit.timer_token != token:
                return
            unit.timer_at = None
            self._outputs(unit, unit.node.tick(self.loop.now))

        self.loop.at(deadline, fire)

    # --- motion ---------------------------------------------------------------------------------------------
    def _motion(self, unit: _Unit) -> None:
        """(Re)schedule the unit's next motion event from the brain's state."""
        brain = unit.brain
        unit.token += 1
        token = unit.token
        now_ms = self._ms(self.loop.now)
        if brain.wake_at is not None:
            self._at_ms(self._ms(brain.wake_at), token, unit, self._wake)
        leg = brain.current_leg
        if leg is None:
            if unit.traj is not None:  # arrived: the segment ended at the goal (snapped)
                unit.traj = None
            return
        if unit.leg is not leg:  # a new plan starts now, from rest (hand-overs are `_handover`'s)
            x, v = unit.rest, (0.0, 0.0, 0.0)
            self._check_piece(unit, now_ms)
            unit.traj = self.cache.get(leg.certificate, x, v)
            unit.t0 = now_ms
            unit.leg = leg
            unit.pieces.append((now_ms, unit.traj, x, leg.area))
            self._check_holding(unit)
        if brain.at_rest:
            if brain.next_area_held:
                self._at_ms(now_ms, token, unit, self._handover_at_rest)
            return
        traj = unit.traj
        end = unit.t0 + traj.steps
        nxt = brain.next_leg
        if nxt is not None and nxt.area in brain.held:
            flags = self.cache.domain_flags(traj, nxt.certificate)
            k_min = max(1, now_ms - unit.t0)
            first = flags.first(1)
            if first is not None:
                if first >= k_min:
                    self._at_ms(unit.t0 + first, token, unit, lambda u, k=first: self._handover(u, k, "on_time"))
                    return
                late = flags.first(k_min, self.config.handover_quantum)
                if late is not None:
                    self._at_ms(unit.t0 + late, token, unit, lambda u, k=late: self._handover(u, k, "late"))
                    return
        self._at_ms(end, token, unit, self._settle)

    def _at_ms(self, ms: int, token: int, unit: _Unit, action) -> None:
        def run() -> None:
            if unit.token == token:
                action(unit)

        self.loop.at(max(ms * self.dt, self.loop.now), run)

    def _handover(self, unit: _Unit, k: int, kind: str) -> None:
        x, v = unit.traj.state(k)
        assert unit.brain.next_area_held
        self.handovers[kind] += 1
        self._check_piece(unit, unit.t0 + k)
        unit.traj = self.cache.get(unit.brain.next_leg.certificate, x, v)
        unit.t0 = unit.t0 + k
        out = unit.brain.hand_over(self.loop.now)
        unit.leg = unit.brain.current_leg
        unit.pieces.append((unit.t0, unit.traj, x, unit.leg.area))
        self._execute(unit, out)

    def _handover_at_rest(self, unit: _Unit) -> None:
        brain = unit.brain
        if not brain.handover_ready(unit.rest, (0.0, 0.0, 0.0)):
            return
        self.handovers["at_rest"] += 1
        now_ms = self._ms(self.loop.now)
        unit.traj = self.cache.get(brain.next_leg.certificate, unit.rest, (0.0, 0.0, 0.0))
        unit.t0 = now_ms
        out = brain.hand_over(self.loop.now)
        unit.leg = brain.current_leg
        unit.pieces.append((now_ms, unit.traj, unit.rest, unit.leg.area))
        self._execute(unit, out)

    def _settle(self, unit: _Unit) -> None:
        now_ms = self._ms(self.loop.now)
        self._check_piece(unit, now_ms)
        goal = unit.brain.current_leg.goal
        unit.rest = goal
        unit.traj = None
        unit.pieces.append((now_ms, None, goal, unit.brain.current_leg.area))
        out = unit.brain.settle(self.loop.now)
        if unit.brain.current_leg is not None and unit.brain.current_leg is unit.leg:
            pass  # waiting at the goal of this leg
        else:
            unit.leg = None
        self._execute(unit, out)

    def _wake(self, unit: _Unit) -> None:
        # The event runs at the control tick at or after wake_at, which may lie a rounding error before it: pass the
        # timer's own time then, or the brain would not fire and the event would be rescheduled forever.
        now, due = self.loop.now, unit.brain.wake_at
        self._execute(unit, unit.brain.wake(due if due is not None and now < due < now + self.dt else now))

    # --- checks ---------------------------------------------------------------------------------------------
    def _check_piece(self, unit: _Unit, end_ms: int) -> None:
        """The trajectory segment ending now stayed in its area's domain (footprint inside the area)."""
        if unit.traj is None:
            return
        k = min(end_ms - unit.t0, unit.traj.steps)
        if k >= 0 and float(np.min(unit.traj.margins[: k + 1])) < -1e-9:
            self.fast_area_violations += 1
            self._example("area_violation", unit, "trajectory left its area's domain")

    def _check_holding(self, unit: _Unit) -> None:
        """The area the courier is in (active controller's, or resting) is held by its node."""
        if not unit.placed or unit.brain.area is None:
            return
        if unit.brain.area not in unit.node.held and unit.brain.phase != "boot":
            self.fast_area_violations += 1
            self._example("area_violation", unit, f"in area {unit.brain.area} not held by the node")

    def _check_node_overlap(self, unit: _Unit) -> None:
        mine = unit.node.held
        for other in self.units.values():
            if other is not unit and self.conflicts.sets_conflict(mine, other.node.held):
                self.node_overlaps += 1
                self._example("reservation_overlap", unit, f"holds {sorted(mine)}, {other.id} holds "
                              f"{sorted(other.node.held)}")

    def _example(self, kind: str, unit: _Unit, message: str) -> None:
        if len(self.examples) < 20:
            self.examples.append({"t": self.loop.now, "kind": kind, "courier": unit.id, "message": message})

    # --- sampling windows -----------------------------------------------------------------------------------
    def _poses(self, unit: _Unit, sample_ms: np.ndarray, details: bool = False):
        """(S, 3) poses at the sample ticks (all ≥ the unit's earliest kept piece), and with ``details`` the
        velocities, mode codes and areas; prunes pieces no later sample can fall in."""
        pieces = unit.pieces
        out = np.empty((len(sample_ms), 3))
        vel = np.zeros((len(sample_ms), 3)) if details else None
        modes = np.full(len(sample_ms), MODE_CODES.index("s"), dtype=np.int8) if details else None
        areas: list[str | None] = [None] * len(sample_ms) if details else []
        starts = np.array([p[0] for p in pieces])
        which = np.searchsorted(starts, sample_ms, side="right") - 1
        for index in np.unique(which):
            start, traj, pose, area = pieces[index]
            mask = which == index
            if traj is None:
                out[mask] = pose
            else:
                k = np.minimum(sample_ms[mask] - start, traj.steps)
                out[mask] = traj.x[k]
                if details:
                    vel[mask] = traj.v[k]
                    modes[mask] = traj.modes[k]
            if details:
                for j in np.flatnonzero(mask):
                    areas[j] = area
        keep = int(which[-1]) if len(which) else 0
        if keep > 0:
            del pieces[:keep]
        return out, vel, modes, areas

    def _window(self, end: float) -> None:
        """Process samples in [previous end, end): states (records) or fast collision checks; flush records."""
        start_ms = self._ms(self.window_end)
        end_ms = self._ms(end)
        step = self.sample_steps
        first = -(-start_ms // step) * step
        sample_ms = np.arange(first, end_ms, step)
        self.window_end = end
        units = list(self.units.values())
        details = [self._poses(u, sample_ms, self.audit_states) for u in units] if len(sample_ms) else []
        if details and not self.audit_states:
            self._fast_collisions(units, np.stack([d[0] for d in details]), sample_ms)
        events = [r for r in self._records if r[0] < end]
        self._records = [r for r in self._records if r[0] >= end]
        if not (self.audit_states and details):
            events.sort(key=lambda item: (item[0], item[1]))
            for _, _, record in events:
                self._feed(record)
            return
        merged = [(t, s, -1, -1, r) for t, s, r in events]
        merged += [(float(ms * self.dt), -1, i, j, None) for i in range(len(units)) for j, ms in enumerate(sample_ms)]
        merged.sort(key=lambda item: (item[0], item[1]))
        held = self._held_view
        for t, _, i, j, record in merged:
            if record is None:
                unit = units[i]
                poses, vel, modes, areas = details[i]
                x, v = poses[j], vel[j]
                record = rec.State(t, unit.id, (float(x[0]), float(x[1]), float(x[2])),
                                   (float(v[0]), float(v[1]), float(v[2])), MODE_CODES[int(modes[j])], areas[j],
                                   tuple(sorted(held.get(unit.id, ()))))
            elif isinstance(record, rec.Reservation):
                areas_held = held.setdefault(record.courier, set())
                (areas_held.add if record.kind == "grant" else areas_held.discard)(record.area)
            self._feed(record)

    def _feed(self, record: rec.Record) -> None:
        self.auditor.feed(record)
        if self.sink is not None:
            self.sink(record)

    def _fast_collisions(self, units: list[_Unit], poses: np.ndarray, sample_ms: np.ndarray) -> None:
        w, d = self.layout.courier.footprint
        theta = np.abs(poses[:, :, 2])
        c, s = np.cos(theta), np.sin(theta)
        hx = 0.5 * w * c + 0.5 * d * s
        hy = 0.5 * w * s + 0.5 * d * c
        dx = np.abs(poses[:, None, :, 0] - poses[None, :, :, 0])
        dy = np.abs(poses[:, None, :, 1] - poses[None, :, :, 1])
        touch = (dx < hx[:, None] + hx[None, :] - 1e-12) & (dy < hy[:, None] + hy[None, :] - 1e-12)
        n = len(units)
        touch[np.arange(n), np.arange(n)] = False
        hits = np.argwhere(touch)
        now_colliding: set[tuple[str, str]] = set()
        for i, j, k in hits:
            if i >= j:
                continue
            a = footprint_corners(*poses[i, k], (w, d))
            b = footprint_corners(*poses[j, k], (w, d))
            if rectangles_separated(a, b):
                continue
            pair = (units[i].id, units[j].id)
            now_colliding.add(pair)
            if pair not in self._colliding:
                self.fast_collisions += 1
                if len(self.examples) < 20:
                    self.examples.append({"t": float(sample_ms[k] * self.dt), "kind": "collision",
                                          "couriers": list(pair)})
        self._colliding = now_colliding

    # --- run ------------------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        wall = time.perf_counter()
        for unit in self.units.values():
            self._outputs(unit, unit.node.start(0.0))
        for unit in self.units.values():
            place = unit.place
            self._execute(unit, unit.brain.start(0.0, place.pose, (0.0, 0.0, 0.0), unit.node.held,
                                                 station=place.station, area=place.area))
        # Seat the whole fleet (every start area held) before any mission starts.
        t = 0.0
        while any(u.brain.phase == "boot" for u in self.units.values()):
            t += 0.01
            if t > 10.0:
                raise InputError(f"{self.layout.path}: the fleet could not be seated within 10 s")
            self.loop.run_until(t)
        for unit in self.units.values():
            self._execute(unit, unit.brain.go(self.loop.now))
        end = self.config.sim_seconds
        while t < end:
            t = min(end, t + self.config.window)
            self.loop.run_until(t)
            self._window(t)
            if self.config.progress is not None:
                self.config.progress(self.auditor.progress_line())
        return self.summary(time.perf_counter() - wall)

    def summary(self, wall: float) -> dict[str, Any]:
        audit = self.auditor.summary()
        out = {key: audit[key] for key in (
            "missions_completed", "collisions", "area_violations", "reservation_overlaps", "deadlocks_detected",
            "deadlocks_resolved", "longest_wait_s", "acquire_latency_ms", "throughput_per_min")}
        duration = self.config.sim_seconds
        out["throughput_per_min"] = round(60.0 * out["missions_completed"] / duration, 4)
        if not self.audit_states:
            out["collisions"] = self.fast_collisions
            out["area_violations"] = self.fast_area_violations
        out["reservation_overlaps"] = max(out["reservation_overlaps"], self.node_overlaps)
        stats = [u.brain.stats for u in self.units.values()]
        out.update({
            "couriers": self.config.couriers,
            "sim_seconds": duration,
            "seed": self.config.seed,
            "layout": str(self.layout.path),
            "wait_bound_s": self.config.wait_bound,
            "voters": list(self.units[self.ids[0]].node.voters),
            "audit": "records" if self.audit_states else "fast",
            "wall_seconds": round(wall, 3),
            "cache": self.cache.stats(),
            "handovers": dict(self.handovers),
            "brain": {key: sum(s[key] for s in stats) for key in ("handovers", "stops", "deadlocks", "yields",
                                                                  "reroutes", "retreats", "backoffs", "holds",
                                                                  "avoided", "give_way", "make_way", "impatient",
                                                                  "parks")},
            "longest_stop_s": round(max(s["longest_stop_s"] for s in stats), 6),
            "events": self.loop.events,
            "messages_delivered": self.network.delivered,
            "occupancy": {group: {key: sum(f.stats[key] for c, f in self.feeds.items() if c in members)
                                  for key in ("updates", "nonempty")} for group, members in (
                ("voters", set(self.units[self.ids[0]].node.voters)),
                ("non_members", {c for c, u in self.units.items() if not u.node.is_voter}))},
            "checks": {"node_reservation_overlaps": self.node_overlaps, "fast_collisions": self.fast_collisions,
                       "fast_area_violations": self.fast_area_violations, "examples": self.examples},
            "auditor": {k: audit[k] for k in ("stuck", "missions_started", "withdrawn_requests",
                                              "pending_requests_at_end", "deadlocks_open_at_end", "warnings",
                                              "longest_wait", "records")},
        })
        return out


def committee(ids: list[str], voters: int | tuple[str, ...] | None) -> tuple[str, ...] | None:
    """The voter committee of a fleet, exactly as the real agents resolve it (`runtime.committee.ProtocolChoice`):
    ``voters`` K couriers by `default_committee` (spread over the sorted roster; ``None`` when K ≥ N), or these
    couriers (a tuple of ids), or ``None``: every courier votes."""
    if isinstance(voters, tuple):
        return ProtocolChoice(voters=voters).committee(ids)
    return ProtocolChoice(committee_size=voters).committee(ids)


def simulate_fleet(layout: Layout, config: FleetConfig, **kwargs) -> dict[str, Any]:
    return FleetSim(layout, config, **kwargs).run()


def _simulate_file(task: tuple[Path, FleetConfig]) -> dict[str, Any]:
    from minifab.layouts.loader import load_layout

    path, config = task
    return FleetSim(load_layout(path), config).run()


def simulate_fleets(tasks: Sequence[tuple[Path, FleetConfig]], jobs: int = 1) -> list[dict[str, Any]]:
    """The summaries of `FleetSim(load_layout(path), config).run()` for every ``(path, config)`` of ``tasks``, in
    task order; ``jobs`` > 1: in that many spawned worker processes (a run depends only on its layout and config)."""
    if jobs <= 1 or len(tasks) < 2:
        return [_simulate_file(task) for task in tasks]
    with multiprocessing.get_context("spawn").Pool(min(jobs, len(tasks))) as pool:
        return pool.map(_simulate_file, tasks, chunksize=1)
