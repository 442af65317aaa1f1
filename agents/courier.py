"""`CourierBrain`: a courier's decision logic, sans-I/O (docs/fleet-sim.md, issue 6 "The courier agent").

Inputs are the time, the sensed state and the reservation protocol's outputs; outputs (`BrainOutput`) are the
control command of the step, protocol actions and recording records. The same object runs in the real-time agent
(call `step` every control period) and in the virtual-time fleet simulation (which calls the event methods
`hand_over`, `settle`, `wake` at the instants `step` would have taken them, from cached trajectories).

Rules (issue 6):

* A courier holds its start area before it moves (`start` requests it unless the node already holds it).
* Missions: go to a station, dwell, go on (`missions.next(courier, here)` gives the next station).
* Reserve ahead: on entering leg i (area A_i), request A_{i+1}. Leg i's controller drives to its goal, the
  transition goal A_i → A_{i+1}, which lies in A_{i+1}'s domain; without the grant the courier stops there (the
  controller brakes to its goal: stopping is the controller's own behaviour) and waits inside A_i, which it holds.
* Hand over (sequential composition, Burridge–Rizzi–Koditschek) only when A_{i+1} is held **and** the state lies in
  A_{i+1}'s controller domain (`HybridController.in_domain`: Φ_J's (3), (5), Σδ_i < 1 or Φ_V's); then release A_i at
  once: the new controller's invariance keeps the footprint inside A_{i+1}.
* Deadlocks. A wait-for cycle (each member waits for an area conflicting with what the next one holds or waits
  for) comes from the protocol (`Deadlock`: the cycle and the yielder, the youngest request; only to the node whose
  probe closed it) and, with ``occupancy_source``, from the brain's own checks every `BrainConfig.check` s while it
  waits at rest (`_local_cycle`; recorded as a detected deadlock too). Withdrawing a request only helps a member
  whose predecessor waits behind that *request*; when the predecessor waits for an area next to one the member
  *holds*, only a move helps. Every member computes the same breaker (`_breaker`): the named yielder if it can break
  the cycle, else the member that can (a withdrawal before a move, then the most free neighbouring areas out of the
  predecessor's way). The breaker yields — withdraws and, once at rest, re-routes avoiding the areas others hold or
  wait for, else retreats into a free neighbouring area out of the waiting couriers' way (seeded random choice),
  else backs off and asks again; another member yields when the cycle persists (`escalate` checks, or reported
  again) and it can break it; when nobody can, the named yielder gives up its request.
* After a retreat the courier pauses (`retreat_pause`), looking every ``check`` s: when somebody waits for an area
  next to its own it goes on at once (its mission, if the first area is free and out of that courier's way; else
  it steps aside again: make-way chains), and it does not go on into an area that would close a cycle at once.
* Hold back: a courier does not take the last free way out of its target station's area while another courier
  stands there (dwelling or leaving: it must get out past this one first), for at most `hold_back` s; it steps
  aside meanwhile when somebody waits for its area.
* Patience: a courier at rest waiting for one area longer than a seeded random patience (`BrainConfig.patience`)
  re-routes if a route avoiding that area and the areas next to other couriers exists (else it keeps its request,
  and its seniority, and waits on). Plans avoid areas next to what other couriers hold and wait for, else next to
  what they hold, when a route around them exists.
* Idle: a courier without a next mission drives to a parking station (`park…`) if the layout has one, so that it
  does not sit on a through-route forever: the n-th one by the number its id ends with ("C3": the third,
  cyclically), or the next one no other courier holds or waits for. An idle courier steps aside when another one
  waits for an area next to its own; boxed in, it asks for a way out anyway, and the couriers next to it see that
  request and make way in turn.
* Occupancy (what other couriers hold and wait for) comes with a `Deadlock` and, if the runtime sets
  ``occupancy_source`` (e.g. from its node's voter state), at every planning decision.
* Time stamps are monotonic (`_now`): a runtime may pass times a rounding error out of order.
* Restart: `start(t, x, v, held)` with the node's persisted holdings finds the held area whose domain holds x, releases
  the other held areas (the footprint is inside that one) and carries on with the mission it is given.
* The control step never waits: `step` only reads the brain's state and returns actions for the runtime to send.
"""

from __future__ import annotations

import math
import random
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

from minifab.agents import recording as rec
from minifab.agents.courier_routing import Leg, Plan, RoutePlanner
from minifab.agents.errors import InputError
from minifab.agents.layout import Layout
from minifab.control.chain import settled
from minifab.control.hybrid import HybridController
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.node import Deadlock, Granted, Refused, Released


# --- outputs ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RequestAreas:
    """Ask the protocol for ``areas`` (the runtime calls `ReservationNode.request`)."""

    areas: frozenset[str]


@dataclass(frozen=True)
class ReleaseAreas:
    """Give ``areas`` back (`ReservationNode.release`); the release record is already stamped."""

    areas: frozenset[str]


@dataclass(frozen=True)
class WithdrawRequest:
    """Abandon the pending request for ``areas`` (`ReservationNode.withdraw`; ``request_id`` if known, else the
    runtime looks it up in `ReservationNode.pending_requests`)."""

    areas: frozenset[str]
    request_id: str | None = None


Action = RequestAreas | ReleaseAreas | WithdrawRequest


@dataclass(frozen=True)
class Command:
    """The acceleration command u (eq. 1) and the controller's mode code ('j', 'vw', 'v'; 's' at rest, no leg)."""

    u: tuple[float, float, float]
    mode: str


HOLD = Command((0.0, 0.0, 0.0), "s")


@dataclass
class BrainOutput:
    command: Command | None = None
    actions: list[Action] = field(default_factory=list)
    records: list[rec.Record] = field(default_factory=list)

    def extend(self, other: BrainOutput) -> BrainOutput:
        self.actions.extend(other.actions)
        self.records.extend(other.records)
        if other.command is not None:
            self.command = other.command
        return self


class MissionSource(Protocol):
    def next(self, courier: str, here: str | None) -> str | None: ...


@dataclass(frozen=True)
class BrainConfig:
    """Deadlock back-off (s, uniform range) and the rest tolerance of `start` (‖ẋ‖ below it counts as at rest)."""

    backoff: tuple[float, float] = (0.2, 1.0)
    rest_speed: float = 1e-3
    retreat: bool = True
    reroute: bool = True
    patience: tuple[float, float] = (2.0, 4.0)  # s at rest waiting for one area before trying another way
    retreat_pause: tuple[float, float] = (0.2, 0.8)  # s parked after a retreat before planning again (less when
    # somebody waits for an area next to it: see `CourierBrain._resume`)
    plan_around: bool = True  # plans avoid areas next to other couriers when a route around them exists
    park: bool = True  # idle couriers drive to a parking station ("park…") if the layout has one
    check: tuple[float, float] = (0.15, 0.35)  # s between checks for a wait-for cycle while at rest waiting
    escalate: int = 3  # checks a cycle may persist, its chosen breaker not moving, before any member that can acts
    hold_back: float = 3.0  # s at most holding back from boxing in the courier that is leaving the target station


@dataclass(frozen=True)
class Occupancy:
    """What other couriers hold and wait for, as this node (a voter) knows it: courier → areas."""

    held: Mapping[str, frozenset[str]] = field(default_factory=dict)
    wanted: Mapping[str, frozenset[str]] = field(default_factory=dict)


def occupancy_from_snapshot(snapshot: Mapping, me: str) -> Occupancy:
    """`Occupancy` from `ReservationNode.snapshot()`: its voter grants (held) and voter queue (wanted)."""
    maps: list[dict[str, set[str]]] = [{}, {}]
    for index, key in enumerate(("voter_grants", "voter_queue")):
        for item in snapshot.get(key, ()):
            if item["courier"] != me:
                maps[index].setdefault(item["courier"], set()).update(item["areas"])
    return Occupancy(*({c: frozenset(a) for c, a in m.items()} for m in maps))


def occupancy_from_view(view, me: str) -> Occupancy:
    """`occupancy_from_snapshot(node.snapshot(), me)` (the same mappings, in the same order) from the node's
    `ReservationNode.voter_view()`, without building the whole snapshot."""
    maps: list[dict[str, set[str]]] = [{}, {}]
    for index, pairs in enumerate(view):
        for courier, areas in pairs:
            if courier != me:
                maps[index].setdefault(courier, set()).update(areas)
    return Occupancy(*({c: frozenset(a) for c, a in m.items()} for m in maps))


def _courier_number(courier_id: str) -> int:
    """0-based number of a courier from the digits its id ends with ("C1" → 0), else a crc32 of the id."""
    digits = len(courier_id) - len(courier_id.rstrip("0123456789"))
    if digits:
        return max(0, int(courier_id[-digits:]) - 1)
    return zlib.crc32(courier_id.encode())


# --- the brain ----------------------------------------------------------------------------------------------------
class CourierBrain:
    """Mission executor and reservation logic of courier ``courier_id`` on ``layout`` (see the module docstring).

    Phases: ``boot`` (waiting for the start area), ``seated`` (holding it, waiting for `go`), ``travel``
    (following ``plan``), ``dwell`` (at a station until
    ``wake_at``), ``idle`` (no mission left).
    """

    def __init__(self, layout: Layout, courier_id: str, missions: MissionSource, *,
                 planner: RoutePlanner | None = None, conflicts: ConflictRelation | None = None,
                 config: BrainConfig = BrainConfig(), controllers: dict | None = None,
                 wait_for_go: bool = False, control_period: float | None = None) -> None:
        from minifab.agents.courier_routing import conflict_relation

        self.layout = layout
        self.id = courier_id
        self.missions = missions
        self.planner = planner or RoutePlanner(layout)
        self.conflicts = conflicts or conflict_relation(layout)
        self.config = config
        self.rng = random.Random(zlib.crc32(courier_id.encode()))
        self._domain_checkers = controllers if controllers is not None else {}  # id(cert) -> HybridController
        self.control_period = control_period  # the loop's period: the join's dead-beat caps (None: bare controller)
        self.phase = "boot"
        self.wait_for_go = wait_for_go  # once seated (start area held), wait for `go` before the first mission
        self.held: set[str] = set()
        self.area: str | None = None  # the area whose controller is active (or where it rests)
        self.pose: tuple[float, float, float] | None = None  # last rest pose
        self.station: str | None = None  # the station it is at (after arrival), else None
        self.target: str | None = None  # mission target station
        self.plan: Plan | None = None
        self.leg = 0
        self.at_rest = True
        self.pending: str | None = None  # area requested, not yet granted
        self.pending_since = 0.0
        self.yielding = False  # withdrew for a deadlock: re-route once at rest
        self.occupancy = Occupancy()
        self._cycles_seen: dict[frozenset[str], int] = {}
        self.wake_at: float | None = None
        self._wake_kind = ""
        self.controller: HybridController | None = None
        self._deadlock_cycles: dict[str, tuple[str, ...]] = {}  # request area -> cycle, until resolved
        self.stats = {"missions": 0, "handovers": 0, "stops": 0, "deadlocks": 0, "yields": 0, "reroutes": 0,
                      "retreats": 0, "backoffs": 0, "impatient": 0, "parks": 0, "make_way": 0, "holds": 0,
                      "longest_stop_s": 0.0, "longest_mission_s": 0.0}
        self._stop_since: float | None = None
        self.mission_since: float | None = None  # start of the current mission (None: none open)
        self.parking = False  # driving to its parking station (no mission)
        self._impatience = 0  # patience periods spent waiting for the current pending area
        #: Optional ``() -> Occupancy`` set by the runtime: fresh knowledge of the others for planning decisions.
        self.occupancy_source = None
        self.parks = sorted(s.id for s in layout.stations if s.id.startswith("park"))
        #: The preferred parking station: the courier's number in its id ("C3" → the 3rd, cyclically), so that the
        #: couriers C1 … Cn of a fleet get distinct ones while there are enough (crc32 of the id sent C1, C2 and C3
        #: to the same one of two); `_choose_park` takes another one when this one is taken.
        self.park_station = self.parks[_courier_number(courier_id) % len(self.parks)] if self.parks else None
        self._t = float("-inf")  # latest time seen: records are stamped monotonically (see `_now`)
        self._checks = 0  # consecutive checks that found this courier on a wait-for cycle
        self._patience_at: float | None = None  # when the current wait at rest exhausts the patience
        self._retreat_end = 0.0  # when the last retreat came to rest
        self._pause_until = 0.0  # end of the pause after it
        self._hold_since: float | None = None  # holding back from requesting the next area since (`_boxes_in`)

    # --- queries (also used by the fleet simulation) --------------------------------------------------------
    @property
    def current_leg(self) -> Leg | None:
        return self.plan.legs[self.leg] if self.plan is not None and self.phase == "travel" else None

    @property
    def next_leg(self) -> Leg | None:
        if self.plan is None or self.phase != "travel" or self.leg + 1 >= len(self.plan.legs):
            return None
        return self.plan.legs[self.leg + 1]

    @property
    def next_area_held(self) -> bool:
        nxt = self.next_leg
        return nxt is not None and nxt.area in self.held

    def domain_checker(self, leg: Leg) -> HybridController:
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
            self.phase = "boot"
            out.extend(self._request(t, self.area))
        return out

    def _seated(self, t: float) -> BrainOutput:
        if self.wait_for_go:
            self.phase = "seated"
            return BrainOutput()
        return self._begin_mission(t)

    def go(self, t: float) -> BrainOutput:
        """Start the missions of a courier created with ``wait_for_go`` (e.g. once the whole fleet is seated:
        a courier physically in an area it does not hold yet must not have that area granted to another)."""
        t = self._now(t)
        self.wait_for_go = False
        if self.phase == "seated":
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
            self.occupancy = occupancy
        out = BrainOutput()
        if isinstance(item, Granted):
            new = set(item.areas) - self.held
            self.held |= set(item.areas)
            for area in sorted(new):
                out.records.append(rec.grant(t, self.id, area))
            if self.pending is not None and self.pending in item.areas:
                self.pending = None
                for area, cycle in list(self._deadlock_cycles.items()):
                    out.records.append(rec.Deadlock(t, self.id, "resolved", cycle, self.id))
                    del self._deadlock_cycles[area]
            if self.phase == "boot" and self.area in self.held:
                out.extend(self._seated(t))
        elif isinstance(item, Refused):
            if self.pending is not None and self.pending in item.areas:
                self.pending = None
                if item.reason != "withdrawn":
                    out.records.append(rec.Withdraw(t, self.id, next(iter(sorted(item.areas))), item.reason))
                    self._set_wake(t + self.rng.uniform(*self.config.backoff), "retry")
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
        if self.pending is None or self.phase != "travel":
            return out
        # Seen again while this courier still waits with the same request: the chosen breaker did not get out of
        # the way (it may not know of the cycle: the protocol reports it to the node whose probe closed it).
        key = (frozenset(cycle), self.pending, self.pending_since)
        seen = self._cycles_seen[key] = self._cycles_seen.get(key, 0) + 1
        if len(self._cycles_seen) > 64:
            self._cycles_seen = {key: seen}
        breaker = self._breaker(cycle, item.yielder)
        if breaker is None:  # nobody can get out of the way by itself: the named yielder gives up its request
            if item.yielder != self.id and seen < 2:
                return out
        elif breaker != self.id and not (seen >= 2 and self._breaks(cycle, self.id)):
            return out
        rid = item.request_id if item.yielder == self.id else None
        return out.extend(self._yield(t, cycle, rid))

    def _yield(self, t: float, cycle: tuple[str, ...], rid: str | None) -> BrainOutput:
        """Withdraw the pending request for a wait-for cycle; once at rest re-route, retreat or back off."""
        out = BrainOutput()
        area = self.pending
        self.stats["yields"] += 1
        out.actions.append(WithdrawRequest(frozenset({area}), rid))
        out.records.append(rec.Withdraw(t, self.id, area, "deadlock: yield"))
        self._deadlock_cycles[area] = cycle
        self.pending = None
        self.yielding = True
        self._checks = 0
        if self.at_rest:
            out.extend(self._resolve(t))
        return out

    # --- wait-for analysis (what this courier knows of the others: `Occupancy`) ---------------------------
    def _view(self) -> tuple[dict[str, frozenset[str]], dict[str, frozenset[str]]]:
        """Held and wanted areas of every courier known, this one included."""
        held = {c: frozenset(a) for c, a in self.occupancy.held.items() if a and c != self.id}
        wanted = {c: frozenset(a) for c, a in self.occupancy.wanted.items() if a and c != self.id}
        held[self.id] = frozenset(self.held)
        if self.pending is not None:
            wanted[self.id] = frozenset({self.pending})
        return held, wanted

    def _local_cycle(self) -> tuple[str, ...] | None:
        """The shortest cycle of couriers through this one, each waiting for an area that conflicts with an area
        the next one holds (only a move breaks such a cycle; the protocol reports it too, later), else None."""
        held, wanted = self._view()
        parents: dict[str, str | None] = {self.id: None}
        frontier = [self.id]
        while frontier:
            following = []
            for x in frontier:
                for y in sorted(held):
                    if y == x or not self.conflicts.sets_conflict(wanted.get(x, ()), held[y]):
                        continue
                    if y == self.id:
                        path = [x]
                        while parents[path[-1]] is not None:
                            path.append(parents[path[-1]])
                        return tuple(reversed(path))
                    if y not in parents:
                        parents[y] = x
                        following.append(y)
            frontier = following
        return None

    def _escapes(self, member: str, blocked_for: frozenset[str], held: Mapping[str, frozenset[str]]) -> list[str]:
        """Free neighbouring areas ``member`` could step into, out of the way of ``blocked_for`` (the area its
        predecessor on a cycle waits for): conflicting with no area another courier holds, nor with
        ``blocked_for``. Only for a member resting in one area (its area is known)."""
        if member == self.id:
            area = self.area
        else:
            mine = held.get(member, frozenset())
            area = next(iter(mine)) if len(mine) == 1 else None
        if area is None or area not in self.planner.outgoing:
            return []
        others: set[str] = set()
        for courier, areas in held.items():
            if courier != member:
                others |= areas
        found = []
        for tr in self.planner.outgoing[area]:
            into = tr.target
            if tr.certificate is None or into in held.get(member, ()):
                continue
            if self.conflicts.sets_conflict((into,), others) or self.conflicts.sets_conflict((into,), blocked_for):
                continue
            found.append(into)
        return found

    def _break_options(self, cycle: tuple[str, ...]) -> dict[str, tuple[int, int]]:
        """Members of ``cycle`` (each waits for the next, the last for the first) that can break it by themselves,
        with a score: (1, n) when the member's predecessor waits for an area conflicting with the member's
        *waiting* request (withdrawing is enough), (0, n) when it conflicts with an area the member holds and the
        member has n ≥ 1 free neighbouring areas to step into out of the predecessor's way."""
        held, wanted = self._view()
        options: dict[str, tuple[int, int]] = {}
        for index, member in enumerate(cycle):
            pred = cycle[index - 1]
            want = wanted.get(pred, frozenset())
            if not want or member not in held:
                continue
            if self.conflicts.sets_conflict(want, held[member]):
                escapes = self._escapes(member, want, held)
                if escapes:
                    options[member] = (0, len(escapes))
            elif self.conflicts.sets_conflict(want, wanted.get(member, ())):
                options[member] = (1, len(self._escapes(member, want, held)))
        return options

    def _breaks(self, cycle: tuple[str, ...], member: str) -> bool:
        return member in self._break_options(cycle)

    def _breaker(self, cycle: tuple[str, ...], yielder: str | None) -> str | None:
        """Who should break ``cycle``, as every member computes it from the same knowledge: the protocol's yielder
        (the youngest request) if it can, else the member that can most easily (a withdrawal before a move, then
        the most ways out; ties by a hash of the cycle and the id, so no courier always loses)."""
        self._fresh_occupancy()
        options = self._break_options(cycle)
        if not options:
            return None
        if yielder in options:
            return yielder
        salt = ",".join(sorted(cycle))
        return max(options, key=lambda m: (options[m], zlib.crc32(f"{salt}/{m}".encode())))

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
        if leg is None or self.at_rest:
            return out
        self.at_rest = True
        self.pose = leg.goal
        if self.leg + 1 < len(self.plan.legs):
            self._stop_since = t
            self.stats["stops"] += 1
            if self.yielding:
                out.extend(self._resolve(t))
            elif self.pending is not None:
                self._start_wait(t)
            elif self._hold_since is not None and self.wake_at is None:
                self._set_wake(t + self.rng.uniform(*self.config.check), "hold")
            return out
        plan = self.plan
        self.plan = None
        if self.parking:  # at its parking station, or out of another courier's way: idle again
            self.parking = False
            self.station = plan.target if plan.kind == "mission" else None
            self.target = None
            self.phase = "idle"
            self._idle_watch(t)
            return out
        if plan.kind == "retreat":  # let the others pass, then plan the mission again from here
            self.target = plan.target
            self._retreat_end = t
            self._pause_until = t + self.rng.uniform(*self.config.retreat_pause)
            first = self._pause_until
            if self.occupancy_source is not None:
                first = min(first, t + self.rng.uniform(*self.config.check))
            self._set_wake(first, "replan")
            return out
        out.records.append(rec.Mission(t, self.id, "done", plan.target))
        self.stats["missions"] += 1
        if self.mission_since is not None:
            self.stats["longest_mission_s"] = max(self.stats["longest_mission_s"], t - self.mission_since)
            self.mission_since = None
        self.station = plan.target
        self.target = None
        dwell = self.layout.station(plan.target).dwell
        self.phase = "dwell"
        if dwell > 0:
            self._set_wake(t + dwell, "dwell")
        else:
            out.extend(self._begin_mission(t))
        return out

    def wake(self, t: float) -> BrainOutput:
        """Timers: end of a dwell, or a retry after a refusal / deadlock back-off."""
        t = self._now(t)
        out = BrainOutput()
        if self.wake_at is None or t < self.wake_at:
            return out
        kind, self.wake_at, self._wake_kind = self._wake_kind, None, ""
        if kind == "dwell" and self.phase == "dwell":
            out.extend(self._begin_mission(t))
        elif kind == "replan" and self.phase == "travel" and self.plan is None:
            out.extend(self._resume(t))
        elif kind == "retry":
            if self.phase == "boot" and self.pending is None:
                out.extend(self._request(t, self.area))
            elif self.phase == "travel" and self.pending is None:
                out.extend(self._reserve_ahead(t))
        elif kind == "patience":
            out.extend(self._impatient(t))
        elif kind == "hold":
            if self.phase == "travel" and self.pending is None and self.at_rest and self.plan is not None:
                out.extend(self._hold_check(t))
        elif kind == "idle" and self.phase == "idle":
            out.extend(self._make_way(t))
        return out

    def _idle_watch(self, t: float) -> None:
        if self.occupancy_source is not None:
            self._set_wake(t + self.rng.uniform(1.0, 2.0), "idle")

    def _make_way(self, t: float) -> BrainOutput:
        """Idle: if another courier waits for an area next to this one, step aside into a free neighbouring area
        (an idle courier must not block a through-route forever). Boxed in (no free neighbour), ask for one out of
        the waiting couriers' way anyway: the couriers standing next to it see that request and make way in turn
        (make-way chains: idle couriers boxed in by other idle couriers)."""
        out = BrainOutput()
        occupancy = self._fresh_occupancy()
        mine = self.conflicts.neighbours(self.area)
        waiting = [c for c, areas in occupancy.wanted.items() if areas & mine]
        if waiting:
            wanted = set().union(*occupancy.wanted.values())
            blocked = self._blocked(True) | {a for w in wanted for a in self.conflicts.neighbours(w)}
            retreat = self._retreat_plan(blocked - {self.area}, None, self.station or "")
            if retreat is None:
                theirs = set().union(*(occupancy.wanted[c] | occupancy.held.get(c, frozenset()) for c in waiting))
                in_their_way = {a for w in theirs for a in self.conflicts.neighbours(w)}
                retreat = self._retreat_plan(in_their_way - {self.area}, None, self.station or "")
                if retreat is not None:
                    self.stats["make_way"] += 1
            if retreat is not None:
                self.stats["retreats"] += 1
                self.parking = True
                return out.extend(self._follow(t, retreat))
        self._idle_watch(t)
        return out

    # --- the real-time control step --------------------------------------------------------------------------
    def step(self, t: float, x, v) -> BrainOutput:
        """One control period: timers, hand-over, settling, then the active controller's command."""
        t = self._now(t)
        out = BrainOutput()
        if self.wake_at is not None and t >= self.wake_at:
            out.extend(self.wake(t))
        if self.phase == "travel":
            if self.handover_ready(x, v):
                out.extend(self.hand_over(t))
            elif not self.at_rest and settled(x, v, self.current_leg.goal):
                out.extend(self.settle(t))
        leg = self.current_leg
        if leg is not None and (self.controller is None or self.controller.certificate is not leg.certificate):
            self.controller = HybridController(leg.certificate, self.control_period)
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

    # --- internals -------------------------------------------------------------------------------------------
    def _now(self, t: float) -> float:
        """``t``, or the latest time already seen if that is later: a runtime may hand the brain times a rounding
        error apart out of order (the fleet simulation wakes a timer at its own time, a hair after the event loop's
        clock that stamps the grant it causes); records stay causal (a request never after its own grant)."""
        if t > self._t:
            self._t = t
        return self._t

    def _set_wake(self, when: float, kind: str) -> None:
        self.wake_at, self._wake_kind = when, kind

    def _end_stop(self, t: float) -> None:
        if self._stop_since is not None:
            self.stats["longest_stop_s"] = max(self.stats["longest_stop_s"], t - self._stop_since)
            self._stop_since = None

    def _request(self, t: float, area: str) -> BrainOutput:
        if self.pending != area:
            self._impatience = 0
        self.pending = area
        self.pending_since = t
        if self.phase == "travel" and self.at_rest and self.plan is not None and self.wake_at is None:
            self._start_wait(t)
        return BrainOutput(actions=[RequestAreas(frozenset({area}))], records=[rec.Request(t, self.id, area)])

    def _release(self, t: float, areas: set[str]) -> BrainOutput:
        areas = set(areas) & self.held
        out = BrainOutput()
        if areas:
            for area in sorted(areas):
                out.records.append(rec.release(t, self.id, area))
            out.actions.append(ReleaseAreas(frozenset(areas)))
            self.held -= areas
        return out

    def _reserve_ahead(self, t: float) -> BrainOutput:
        nxt = self.next_leg
        if nxt is None or nxt.area in self.held or self.pending is not None:
            return BrainOutput()
        if self._boxes_in(t, nxt.area):
            if self._hold_since is None:
                self._hold_since = t
                self.stats["holds"] += 1
            if self.at_rest:
                self._set_wake(t + self.rng.uniform(*self.config.check), "hold")
            return BrainOutput()
        self._hold_since = None
        return self._request(t, nxt.area)

    def _boxes_in(self, t: float, area: str) -> bool:
        """Whether ``area`` would take the last way out from the courier standing in the area of this courier's
        target station (it dwells there or is leaving: it must get out, and past this one, before this one can
        arrive), as far as this courier knows; for at most ``hold_back`` s in a row, only with fresh knowledge."""
        if self.occupancy_source is None or self.config.hold_back <= 0.0 or self.plan is None:
            return False
        if self.plan.kind != "mission" or (self._hold_since is not None
                                           and t - self._hold_since >= self.config.hold_back):
            return False
        goal_area = self.layout.station(self.plan.target).area
        if area == goal_area:
            return False
        held = {c: frozenset(a) for c, a in self._fresh_occupancy().held.items() if a and c != self.id}
        for courier, areas in held.items():
            if goal_area not in areas:
                continue
            others = set().union(*(a for c, a in held.items() if c != courier))
            exits = [tr.target for tr in self.planner.outgoing.get(goal_area, ())
                     if not self.conflicts.sets_conflict((tr.target,), others)]
            return bool(exits) and all(self.conflicts.conflicts(e, area) for e in exits)
        return False

    def _hold_check(self, t: float) -> BrainOutput:
        """Holding back at rest: step aside for a courier waiting for an area next to this one's, else request the
        next area once that no longer boxes anybody in (or after ``hold_back`` s)."""
        self._fresh_occupancy()
        waiters = self._waiters()
        if waiters and self.config.retreat:
            nxt = self.next_leg
            retreat = self._retreat_plan((self._blocked(True) | waiters) - {self.area},
                                         nxt.area if nxt is not None else None, self.plan.target)
            if retreat is not None:
                self.stats["retreats"] += 1
                self.stats["make_way"] += 1
                return self._follow(t, retreat)
        return self._reserve_ahead(t)

    def _begin_mission(self, t: float) -> BrainOutput:
        out = BrainOutput()
        resumed = self.target is not None
        target = self.target or self.missions.next(self.id, self.station)
        if target is None:
            self.phase = "idle"
            self._idle_watch(t)
            park = self._choose_park() if self.config.park else None
            if park is not None and self.station != park:
                self.stats["parks"] += 1
                plan = self._plan(park)
                if plan is not None:
                    self.parking = True
                    self.target = park
                    return out.extend(self._follow(t, plan))
            return out
        self.target = target
        if not resumed or self.mission_since is None:
            self.mission_since = t
        out.records.append(rec.Mission(t, self.id, "start", target))
        out.extend(self._plan_to(t, target))
        return out

    def _fresh_occupancy(self) -> Occupancy:
        if self.occupancy_source is not None:
            self.occupancy = self.occupancy_source()
        return self.occupancy

    def _plan(self, target: str, avoid: Iterable[str] = ()) -> Plan | None:
        """The fastest plan to ``target`` around the areas next to what other couriers hold and wait for, else
        around the areas next to what they hold, when such a route exists; else the fastest one."""
        avoid = set(avoid)
        if self.config.plan_around and self.occupancy_source is not None:
            self._fresh_occupancy()
            for wanted in (True, False):
                around = self.planner.mission_plan(self.area, self.pose, target,
                                                   avoid=(self._blocked(wanted) | avoid) - {self.area})
                if around is not None:
                    return around
        return self.planner.mission_plan(self.area, self.pose, target, avoid=avoid)

    def _choose_park(self) -> str | None:
        """The preferred parking station (`park_station`), or the next one (cyclically) whose area no other
        courier holds or waits for, as far as this courier knows."""
        if not self.parks:
            return None
        occupancy = self._fresh_occupancy()
        busy = set().union(*occupancy.held.values(), *occupancy.wanted.values())
        first = self.parks.index(self.park_station)
        for k in range(len(self.parks)):
            park = self.parks[(first + k) % len(self.parks)]
            if self.layout.station(park).area not in busy:
                return park
        return self.park_station

    def _plan_to(self, t: float, target: str) -> BrainOutput:
        plan = self._plan(target)
        if plan is None:
            raise InputError(f"{self.layout.path}: courier {self.id}: no route from area {self.area!r} to station "
                             f"{target!r}")
        return self._follow(t, plan)

    def _waiters(self) -> set[str]:
        """Areas conflicting with what the couriers waiting for an area next to this one's want: moving into
        them frees nothing for them."""
        found: set[str] = set()
        for areas in self.occupancy.wanted.values():
            if self.conflicts.sets_conflict(areas, self.held):
                for area in areas:
                    found |= self.conflicts.neighbours(area)
        return found

    def _resume(self, t: float) -> BrainOutput:
        """At rest after a retreat, looked at every ``check`` s. When a courier waits for an area next to this
        one's: go on with the mission if its first area is free and out of that courier's way, else step aside
        again (make way: a chain of couriers out of each other's way). Otherwise, once the pause is over, plan the
        mission from here, unless its first area would close a wait-for cycle at once with a courier waiting for
        an area next to this one's; then look again, up to twice the longest pause."""
        out = BrainOutput()
        self._fresh_occupancy()
        fresh = self.occupancy_source is not None
        waiters = self._waiters() if fresh else set()
        patient = t - self._retreat_end < 2.0 * self.config.retreat_pause[1]
        if not waiters and fresh and t < self._pause_until:
            self._set_wake(min(self._pause_until, t + self.rng.uniform(*self.config.check)), "replan")
            return out
        plan = self._plan(self.target)
        if plan is None:
            raise InputError(f"{self.layout.path}: courier {self.id}: no route from area {self.area!r} to station "
                             f"{self.target!r}")
        first = plan.legs[1].area if len(plan.legs) > 1 else None
        held, wanted = self._view()
        others = [(c, a) for c, a in held.items() if c != self.id]
        if waiters:
            free = first is not None and first not in waiters and not any(
                self.conflicts.sets_conflict((first,), areas) for _, areas in others)
            if not free and self.config.retreat and patient:
                retreat = self._retreat_plan((self._blocked(True) | waiters) - {self.area}, None, self.target)
                if retreat is not None:
                    self.stats["retreats"] += 1
                    self.stats["make_way"] += 1
                    return out.extend(self._follow(t, retreat))
        elif fresh and patient and first is not None:
            for courier, areas in others:
                if self.conflicts.sets_conflict((first,), areas) \
                        and self.conflicts.sets_conflict(wanted.get(courier, ()), self.held):
                    self._set_wake(t + self.rng.uniform(*self.config.check), "replan")
                    return out
        return out.extend(self._follow(t, plan))

    def _start_wait(self, t: float) -> None:
        """At rest waiting for ``pending``: arm the patience and the checks for a wait-for cycle."""
        self._checks = 0
        self._patience_at = t + self.rng.uniform(*self.config.patience)
        self._arm_wait(t)

    def _arm_wait(self, t: float) -> None:
        when = self._patience_at if self._patience_at is not None else t + self.rng.uniform(*self.config.patience)
        if self.occupancy_source is not None:
            when = min(when, t + self.rng.uniform(*self.config.check))
        self._set_wake(when, "patience")

    def _impatient(self, t: float) -> BrainOutput:
        """At rest waiting for ``pending``. With fresh knowledge of the others (``occupancy_source``), look for a
        wait-for cycle through this courier; its breaker (`_breaker`) yields at once, any member that can once it
        has persisted for ``escalate`` checks. Past the patience: take another way if one avoids the area and the
        areas next to the others; after a second period step aside into a free neighbour; else keep the request
        (and its seniority) and wait on."""
        out = BrainOutput()
        if self.phase != "travel" or self.pending is None or not self.at_rest or self.plan is None:
            return out
        if self.occupancy_source is not None:
            self._fresh_occupancy()
            cycle = self._local_cycle()
            if cycle is None:
                self._checks = 0
            else:
                self._checks += 1
                breaker = self._breaker(cycle, None)
                if self._checks == 1:
                    self.stats["deadlocks"] += 1
                    out.records.append(rec.Deadlock(t, self.id, "detected", cycle, breaker or self.id))
                if breaker == self.id or (self._checks > self.config.escalate and self._breaks(cycle, self.id)):
                    return out.extend(self._yield(t, cycle, None))
        if self._patience_at is None or t < self._patience_at:
            self._arm_wait(t)
            return out
        stuck = self.pending
        self._impatience += 1
        self._patience_at = t + self.rng.uniform(*self.config.patience)
        self._fresh_occupancy()
        target = self.plan.target
        if self.config.reroute and target:
            blocked = (self._blocked(False) | {stuck}) - {self.area}
            alt = self.planner.mission_plan(self.area, self.pose, target, avoid=blocked)
            if alt is not None and len(alt.legs) > 1 and alt.legs[1].area != stuck:
                self.stats["impatient"] += 1
                self.stats["reroutes"] += 1
                return out.extend(self._give_up(t, "re-route: waited too long")).extend(self._follow(t, alt))
        if self.config.retreat and self._impatience >= 2:
            # No other way: step aside into a free neighbouring area (it may unblock a chain of waits that is
            # not a cycle, e.g. a courier waiting on two others that wait on each other), then plan again.
            retreat = self._retreat_plan(self._blocked(True) | {stuck}, stuck, target)
            if retreat is not None:
                self.stats["impatient"] += 1
                self.stats["retreats"] += 1
                return out.extend(self._give_up(t, "step aside: waited too long")).extend(self._follow(t, retreat))
        self._arm_wait(t)
        return out

    def _give_up(self, t: float, reason: str) -> BrainOutput:
        """Withdraw the pending request (it ends the wait)."""
        area, self.pending = self.pending, None
        return BrainOutput(actions=[WithdrawRequest(frozenset({area}))], records=[rec.Withdraw(t, self.id, area,
                                                                                               reason)])

    def _retreat_plan(self, blocked: set[str], stuck: str | None, target: str) -> Plan | None:
        """Into a neighbouring area outside ``blocked`` (seeded random order among the free ones: a fixed choice,
        e.g. the one nearest the target, makes two couriers repeat the same moves around each other)."""
        choices = [tr.target for tr in self.planner.outgoing[self.area]
                   if tr.target not in blocked and tr.target != stuck]
        self.rng.shuffle(choices)
        for into in choices:
            retreat = self.planner.retreat_plan(self.area, into, target)
            if retreat is not None:
                return retreat
        return None

    def _follow(self, t: float, plan: Plan) -> BrainOutput:
        self._hold_since = None
        self.plan = plan
        self.leg = 0
        self.phase = "travel"
        self.station = None
        self.controller = None
        self._end_stop(t)
        self.at_rest = False
        return self._reserve_ahead(t)

    def _blocked(self, wanted: bool) -> set[str]:
        """Areas conflicting with what other couriers hold (and, with ``wanted``, wait for)."""
        blocked: set[str] = set()
        maps = (self.occupancy.held, self.occupancy.wanted) if wanted else (self.occupancy.held,)
        for table in maps:
            for areas in table.values():
                for area in areas:
                    blocked |= self.conflicts.neighbours(area)
        return blocked

    def _resolve(self, t: float) -> BrainOutput:
        """At rest after yielding: re-route around busy areas, else retreat, else back off and ask again."""
        self.yielding = False
        out = BrainOutput()
        self._fresh_occupancy()
        plan = self.plan
        stuck = plan.legs[self.leg + 1].area if plan is not None and self.leg + 1 < len(plan.legs) else None
        waiters = self._waiters()  # never into the way of a courier waiting on this one: that frees nothing
        for strict in (True, False):
            blocked = (self._blocked(strict) | waiters) - {self.area}
            if stuck is not None:
                blocked.add(stuck)
            if self.config.reroute and plan.target:
                alt = self.planner.mission_plan(self.area, self.pose, plan.target, avoid=blocked)
                if alt is not None and len(alt.legs) > 1 and alt.legs[1].area != stuck:
                    self.stats["reroutes"] += 1
                    return out.extend(self._follow(t, alt))
            if self.config.retreat:
                retreat = self._retreat_plan(blocked, stuck, plan.target)
                if retreat is not None:
                    self.stats["retreats"] += 1
                    return out.extend(self._follow(t, retreat))
        self.stats["backoffs"] += 1
        self._set_wake(t + self.rng.uniform(*self.config.backoff), "retry")
        return out
