"""`CourierBrain`: a courier's decision logic, sans-I/O (docs/fleet-sim.md, issue 6 "The courier agent").

Theory of operation
===================

Inputs are the time, the sensed state and the reservation protocol's outputs; outputs (`BrainOutput`,
`minifab.agents.brain.actions`) are the control command of the step, protocol actions and recording records. The
same object runs in the real-time agent (`step` every control period) and in the virtual-time fleet simulation
(which calls the event methods `hand_over`, `settle`, `wake` at the instants `step` would have taken them, from
cached trajectories). Nothing here waits; every random choice draws from the courier's own seeded ``rng``.

The brain is three small machines around one courier, plus the liveness rules it consults:

1. **Phases** (`Phase`, ``phase``). ``*`` is `_begin_mission`: travel to the next mission's station, else idle
   (driving to a parking station, or stepping aside while idle, is ``travel`` with ``parking`` set).

   ======  =============================================  ==================================  ====================
   phase   meaning                                        event                               next phase
   ======  =============================================  ==================================  ====================
   boot    start area requested, not held yet             Granted: the start area is held     seated (`go` wanted)
                                                                                              or ``*``
   seated  start area held, waiting for `go`              `go`                                ``*``
   travel  following ``plan`` (a mission, a parking       `settle` at the plan's last goal:
           drive, a retreat); ``plan`` None: pausing        a mission's station               dwell, or ``*``
           after a retreat                                  parking drive / make-way          idle
                                                            a retreat                         travel, plan None
                                                          wake REPLAN (pause over)            travel (`_resume`)
   dwell   at the station until the dwell ends            wake DWELL                          ``*``
   idle    no mission left                                wake IDLE, somebody waits near it   travel (make way)
   ======  =============================================  ==================================  ====================

   `start` enters ``boot`` (start area not held), or ``seated`` / ``*`` (restart inside a held area: the other
   held areas are released, the footprint being inside that one).

2. **The leg in travel** (``leg``, ``at_rest``, ``pending``). Reserve ahead: on entering leg i (area A_i) request
   A_{i+1}. Leg i's controller drives to the transition goal A_i → A_{i+1}, which lies in A_{i+1}'s domain;
   without the grant the courier stops there (braking to its goal is the controller's own behaviour) and waits
   inside A_i, which it holds. Hand over (sequential composition, Burridge–Rizzi–Koditschek) only when A_{i+1} is
   held **and** the state lies in A_{i+1}'s controller domain (`handover_ready`); then release A_i at once: the new
   controller's invariance keeps the footprint inside A_{i+1}. At rest short of the last goal the courier is
   waiting for ``pending`` (PATIENCE wakes), holding back (HOLD wakes), yielding (withdrew for a wait-for cycle:
   it escapes once at rest) or backing off (RETRY wakes). With the block reservation (`BrainConfig.blocks`,
   `minifab.agents.brain.blocks`) the request for A_{i+1} is one atomic request for a block (``pending_block``).

3. **One wake-up slot** (`Timers.wake_at`, `Wake`): the courier waits for one timer at a time; arming replaces.

   ========  =========================================  ===========================================
   kind      armed by                                   on firing (if still relevant)
   ========  =========================================  ===========================================
   DWELL     arrival at a station with a dwell          the next mission (`_begin_mission`)
   REPLAN    rest after a retreat; `Liveness.resume`    `_resume`: go on, make way, or look again
   RETRY     a refusal; a back-off after yielding       request the start area / the next area again
   PATIENCE  a wait at rest begins; every check         `_impatient`: cycle check, then patience
   HOLD      holding back at rest                       `_hold_check`: make room, or ask the policy again
   IDLE      going idle; every idle check               `_make_way`
   ========  =========================================  ===========================================

Whether and what to request when the plan needs its next area (hold back, blocks, close no wait-for cycle,
re-route) is the coordination policy's decision (`minifab.agents.brain.policy`), which the brain executes. The
liveness rules (deadlock breakers, patience, retreats and make-way, hold-back, parking) are `Liveness`'s
(`minifab.agents.brain.liveness`, over the pure wait-for analysis of `minifab.agents.brain.waitfor`): it owns what
the courier knows of the others (`Occupancy`, from ``occupancy_source`` when the runtime sets one, or with a
protocol `Deadlock`) and the state of its waits, and answers with decisions the brain executes.

Time stamps are monotonic (`_now`): a runtime may pass times a rounding error out of order. The leg controller
comes from ``controller_factory`` (certificate → controller; default a `HybridController` with
``control_period``), the hand-over test from ``controllers`` (id(certificate) → domain checker); the planar plant
passes its own (`minifab.agents.brain.plant`). The control step never waits: `step` only reads the brain's state
and returns actions for the runtime to send.
"""

from __future__ import annotations

import enum
import math
import random
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

from minifab.agents import recording as rec
from minifab.agents.brain import blocks, policy
from minifab.agents.brain.actions import HOLD, BrainOutput, Command, MissionSource, ReleaseAreas
from minifab.agents.brain.config import DEFAULT_CONFIG, BrainConfig
from minifab.agents.brain.liveness import Go, Here, Liveness
from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.errors import InputError
from minifab.agents.planning.planner import Leg, Plan, RoutePlanner
from minifab.control.certify import Certificate
from minifab.control.chain import settled
from minifab.control.hybrid import HybridController
from minifab.layouts.model import Layout
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.outputs import Deadlock, Granted, Refused, Released

__all__ = ["ControllerFactory", "CourierBrain", "DomainChecker", "LegController", "Phase", "Timers", "Wake"]


class Phase(enum.StrEnum):
    """The brain's phase (see the module docstring). A `str`: the runtime posts it and compares it to strings."""

    BOOT = "boot"
    SEATED = "seated"
    TRAVEL = "travel"
    DWELL = "dwell"
    IDLE = "idle"


class Wake(enum.Enum):
    """What the one wake-up slot is armed for (see the module docstring)."""

    DWELL = "dwell"
    REPLAN = "replan"
    RETRY = "retry"
    PATIENCE = "patience"
    HOLD = "hold"
    IDLE = "idle"


class LegController(Protocol):
    """A leg's controller (`HybridController`, or the plant's `SampledDataGuard` around one)."""

    certificate: Certificate

    def step(self, x, v) -> Any: ...  # a control with ``u`` and ``mode``


class DomainChecker(Protocol):
    """The hand-over test of the next leg's controller (`HybridController.in_domain`, `PlantDomainChecker`)."""

    def in_domain(self, x, v) -> bool: ...


ControllerFactory = Callable[[Certificate], LegController]


@dataclass(slots=True)
class Timers:
    """The brain's own instants (s, on the runtime's clock), each with its invariant; the liveness rules keep
    theirs (`Liveness`: patience, pause after a retreat, holding back). None: not running."""

    # The latest time seen; every record is stamped with it (`CourierBrain._now`). Never decreases.
    latest: float = -math.inf
    # The one wake-up slot: ``wake_kind is None`` exactly when ``wake_at is None``. Arming replaces what was armed
    # (one timer at a time); it is emptied when it fires (`take_wake`).
    wake_at: float | None = None
    wake_kind: Wake | None = None
    # When the current request (``pending``) was made: with the cycle, the key of a reported deadlock. Kept after.
    pending_since: float = 0.0
    # When the courier came to rest short of its plan's last goal (a stop); None while none is open. Closed into
    # ``longest_stop_s`` when it moves on (`CourierBrain._end_stop`).
    stop_since: float | None = None
    # Start of the open mission (for ``longest_mission_s``); None when none is open.
    mission_since: float | None = None

    def arm(self, when: float, kind: Wake) -> None:
        """Arm the wake-up slot (replacing what it held)."""
        self.wake_at, self.wake_kind = when, kind

    def take_wake(self) -> Wake | None:
        """Empty the wake-up slot; what it was armed for."""
        kind, self.wake_at, self.wake_kind = self.wake_kind, None, None
        return kind


class CourierBrain:
    """Mission executor and reservation logic of courier ``courier_id`` on ``layout`` (see the module docstring).

    ``controller_factory``: certificate → the leg's controller (default: `HybridController` with
    ``control_period``, None: no dead-beat caps; give one or the other). ``controllers``: id(certificate) → the
    hand-over domain checker (may be shared between brains; filled with bare `HybridController`s on demand).
    """

    def __init__(self, layout: Layout, courier_id: str, missions: MissionSource, *,
                 planner: RoutePlanner | None = None, conflicts: ConflictRelation | None = None,
                 config: BrainConfig = DEFAULT_CONFIG, controllers: dict[int, DomainChecker] | None = None,
                 wait_for_go: bool = False, control_period: float | None = None,
                 controller_factory: ControllerFactory | None = None) -> None:
        from minifab.layouts.conflicts import conflict_relation

        if controller_factory is not None and control_period is not None:
            raise TypeError("CourierBrain: give control_period or controller_factory, not both")
        self.layout = layout
        self.id = courier_id
        self.missions = missions
        self.planner = planner or RoutePlanner(layout)
        self.conflicts = conflicts or conflict_relation(layout)
        self.config = config
        self.rng = random.Random(zlib.crc32(courier_id.encode()))
        self._domain_checkers = controllers if controllers is not None else {}  # id(cert) -> DomainChecker
        self.control_period = control_period  # the default controllers' period: dead-beat caps (None: bare)
        self.controller_factory: ControllerFactory = controller_factory or partial(
            HybridController, control_period=control_period)
        self.wait_for_go = wait_for_go  # once seated (start area held), wait for `go` before the first mission
        self.times = Timers()
        self.liveness = Liveness(courier_id, layout, self.planner, self.conflicts, config)
        # --- the phase machine and the leg ----------------------------------------------------------------------
        self.phase = Phase.BOOT
        self.held: set[str] = set()
        self.area: str | None = None  # the area whose controller is active (or where it rests)
        self.pose: tuple[float, float, float] | None = None  # last rest pose
        self.station: str | None = None  # the station it is at (after arrival), else None
        self.target: str | None = None  # mission target station
        self.plan: Plan | None = None  # None outside travel, and while pausing after a retreat
        self.leg = 0
        self.at_rest = True
        self.parking = False  # driving to its parking station, or stepping aside while idle (no mission)
        self.pending: str | None = None  # area requested, not yet granted (the first of ``pending_block``)
        self.pending_block: frozenset[str] = frozenset()  # every area of the pending request (one atomic request)
        self.yielding = False  # withdrew for a deadlock: escape once at rest
        self.controller: LegController | None = None  # the active leg's (kept holding the last goal after it)
        self._deadlock_cycles: dict[str, tuple[str, ...]] = {}  # yielded request area -> cycle, until granted
        self.stats = {"missions": 0, "handovers": 0, "stops": 0, "deadlocks": 0, "yields": 0, "reroutes": 0,
                      "retreats": 0, "backoffs": 0, "impatient": 0, "parks": 0, "make_way": 0, "holds": 0,
                      "give_way": 0, "avoided": 0, "longest_stop_s": 0.0, "longest_mission_s": 0.0}

    # --- queries (also used by the fleet simulation) --------------------------------------------------------
    @property
    def occupancy_source(self) -> Callable[[], Occupancy] | None:
        """Optional ``() -> Occupancy`` set by the runtime: fresh knowledge of the others for planning decisions."""
        return self.liveness.source

    @occupancy_source.setter
    def occupancy_source(self, source: Callable[[], Occupancy] | None) -> None:
        self.liveness.source = source

    @property
    def park_station(self) -> str | None:
        return self.liveness.park_station

    @property
    def wake_at(self) -> float | None:
        """When the wake-up slot fires (None: not armed)."""
        return self.times.wake_at

    @property
    def pending_since(self) -> float:
        return self.times.pending_since

    @property
    def mission_since(self) -> float | None:
        return self.times.mission_since

    @property
    def current_leg(self) -> Leg | None:
        return self.plan.legs[self.leg] if self.plan is not None and self.phase == Phase.TRAVEL else None

    @property
    def next_leg(self) -> Leg | None:
        if self.plan is None or self.phase != Phase.TRAVEL or self.leg + 1 >= len(self.plan.legs):
            return None
        return self.plan.legs[self.leg + 1]

    @property
    def next_area_held(self) -> bool:
        nxt = self.next_leg
        return nxt is not None and nxt.area in self.held

    def domain_checker(self, leg: Leg) -> DomainChecker:
        key = id(leg.certificate)
        checker = self._domain_checkers.get(key)
        if checker is None:
            checker = self._domain_checkers[key] = HybridController(leg.certificate)
        return checker

    def handover_ready(self, x, v) -> bool:
        """The next area is held and the state lies in its controller's domain."""
        nxt = self.next_leg
        return nxt is not None and nxt.area in self.held and self.domain_checker(nxt).in_domain(x, v)

    # --- start and restart ----------------------------------------------------------------------------------
    def start(self, t: float, x, v, held: Iterable[str] = (), target: str | None = None,
              station: str | None = None, area: str | None = None) -> BrainOutput:
        """(Re)start at sensed state (x, ẋ) with the node's persisted holdings ``held``; ``target``: a mission to
        resume (else the mission source decides); ``station``: the station the courier stands at, if any;
        ``area``: the area to start in when x lies in several domains (else a held one, else the widest)."""
        t = self._now(t)
        out = BrainOutput(HOLD)
        self.held = set(held)
        x = (float(x[0]), float(x[1]), float(x[2]))
        if math.sqrt(sum(c * c for c in v)) > self.config.rest_speed:
            raise InputError(f"courier {self.id}: start at speed {tuple(v)}: the plant must be at rest")
        inside = self._areas_containing(x)
        if not inside:
            raise InputError(f"courier {self.id}: pose {list(x)} lies in no area's controller domain")
        if area is not None and area in inside:
            inside.remove(area)
            inside.insert(0, area)
        held_inside = [a for a in inside if a in self.held]
        self.area = held_inside[0] if held_inside else inside[0]
        self.pose = x
        self.station = station
        self.target = target
        if held_inside:
            extra = self.held - {self.area}
            if extra:
                out.extend(self._release(t, extra))
            out.extend(self._seated(t))
        else:
            self.phase = Phase.BOOT
            out.extend(self._request(t, self.area))
        return out

    def _seated(self, t: float) -> BrainOutput:
        if self.wait_for_go:
            self.phase = Phase.SEATED
            return BrainOutput()
        return self._begin_mission(t)

    def go(self, t: float) -> BrainOutput:
        """Start the missions of a courier created with ``wait_for_go`` (e.g. once the whole fleet is seated:
        a courier physically in an area it does not hold yet must not have that area granted to another)."""
        t = self._now(t)
        self.wait_for_go = False
        if self.phase == Phase.SEATED:
            return self._begin_mission(t)
        return BrainOutput()

    def _areas_containing(self, x) -> list[str]:
        """Areas whose controller domain holds pose x, largest margin first (the footprint is inside them)."""
        found = []
        for area in self.layout.areas:
            margin = area.domain.margin(x)
            if margin >= 0.0:
                found.append((-margin, area.id))
        return [a for _, a in sorted(found)]

    # --- protocol outputs ----------------------------------------------------------------------------------
    def on_protocol(self, t: float, item, occupancy: Occupancy | None = None) -> BrainOutput:
        """Feed one of the node's outputs (Granted/Refused/Released/Deadlock; `Send` is the runtime's);
        ``occupancy`` (with a Deadlock: `occupancy_from_snapshot` of the node) is used to re-route."""
        t = self._now(t)
        if occupancy is not None:
            self.liveness.occupancy = occupancy
        out = BrainOutput()
        if isinstance(item, Granted):
            new = set(item.areas) - self.held
            self.held |= set(item.areas)
            for area in sorted(new):
                out.records.append(rec.grant(t, self.id, area))
            if self.pending is not None and self.pending in item.areas:
                self.pending, self.pending_block = None, frozenset()
                for area, cycle in list(self._deadlock_cycles.items()):
                    out.records.append(rec.Deadlock(t, self.id, "resolved", cycle, self.id))
                    del self._deadlock_cycles[area]
            if self.phase == Phase.BOOT and self.area in self.held:
                out.extend(self._seated(t))
        elif isinstance(item, Refused):
            if self.pending is not None and self.pending in item.areas:
                block, self.pending, self.pending_block = self.pending_block or item.areas, None, frozenset()
                if item.reason != "withdrawn":
                    out.records.extend(rec.Withdraw(t, self.id, area, item.reason) for area in sorted(block))
                    self.times.arm(t + self.rng.uniform(*self.config.backoff), Wake.RETRY)
        elif isinstance(item, Released):
            self.held -= set(item.areas)
        elif isinstance(item, Deadlock):
            out.extend(self._on_deadlock(t, item))
        return out

    def _on_deadlock(self, t: float, item: Deadlock) -> BrainOutput:
        out = BrainOutput()
        self.stats["deadlocks"] += 1
        cycle = tuple(item.cycle)
        out.records.append(rec.Deadlock(t, self.id, "detected", cycle, item.yielder))
        if self.pending is None or self.phase != Phase.TRAVEL:
            return out
        if not self.liveness.on_report(self._here(), self.times.pending_since, cycle, item.yielder):
            return out
        rid = item.request_id if item.yielder == self.id else None
        return out.extend(self._yield(t, cycle, rid))

    def _yield(self, t: float, cycle: tuple[str, ...], rid: str | None) -> BrainOutput:
        """Withdraw the pending request for a wait-for cycle; once at rest re-route, retreat or back off."""
        area, block = self.pending, self.pending_block or frozenset({self.pending})
        self.stats["yields"] += 1
        out = blocks.withdraw(t, self.id, block, "deadlock: yield", rid)
        self._deadlock_cycles[area] = cycle
        self.pending, self.pending_block = None, frozenset()
        self.yielding = True
        self.liveness.yielded()
        if self.at_rest:
            out.extend(self._resolve(t))
        return out

    # --- events (called by `step`, or by the fleet simulation at the same instants) ------------------------
    def hand_over(self, t: float) -> BrainOutput:
        """Leg i+1's controller takes over (held, in domain): release A_i, request A_{i+2}."""
        t = self._now(t)
        out = BrainOutput()
        left = self.plan.legs[self.leg].area
        self.leg += 1
        self.controller = None
        self.area = self.plan.legs[self.leg].area
        self.stats["handovers"] += 1
        self._end_stop(t)
        self.at_rest = False
        if left != self.area and left in self.held:
            out.extend(self._release(t, {left}))
        out.extend(self._reserve_ahead(t))
        return out

    def settle(self, t: float) -> BrainOutput:
        """Settled at the active leg's goal (the fleet simulation snaps the state to the goal at rest)."""
        t = self._now(t)
        out = BrainOutput()
        leg = self.current_leg
        times = self.times
        if leg is None or self.at_rest:
            return out
        self.at_rest = True
        self.pose = leg.goal
        if self.leg + 1 < len(self.plan.legs):
            times.stop_since = t
            self.stats["stops"] += 1
            if self.yielding:
                out.extend(self._resolve(t))
            elif self.pending is not None:
                self._start_wait(t)
            elif self.liveness.holding and times.wake_at is None:
                times.arm(t + self.rng.uniform(*self.config.check), Wake.HOLD)
            return out
        plan = self.plan
        self.plan = None
        if self.parking:  # at its parking station, or out of another courier's way: idle again
            self.parking = False
            self.station = plan.target if plan.kind == "mission" else None
            self.target = None
            self.phase = Phase.IDLE
            self._idle_watch(t)
            return out
        if plan.kind == "retreat":  # let the others pass, then plan the mission again from here
            self.target = plan.target
            times.arm(self.liveness.pause(t, self.rng), Wake.REPLAN)
            return out
        out.records.append(rec.Mission(t, self.id, "done", plan.target))
        self.stats["missions"] += 1
        if times.mission_since is not None:
            self.stats["longest_mission_s"] = max(self.stats["longest_mission_s"], t - times.mission_since)
            times.mission_since = None
        self.station = plan.target
        self.target = None
        dwell = self.layout.station(plan.target).dwell
        self.phase = Phase.DWELL
        if dwell > 0:
            times.arm(t + dwell, Wake.DWELL)
        else:
            out.extend(self._begin_mission(t))
        return out

    def wake(self, t: float) -> BrainOutput:
        """The wake-up slot fires (if due): end of a dwell, a retry, a check while waiting, holding back or idle."""
        t = self._now(t)
        out = BrainOutput()
        if self.times.wake_at is None or t < self.times.wake_at:
            return out
        kind = self.times.take_wake()
        phase = self.phase
        if kind is Wake.DWELL and phase == Phase.DWELL:
            out.extend(self._begin_mission(t))
        elif kind is Wake.REPLAN and phase == Phase.TRAVEL and self.plan is None:
            out.extend(self._resume(t))
        elif kind is Wake.RETRY:
            if phase == Phase.BOOT and self.pending is None:
                out.extend(self._request(t, self.area))
            elif phase == Phase.TRAVEL and self.pending is None:
                out.extend(self._reserve_ahead(t))
        elif kind is Wake.PATIENCE:
            out.extend(self._impatient(t))
        elif kind is Wake.HOLD:
            if phase == Phase.TRAVEL and self.pending is None and self.at_rest and self.plan is not None:
                out.extend(self._hold_check(t))
        elif kind is Wake.IDLE and phase == Phase.IDLE:
            out.extend(self._make_way(t))
        return out

    # --- the real-time control step --------------------------------------------------------------------------
    def step(self, t: float, x, v) -> BrainOutput:
        """One control period: timers, hand-over, settling, then the active controller's command."""
        t = self._now(t)
        out = BrainOutput()
        if self.times.wake_at is not None and t >= self.times.wake_at:
            out.extend(self.wake(t))
        if self.phase == Phase.TRAVEL:
            if self.handover_ready(x, v):
                out.extend(self.hand_over(t))
            elif not self.at_rest and settled(x, v, self.current_leg.goal):
                out.extend(self.settle(t))
        leg = self.current_leg
        if leg is not None and (self.controller is None or self.controller.certificate is not leg.certificate):
            self.controller = self.controller_factory(leg.certificate)
        if self.controller is not None:  # travelling, or holding the last goal while dwelling
            control = self.controller.step(x, v)
            out.command = Command(control.u, control.mode)
        else:
            out.command = HOLD
        return out

    # --- records ---------------------------------------------------------------------------------------------
    def state_record(self, t: float, x, v, mode: str) -> rec.State:
        return rec.State(t, self.id, (float(x[0]), float(x[1]), float(x[2])), tuple(float(c) for c in v), mode,
                         self.area, tuple(sorted(self.held)))

    # --- internals: time, requests, plans ----------------------------------------------------------------------
    def _now(self, t: float) -> float:
        """``t``, or the latest time already seen if that is later: a runtime may hand the brain times a rounding
        error apart out of order (the fleet simulation wakes a timer at its own time, a hair after the event loop's
        clock that stamps the grant it causes); records stay causal (a request never after its own grant)."""
        if t > self.times.latest:
            self.times.latest = t
        return self.times.latest

    def _here(self) -> Here:
        return Here(self.area, self.pose, self.held, self.pending, self.plan, self.leg, self.target, self.station,
                    self.pending_block)

    def _end_stop(self, t: float) -> None:
        if self.times.stop_since is not None:
            self.stats["longest_stop_s"] = max(self.stats["longest_stop_s"], t - self.times.stop_since)
            self.times.stop_since = None

    def _request(self, t: float, area: str, block: frozenset[str] = frozenset()) -> BrainOutput:
        """Request ``area`` (with the rest of ``block``, in one atomic request)."""
        if self.pending != area:
            self.liveness.new_request()
        block = block | {area}
        self.pending, self.pending_block = area, block
        self.times.pending_since = t
        if self.phase == Phase.TRAVEL and self.at_rest and self.plan is not None and self.times.wake_at is None:
            self._start_wait(t)
        return blocks.request(t, self.id, area, block)

    def _block(self) -> tuple[frozenset[str], bool]:
        """The areas to request with the next one and whether they are free (`blocks.block_ahead`)."""
        return blocks.block_ahead(self.config, self.plan, self.leg, self.held, self.planner, self.conflicts,
                                  self.liveness)

    def _release(self, t: float, areas: set[str]) -> BrainOutput:
        areas = set(areas) & self.held
        out = BrainOutput()
        if areas:
            for area in sorted(areas):
                out.records.append(rec.release(t, self.id, area))
            out.actions.append(ReleaseAreas(frozenset(areas)))
            self.held -= areas
        return out

    def _reserve_ahead(self, t: float, reroute: bool = True) -> BrainOutput:
        """The plan needs its next area: request it, hold back, or re-route (`minifab.agents.brain.policy`)."""
        nxt = self.next_leg
        if nxt is None or nxt.area in self.held or self.pending is not None:
            return BrainOutput()
        decision = policy.next_request(self.config, self._here(), t, nxt.area, self.at_rest and reroute,
                                       self.planner, self.conflicts, self.liveness)
        if isinstance(decision, policy.Reroute):
            self.stats["avoided"] += 1
            self.stats["reroutes"] += 1
            return self._follow(t, decision.plan, reroute=False)
        if isinstance(decision, policy.Hold):
            self.liveness.hold_rule = decision.rule
            if self.liveness.begin_hold(t):
                self.stats["holds"] += 1
                if decision.rule == "cycle":
                    self.stats["avoided"] += 1
            if self.at_rest:
                self.times.arm(t + self.rng.uniform(*self.config.check), Wake.HOLD)
            return BrainOutput()
        self.liveness.end_hold()
        return self._request(t, nxt.area, decision.block)

    def _begin_mission(self, t: float) -> BrainOutput:
        out = BrainOutput()
        resumed = self.target is not None
        target = self.target or self.missions.next(self.id, self.station)
        if target is None:
            self.phase = Phase.IDLE
            self._idle_watch(t)
            park = self.liveness.choose_park() if self.config.park else None
            if park is not None and self.station != park:
                self.stats["parks"] += 1
                plan = self.liveness.plan(self.area, self.pose, park)
                if plan is not None:
                    self.parking = True
                    self.target = park
                    return out.extend(self._follow(t, plan))
            return out
        self.target = target
        if not resumed or self.times.mission_since is None:
            self.times.mission_since = t
        out.records.append(rec.Mission(t, self.id, "start", target))
        plan = self.liveness.plan(self.area, self.pose, target)
        if plan is None:
            raise InputError(f"{self.layout.path}: courier {self.id}: no route from area {self.area!r} to station "
                             f"{target!r}")
        return out.extend(self._follow(t, plan))

    def _follow(self, t: float, plan: Plan, reroute: bool = True) -> BrainOutput:
        self.liveness.end_hold()
        out = BrainOutput()
        stale = self.held - {self.area} - set(plan.areas)  # granted ahead on a plan given up: free them
        if stale:
            out.extend(self._release(t, stale))
        self.plan = plan
        self.leg = 0
        self.phase = Phase.TRAVEL
        self.station = None
        self.controller = None
        self._end_stop(t)
        self.at_rest = False
        return out.extend(self._reserve_ahead(t, reroute))

    def _go(self, t: float, go: Go) -> BrainOutput:
        """Execute a liveness decision: give up the pending request if asked, count, follow the plan."""
        out = BrainOutput()
        for name in go.counts:
            self.stats[name] += 1
        if go.withdraw is not None:
            block = self.pending_block or frozenset({self.pending})
            self.pending, self.pending_block = None, frozenset()
            out.extend(blocks.withdraw(t, self.id, block, go.withdraw))
        if go.parking:
            self.parking = True
        return out.extend(self._follow(t, plan=go.plan))

    # --- internals: consulting the liveness rules ------------------------------------------------------------
    def _hold_check(self, t: float) -> BrainOutput:
        """Holding back at rest: for a cycle, ask the policy again first (request, re-route, or hold on); then step
        aside for a courier waiting for an area next to this one's, else (other holds) ask the policy again."""
        first = self._reserve_ahead(t) if self.liveness.hold_rule == "cycle" else None
        if first is not None and (not self.liveness.holding or not self.at_rest):
            return first
        go = self.liveness.make_room(self._here(), self.rng)
        if go is not None:
            return self._go(t, go)
        return first if first is not None else self._reserve_ahead(t)

    def _resume(self, t: float) -> BrainOutput:
        """At rest after a retreat: go on (or make way), else look again (`Liveness.resume`)."""
        decision = self.liveness.resume(self._here(), t, self.rng)
        if isinstance(decision, Go):
            return self._go(t, decision)
        self.times.arm(decision, Wake.REPLAN)
        return BrainOutput()

    def _start_wait(self, t: float) -> None:
        """At rest waiting for ``pending``: arm the patience and the checks for a wait-for cycle."""
        self.liveness.start_wait(t, self.rng)
        self._arm_wait(t)

    def _arm_wait(self, t: float) -> None:
        self.times.arm(self.liveness.next_wait_check(t, self.rng), Wake.PATIENCE)

    def _impatient(self, t: float) -> BrainOutput:
        """At rest waiting for ``pending``: the own cycle check (the breaker yields), then the patience
        (`Liveness.check_cycle`, `Liveness.lose_patience`)."""
        out = BrainOutput()
        if self.phase != Phase.TRAVEL or self.pending is None or not self.at_rest or self.plan is None:
            return out
        if (go := self.liveness.give_way(self._here(), self.rng)) is not None:  # priority push (`priority`)
            return out.extend(self._go(t, go))
        found = self.liveness.check_cycle(self._here())
        if found is not None:
            if found.first:
                self.stats["deadlocks"] += 1
                out.records.append(rec.Deadlock(t, self.id, "detected", found.cycle, found.breaker or self.id))
            if found.act:
                return out.extend(self._yield(t, found.cycle, None))
        if not self.liveness.patience_over(t):
            self._arm_wait(t)
            return out
        go = self.liveness.lose_patience(self._here(), t, self.rng)
        if go is not None:
            return out.extend(self._go(t, go))
        self._arm_wait(t)
        return out

    def _resolve(self, t: float) -> BrainOutput:
        """At rest after yielding: re-route around busy areas, else retreat, else back off and ask again."""
        self.yielding = False
        go = self.liveness.escape(self._here(), self.rng)
        if go is not None:
            return self._go(t, go)
        self.stats["backoffs"] += 1
        self.times.arm(t + self.rng.uniform(*self.config.backoff), Wake.RETRY)
        return BrainOutput()

    def _idle_watch(self, t: float) -> None:
        if self.occupancy_source is not None:
            self.times.arm(t + self.rng.uniform(1.0, 2.0), Wake.IDLE)

    def _make_way(self, t: float) -> BrainOutput:
        """Idle: step aside for a courier waiting for an area next to this one's (`Liveness.make_way`)."""
        go = self.liveness.make_way(self._here(), self.rng)
        if go is not None:
            return self._go(t, go)
        self._idle_watch(t)
        return BrainOutput()
