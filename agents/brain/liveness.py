"""The liveness rules of one courier: what it knows of the others, how long it waits, which way it gives way.

`Liveness` owns the courier's knowledge of the others (`Occupancy`, refreshed from ``source`` when the runtime
gives one) and the state of its waits (cycle checks, patience, the pause after a retreat, holding back). Its
methods take where the courier stands (`Here`, a read-only view the brain builds) and the courier's seeded
``rng`` explicitly, and answer with a decision: a plan to follow (`Go`), an instant to look again, or nothing.
`CourierBrain` executes the decisions (requests, withdrawals, records, its wake-up slot). The rules
(docs/fleet-sim.md, "Deadlocks, waits and parking"):

* Deadlocks: a wait-for cycle comes from the protocol (`Deadlock`, `on_report`) or from the courier's own checks
  every ``check`` s while it waits at rest (`check_cycle`). Every member computes the same breaker
  (`WaitFor.breaker`); it yields at once, any member that can once the cycle persists (``escalate`` checks, or
  reported again); when nobody can, the protocol's named yielder gives up its request. Once at rest the yielder
  re-routes avoiding the areas others hold or wait for, else retreats into a free neighbouring area out of the
  waiting couriers' way (seeded random choice), else backs off and asks again (`escape`).
* After a retreat the courier pauses (``retreat_pause``, `pause`), looking every ``check`` s (`resume`): when
  somebody waits for an area next to its own it goes on at once (its mission, if the first area is free and out of
  that courier's way; else it steps aside again: make-way chains); it does not go on into an area that would close
  a cycle at once.
* Hold back (`boxes_in`): no request for the last free way out of the target station's area while another courier
  stands there, for at most ``hold_back`` s; it steps aside meanwhile when somebody waits for its area
  (`make_room`). With the block reservation, a courier at a waiting place also holds back while its next block
  conflicts with what another courier holds, for at most ``block_wait`` s (`may_hold`).
* Patience (`lose_patience`): at rest waiting for one area longer than a seeded random patience, re-route if a
  route avoiding that area and the areas next to others exists; after a second period step aside; else keep the
  request (and its seniority); boxed in behind a courier that cannot move either, ask for a way out that only
  couriers able to step aside are in (they make way: priority inheritance). Plans avoid areas next to what others
  hold and wait for, else hold (`plan`).
* Priority push (`give_way`, `BrainConfig.push`, `minifab.agents.brain.priority`): at rest, its own request
  blocked, a courier gives way to a courier waiting for an area it holds whose (inherited) priority is older than
  its own request: it withdraws and takes a route whose first area is free and out of that courier's way, else a
  free neighbour out of its way, else a way out whose couriers can step aside (checked before its own cycle check).
* Idle: drive to a parking station (``park…``, `choose_park`): the n-th by the number the id ends with ("C3": the
  third, cyclically), or the next one nobody holds or waits for. Idle, it steps aside when another courier waits
  for an area next to its own; boxed in, it asks for a way out anyway (first where the couriers in it can step
  aside), so its neighbours make way in turn (`make_way`).

The knowledge is advice only: safety never depends on it.
"""

from __future__ import annotations

import random
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from minifab.agents.brain import priority
from minifab.agents.brain.config import BrainConfig
from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.brain.waitfor import WaitFor, claims
from minifab.agents.errors import InputError
from minifab.agents.planning.planner import Plan, RoutePlanner
from minifab.layouts.model import Layout
from minifab.protocol.conflicts import ConflictRelation

__all__ = ["CycleCheck", "Go", "Here", "Liveness", "courier_number"]


@dataclass(frozen=True, slots=True)
class Here:
    """Where the courier stands and what it holds, plans and waits for (the brain's own state, read only)."""

    area: str | None
    pose: tuple[float, float, float] | None
    held: set[str]
    pending: str | None
    plan: Plan | None
    leg: int
    target: str | None
    station: str | None
    block: frozenset[str] = frozenset()  # every area of the pending request (the block reservation), else empty

    @property
    def next_area(self) -> str | None:
        """The area of the plan's next leg, if any."""
        plan = self.plan
        return plan.legs[self.leg + 1].area if plan is not None and self.leg + 1 < len(plan.legs) else None


@dataclass(frozen=True, slots=True)
class Go:
    """Follow ``plan``: first give up the pending request (``withdraw``: the reason), then count ``counts`` in the
    brain's stats; ``parking``: the plan takes an idle courier out of the way (it is idle again on arrival)."""

    plan: Plan
    counts: tuple[str, ...] = ()
    withdraw: str | None = None
    parking: bool = False


@dataclass(frozen=True, slots=True)
class CycleCheck:
    """A wait-for cycle found by the courier's own check: its ``breaker`` (None: nobody can break it by itself),
    whether this is the ``first`` check in a row to find one, and whether this courier must yield now (``act``)."""

    cycle: tuple[str, ...]
    breaker: str | None
    first: bool
    act: bool


def courier_number(courier_id: str) -> int:
    """0-based number of a courier from the digits its id ends with ("C1" → 0), else a crc32 of the id."""
    digits = len(courier_id) - len(courier_id.rstrip("0123456789"))
    if digits:
        return max(0, int(courier_id[-digits:]) - 1)
    return zlib.crc32(courier_id.encode())


class Liveness:
    """The liveness rules of courier ``courier_id`` (see the module docstring) and the state of its waits."""

    def __init__(self, courier_id: str, layout: Layout, planner: RoutePlanner, conflicts: ConflictRelation,
                 config: BrainConfig) -> None:
        self.id = courier_id
        self.layout = layout
        self.planner = planner
        self.conflicts = conflicts
        self.config = config
        # --- knowledge of the others ------------------------------------------------------------------------
        self.occupancy = Occupancy()  # the latest known (from ``source``, or given with a protocol `Deadlock`)
        self.source: Callable[[], Occupancy] | None = None  # the runtime's fresh knowledge, if any
        self.parks = sorted(s.id for s in layout.stations if s.id.startswith("park"))
        #: The preferred parking station: the courier's number in its id ("C3" → the 3rd, cyclically), so that the
        #: couriers C1 … Cn of a fleet get distinct ones while there are enough (crc32 of the id sent C1, C2 and C3
        #: to the same one of two); `choose_park` takes another one when this one is taken.
        self.park_station = self.parks[courier_number(courier_id) % len(self.parks)] if self.parks else None
        # --- the waits ------------------------------------------------------------------------------------------
        self.checks = 0  # consecutive own checks that found this courier on a wait-for cycle (0 after a yield)
        self.impatience = 0  # patience periods spent waiting for the current pending area (0 on a new area)
        self.cycles_seen: dict[tuple, int] = {}  # (cycle, pending, pending since) -> protocol reports; ≤ 64 keys
        # --- their instants (s, the runtime's clock) ---------------------------------------------------------------
        # When the current wait at rest exhausts the patience: set as the wait begins (`start_wait`) and one
        # patience period on each time it runs out (`lose_patience`); None before the first wait.
        self.patience_at: float | None = None
        # When the last retreat came to rest, and the end of the pause after it (`pause`): retreat_end ≤
        # pause_until; both kept until the next retreat.
        self.retreat_end = 0.0
        self.pause_until = 0.0
        # Holding back from requesting the next area since (`begin_hold`); None when not holding back. A hold
        # lasts at most ``hold_back`` s in a row (then `boxes_in` says no).
        self.hold_since: float | None = None
        self.hold_rule: str | None = None  # the policy rule of the current hold ("box-in", "block", "cycle")

    # --- knowledge of the others ----------------------------------------------------------------------------
    def fresh(self) -> Occupancy:
        """The latest knowledge: read ``source`` first, if there is one."""
        if self.source is not None:
            self.occupancy = self.source()
        return self.occupancy

    def blocked(self, wanted: bool) -> set[str]:
        """Areas conflicting with what other couriers hold (and, with ``wanted``, wait for)."""
        return self.occupancy.blocked(self.conflicts, wanted=wanted)

    def waiters(self, held: Iterable[str]) -> set[str]:
        """Areas conflicting with what the couriers waiting for an area next to ``held`` want: moving into them
        frees nothing for them."""
        return self.occupancy.in_waiters_way(self.conflicts, held)

    def wait_for(self, here: Here) -> WaitFor:
        """Who waits for whom, from fresh knowledge and the courier's own holdings and request."""
        self.fresh()
        return WaitFor.seen_by(self.id, here.area, here.held, here.pending, self.occupancy, self.conflicts,
                               self.planner.outgoing, here.block)

    # --- plans ------------------------------------------------------------------------------------------------
    def plan(self, area: str | None, pose, target: str, avoid: Iterable[str] = ()) -> Plan | None:
        """The fastest plan to ``target`` around the areas next to what other couriers hold and wait for, else
        around the areas next to what they hold, when such a route exists; else the fastest one."""
        avoid = set(avoid)
        if self.config.plan_around and self.source is not None:
            self.fresh()
            for wanted in (True, False):
                around = self.planner.mission_plan(area, pose, target,
                                                   avoid=(self.blocked(wanted) | avoid) - {area})
                if around is not None:
                    return around
        return self.planner.mission_plan(area, pose, target, avoid=avoid)

    def retreat(self, area: str, blocked: set[str], stuck: str | None, target: str,
                rng: random.Random, push: bool = False) -> Plan | None:
        """Into a neighbouring area outside ``blocked`` (seeded random order among the free ones: a fixed choice,
        e.g. the one nearest the target, makes two couriers repeat the same moves around each other). ``push``
        (a way out that others are in): first the areas whose holders can all step aside themselves."""
        choices = [tr.target for tr in self.planner.outgoing[area] if tr.target not in blocked and tr.target != stuck]
        rng.shuffle(choices)
        if push:
            choices.sort(key=lambda into: self._stuck_blockers(into, (area,)))
        for into in choices:
            retreat = self.planner.retreat_plan(area, into, target)
            if retreat is not None:
                return retreat
        return None

    def _stuck_blockers(self, into: str, mine: Iterable[str]) -> int:
        """How many of the couriers holding an area that conflicts with ``into`` have no free neighbouring area to
        step into (`WaitFor.escapes`; this courier holding ``mine``): asking them to make way cannot help."""
        held = {**self.occupancy.held, self.id: frozenset(mine)}
        wait_for = WaitFor(held, self.occupancy.wanted, self.conflicts, self.planner.outgoing)
        return sum(1 for courier, areas in self.occupancy.held.items()
                   if courier != self.id and self.conflicts.sets_conflict((into,), areas)
                   and not wait_for.escapes(courier, ()))

    def choose_park(self) -> str | None:
        """The preferred parking station (`park_station`), or the next one (cyclically) whose area no other
        courier holds or waits for, as far as this courier knows."""
        if not self.parks:
            return None
        occupancy = self.fresh()
        busy = set().union(*occupancy.held.values(), *occupancy.wanted.values())
        first = self.parks.index(self.park_station)
        for k in range(len(self.parks)):
            park = self.parks[(first + k) % len(self.parks)]
            if self.layout.station(park).area not in busy:
                return park
        return self.park_station

    # --- holding back -----------------------------------------------------------------------------------------
    def boxes_in(self, here: Here, t: float, area: str) -> bool:
        """Whether ``area`` would take the last way out from the courier standing in the area of this courier's
        target station (it dwells there or is leaving: it must get out, and past this one, before this one can
        arrive), as far as this courier knows; for at most ``hold_back`` s in a row, only with fresh knowledge."""
        if self.source is None or self.config.hold_back <= 0.0 or here.plan is None:
            return False
        if here.plan.kind != "mission" or (self.hold_since is not None
                                           and t - self.hold_since >= self.config.hold_back):
            return False
        goal_area = self.layout.station(here.plan.target).area
        if area == goal_area:
            return False
        held = {c: frozenset(a) for c, a in self.fresh().held.items() if a and c != self.id}
        for courier, areas in held.items():
            if goal_area not in areas:
                continue
            others = set().union(*(a for c, a in held.items() if c != courier))
            exits = [tr.target for tr in self.planner.outgoing.get(goal_area, ())
                     if not self.conflicts.sets_conflict((tr.target,), others)]
            return bool(exits) and all(self.conflicts.conflicts(e, area) for e in exits)
        return False

    @property
    def holding(self) -> bool:
        """Holding back from requesting the next area."""
        return self.hold_since is not None

    def begin_hold(self, t: float) -> bool:
        """Hold back (from ``t`` if not holding back yet); whether a new hold begins."""
        if self.hold_since is None:
            self.hold_since = t
            return True
        return False

    def may_hold(self, t: float) -> bool:
        """Whether the courier may (still) wait without requesting for its block to get free (`BrainConfig.blocks`):
        for at most ``block_wait`` s in a row; then it requests the next area alone (the fallback rules)."""
        return self.hold_since is None or t - self.hold_since < self.config.block_wait

    def end_hold(self) -> None:
        self.hold_since = None

    def make_room(self, here: Here, rng: random.Random) -> Go | None:
        """Holding back at rest: step aside for a courier waiting for an area next to this one's (None: stay)."""
        self.fresh()
        waiters = self.waiters(here.held)
        if waiters and self.config.retreat:
            retreat = self.retreat(here.area, (self.blocked(True) | waiters) - {here.area}, here.next_area,
                                   here.plan.target, rng)
            if retreat is not None:
                return Go(retreat, ("retreats", "make_way"))
        return None

    def give_way(self, here: Here, rng: random.Random) -> Go | None:
        """Priority push (`BrainConfig.push`, `minifab.agents.brain.priority`): at rest, its own request blocked,
        and an older request waiting for an area it holds: withdraw and get out of that courier's way — a route
        to the target whose first area is free and out of its way, else a free neighbour out of its way, else a
        way out whose couriers can step aside themselves (they inherit the priority). None: stay."""
        if not self.config.push or self.source is None or here.pending is None or here.plan is None:
            return None
        occupancy = self.fresh()
        held, wanted = claims(occupancy, self.id, here.held, here.pending)
        older = priority.outranked_by(self.id, held, wanted, occupancy.queue, self.conflicts)
        if not older:
            return None
        theirs = set().union(*(wanted[c] for c in older))
        in_way = {a for w in theirs for a in self.conflicts.neighbours(w)} - {here.area}
        stuck, target = here.pending, here.plan.target
        blocked = self.blocked(False) | in_way | {stuck}
        blocked.discard(here.area)
        if self.config.reroute and here.plan.kind == "mission":
            alt = self.planner.mission_plan(here.area, here.pose, target, avoid=blocked)
            if alt is not None and len(alt.legs) > 1 and alt.legs[1].area != stuck:
                return Go(alt, ("give_way", "reroutes"), withdraw="give way: older request")
        if not self.config.retreat:
            return None
        retreat = self.retreat(here.area, blocked, stuck, target, rng)
        if retreat is not None:
            return Go(retreat, ("give_way", "retreats"), withdraw="give way: older request")
        movable = {tr.target for tr in self.planner.outgoing[here.area]
                   if tr.target not in in_way | {stuck} and self._stuck_blockers(tr.target, here.held) == 0}
        if movable:
            retreat = self.retreat(here.area, set(self.planner.outgoing) - movable, stuck, target, rng)
            if retreat is not None:
                return Go(retreat, ("give_way", "make_way", "retreats"), withdraw="give way: push")
        return None

    # --- waiting at rest for the pending area -------------------------------------------------------------------
    def start_wait(self, t: float, rng: random.Random) -> None:
        """A wait at rest for the pending area begins: arm the patience, restart the cycle checks."""
        self.checks = 0
        self.patience_at = t + rng.uniform(*self.config.patience)

    def next_wait_check(self, t: float, rng: random.Random) -> float:
        """When to look again while waiting: at the end of the patience, or the next cycle check if sooner."""
        when = self.patience_at if self.patience_at is not None else t + rng.uniform(*self.config.patience)
        if self.source is not None:
            when = min(when, t + rng.uniform(*self.config.check))
        return when

    def check_cycle(self, here: Here) -> CycleCheck | None:
        """With fresh knowledge (``source``), look for a wait-for cycle through this courier; its breaker yields at
        once, any member that can once it has persisted for ``escalate`` checks. None: no check, or no cycle."""
        if self.source is None:
            return None
        cycle = self.wait_for(here).cycle_through(self.id)
        if cycle is None:
            self.checks = 0
            return None
        self.checks += 1
        wait_for = self.wait_for(here)
        breaker = wait_for.breaker(cycle, None)
        act = breaker == self.id or (self.checks > self.config.escalate and wait_for.breaks(cycle, self.id))
        return CycleCheck(cycle, breaker, self.checks == 1, act)

    def patience_over(self, t: float) -> bool:
        return self.patience_at is not None and t >= self.patience_at

    def new_request(self) -> None:
        """The courier asks for another area than before: its patience periods count from zero."""
        self.impatience = 0

    def lose_patience(self, here: Here, t: float, rng: random.Random) -> Go | None:
        """Past the patience: take another way if one avoids the area and the areas next to the others; after a
        second period step aside into a free neighbour; else (None) keep the request, and its seniority."""
        stuck = here.pending
        self.impatience += 1
        self.patience_at = t + rng.uniform(*self.config.patience)
        self.fresh()
        target = here.plan.target
        if self.config.reroute and target:
            blocked = (self.blocked(False) | {stuck}) - {here.area}
            alt = self.planner.mission_plan(here.area, here.pose, target, avoid=blocked)
            if alt is not None and len(alt.legs) > 1 and alt.legs[1].area != stuck:
                return Go(alt, ("impatient", "reroutes"), withdraw="re-route: waited too long")
        if self.config.retreat and self.impatience >= 2:
            # No other way: step aside into a free neighbouring area (it may unblock a chain of waits that is
            # not a cycle, e.g. a courier waiting on two others that wait on each other), then plan again.
            retreat = self.retreat(here.area, self.blocked(True) | {stuck}, stuck, target, rng)
            if retreat is not None:
                return Go(retreat, ("impatient", "retreats"), withdraw="step aside: waited too long")
            # Boxed in, and the courier it waits for cannot move either: ask instead for a way out that only
            # couriers able to step aside are in (they see the request and make way: priority inheritance).
            movable = {tr.target for tr in self.planner.outgoing[here.area]
                       if tr.target != stuck and self._stuck_blockers(tr.target, here.held) == 0}
            if self._stuck_blockers(stuck, here.held) and movable:
                blocked = set(self.planner.outgoing) - movable
                retreat = self.retreat(here.area, blocked, stuck, target, rng)
                if retreat is not None:
                    return Go(retreat, ("impatient", "make_way", "retreats"), withdraw="push: waited too long")
        return None

    # --- deadlocks ------------------------------------------------------------------------------------------------
    def on_report(self, here: Here, since: float, cycle: tuple[str, ...], yielder: str) -> bool:
        """The protocol reports ``cycle`` (its named ``yielder``) while this courier waits for ``here.pending``
        (requested at ``since``): whether this courier yields. Reported again for the same request: the chosen
        breaker did not get out of the way (it may not know of the cycle: the protocol reports it to the node whose
        probe closed it), so this one yields if it can."""
        key = (frozenset(cycle), here.pending, since)
        seen = self.cycles_seen[key] = self.cycles_seen.get(key, 0) + 1
        if len(self.cycles_seen) > 64:
            self.cycles_seen = {key: seen}
        wait_for = self.wait_for(here)
        breaker = wait_for.breaker(cycle, yielder)
        if breaker is None:  # nobody can get out of the way by itself: the named yielder gives up its request
            if yielder != self.id and seen < 2:
                return False
        elif breaker != self.id and not (seen >= 2 and wait_for.breaks(cycle, self.id)):
            return False
        return True

    def yielded(self) -> None:
        """The courier withdrew its request for a cycle: the cycle checks start again."""
        self.checks = 0

    def escape(self, here: Here, rng: random.Random) -> Go | None:
        """At rest after yielding: re-route around busy areas, else retreat (None: back off and ask again)."""
        self.fresh()
        plan = here.plan
        stuck = here.next_area
        waiters = self.waiters(here.held)  # never into the way of a courier waiting on this one: that frees nothing
        for strict in (True, False):
            blocked = (self.blocked(strict) | waiters) - {here.area}
            if stuck is not None:
                blocked.add(stuck)
            if self.config.reroute and plan.target:
                alt = self.planner.mission_plan(here.area, here.pose, plan.target, avoid=blocked)
                if alt is not None and len(alt.legs) > 1 and alt.legs[1].area != stuck:
                    return Go(alt, ("reroutes",))
            if self.config.retreat:
                retreat = self.retreat(here.area, blocked, stuck, plan.target, rng)
                if retreat is not None:
                    return Go(retreat, ("retreats",))
        return None

    # --- after a retreat ------------------------------------------------------------------------------------------
    def pause(self, t: float, rng: random.Random) -> float:
        """A retreat came to rest at ``t``: start the pause; when to look first."""
        self.retreat_end = t
        self.pause_until = t + rng.uniform(*self.config.retreat_pause)
        first = self.pause_until
        if self.source is not None:
            first = min(first, t + rng.uniform(*self.config.check))
        return first

    def resume(self, here: Here, t: float, rng: random.Random) -> Go | float:
        """At rest after a retreat, looked at every ``check`` s: a plan to follow, or when to look again. When a
        courier waits for an area next to this one's: go on with the mission if its first area is free and out of
        that courier's way, else step aside again (make way). Otherwise, once the pause is over, plan the mission
        from here, unless its first area would close a wait-for cycle at once with a courier waiting for an area
        next to this one's; then look again, up to twice the longest pause."""
        self.fresh()
        fresh = self.source is not None
        waiters = self.waiters(here.held) if fresh else set()
        patient = t - self.retreat_end < 2.0 * self.config.retreat_pause[1]
        if not waiters and fresh and t < self.pause_until:
            return min(self.pause_until, t + rng.uniform(*self.config.check))
        plan = self.plan(here.area, here.pose, here.target)
        if plan is None:
            raise InputError(f"{self.layout.path}: courier {self.id}: no route from area {here.area!r} to station "
                             f"{here.target!r}")
        first = plan.legs[1].area if len(plan.legs) > 1 else None
        held, wanted = claims(self.occupancy, self.id, here.held, here.pending)
        others = [(c, a) for c, a in held.items() if c != self.id]
        if waiters:
            free = first is not None and first not in waiters and not any(
                self.conflicts.sets_conflict((first,), areas) for _, areas in others)
            if not free and self.config.retreat and patient:
                retreat = self.retreat(here.area, (self.blocked(True) | waiters) - {here.area}, None, here.target, rng)
                if retreat is not None:
                    return Go(retreat, ("retreats", "make_way"))
        elif fresh and patient and first is not None:
            for courier, areas in others:
                if self.conflicts.sets_conflict((first,), areas) \
                        and self.conflicts.sets_conflict(wanted.get(courier, ()), here.held):
                    return t + rng.uniform(*self.config.check)
        return Go(plan)

    # --- idle -----------------------------------------------------------------------------------------------------
    def make_way(self, here: Here, rng: random.Random) -> Go | None:
        """Idle: if another courier waits for an area next to this one, step aside into a free neighbouring area
        (an idle courier must not block a through-route forever). Boxed in (no free neighbour), ask for one out of
        the waiting couriers' way anyway: the couriers standing next to it see that request and make way in turn
        (make-way chains: idle couriers boxed in by other idle couriers), first one whose couriers can step aside."""
        occupancy = self.fresh()
        mine = self.conflicts.neighbours(here.area)
        waiting = [c for c, areas in occupancy.wanted.items() if areas & mine]
        if not waiting:
            return None
        wanted = set().union(*occupancy.wanted.values())
        blocked = self.blocked(True) | {a for w in wanted for a in self.conflicts.neighbours(w)}
        retreat = self.retreat(here.area, blocked - {here.area}, None, here.station or "", rng)
        counts: tuple[str, ...] = ("retreats",)
        if retreat is None:
            theirs = set().union(*(occupancy.wanted[c] | occupancy.held.get(c, frozenset()) for c in waiting))
            in_their_way = {a for w in theirs for a in self.conflicts.neighbours(w)}
            retreat = self.retreat(here.area, in_their_way - {here.area}, None, here.station or "", rng, push=True)
            counts = ("make_way", "retreats")
        return Go(retreat, counts, parking=True) if retreat is not None else None
