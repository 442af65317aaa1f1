"""The coordination policy of `CourierBrain`: whether, and what, to request when the plan needs its next area.

One decision, taken every time the courier would reserve ahead (on entering an area, and on every HOLD check while
it holds back), from the courier's own state (`Here`) and what it knows of the others (`Liveness.fresh`). The rules,
in the order they apply (docs/fleet-sim.md, "The coordination policy"):

1. **Do not box in the courier leaving the target station** (`Liveness.boxes_in`, at most ``hold_back`` s): wait.
2. **Blocks** (`BrainConfig.blocks`, `minifab.agents.brain.blocks`): the request runs up to the next place where a
   courier may wait; at a waiting place a block that somebody is in is not requested: wait there unrequested, at
   most ``block_wait`` s; elsewhere request the next area alone.
2b. **Pass through** (`BrainConfig.through`): when waiting in the next area would be in somebody's way
   (`blocks_somebody`: it conflicts with an area another courier waits for, or with every free way out of the area
   another courier rests in), the request runs on to the first area where waiting blocks nobody (`through_block`,
   at most ``through_limit`` areas), atomically; while those further areas are not free the courier holds back, at
   most ``hold_back`` s, then requests the next area alone.
3. **Close no wait-for cycle** (`BrainConfig.avoid_cycles`): a request that would close a cycle of couriers each
   waiting for an area the next one holds, as far as the courier knows (`WaitFor.cycle_through` with the request
   added), is not made. At rest on a mission the courier re-routes around the areas next to what the cycle's other
   members hold, when such a route exists (its first request is decided again); else it holds back, unrequested,
   stepping aside meanwhile for a courier that waits for its area (`Liveness.make_room`); moving, it decides once
   at rest. A hold lasts at most ``hold_back`` s in a row (a re-route or a step aside starts a new plan, and a new
   hold).
4. Else **request** the next area (with its block, if free).

Past its time bound a hold ends in a request: the deadlock rules (`minifab.agents.brain.liveness`: the courier's own
cycle checks and the protocol's probes, then the named breaker yields) are the safety net, and the brain counts
each use (``deadlocks``) beside the cycles avoided here (``avoided``). The priority push (`BrainConfig.push`,
`minifab.agents.brain.priority`) acts later, while the courier waits at rest for its request (`Liveness.give_way`).
Pure: the brain executes the decision.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from minifab.agents.brain import blocks
from minifab.agents.brain.waitfor import WaitFor

if TYPE_CHECKING:
    from minifab.agents.brain.config import BrainConfig
    from minifab.agents.brain.liveness import Here, Liveness
    from minifab.agents.planning.planner import Plan, RoutePlanner
    from minifab.protocol.conflicts import ConflictRelation

__all__ = ["Decision", "Hold", "Request", "Reroute", "blocks_somebody", "closes_cycle", "next_request", "through_block"]


@dataclass(frozen=True, slots=True)
class Request:
    """Request the next area, with the rest of ``block`` (empty: the next area alone)."""

    block: frozenset[str] = frozenset()


@dataclass(frozen=True, slots=True)
class Hold:
    """Request nothing yet; look again every ``check`` s. ``rule``: "box-in", "block", "through" or "cycle"."""

    rule: str


@dataclass(frozen=True, slots=True)
class Reroute:
    """Follow ``plan`` instead (it avoids the cycle's areas)."""

    plan: Plan


Decision = Request | Hold | Reroute


def closes_cycle(liveness: Liveness, here: Here, area: str, block: Iterable[str] = ()) -> tuple[str, ...] | None:
    """The wait-for cycle through the courier that a request for ``area`` would close at once.

    Parameters
    ----------
    liveness : Liveness
        The courier's liveness rules: its knowledge of the others (None is returned without a ``source``).
    here : Here
        Where the courier stands and what it holds (its pending request, if any, is replaced by this one).
    area : str
        The area the request is for.
    block : iterable of str, optional
        The rest of the request's areas (the block reservation).

    Returns
    -------
    tuple of str or None
        The cycle, starting with this courier (`WaitFor.cycle_through`), or None: none as far as known.
    """
    if liveness.source is None or not liveness.config.avoid_cycles:
        return None
    wait_for = WaitFor.seen_by(liveness.id, here.area, here.held, area, liveness.fresh(), liveness.conflicts,
                               liveness.planner.outgoing, block)
    return wait_for.cycle_through(liveness.id)


def _around(liveness: Liveness, here: Here, area: str, cycle: tuple[str, ...]) -> Plan | None:
    """A mission plan from where the courier rests avoiding ``area`` and the areas next to what the cycle's other
    members hold (None: none). Its own first request goes through the policy again (and may be held back)."""
    plan = here.plan
    if plan is None or plan.kind != "mission" or not liveness.config.reroute:
        return None
    held = liveness.occupancy.held
    avoid = {area}
    for member in cycle[1:]:
        for theirs in held.get(member, ()):
            avoid |= liveness.conflicts.neighbours(theirs)
    avoid.discard(here.area)
    alt = liveness.planner.mission_plan(here.area, here.pose, plan.target, avoid=avoid)
    if alt is None or len(alt.legs) < 2 or alt.legs[1].area == area:
        return None
    return alt


def blocks_somebody(liveness: Liveness, here: Here, area: str) -> bool:
    """Whether a courier waiting in ``area`` would be in somebody's way, as far as known: ``area`` conflicts with
    what another courier waits for, or with every free way out of the one area another courier rests in (its way
    out free of what the others but this courier hold)."""
    occupancy = liveness.occupancy
    conflicts = liveness.conflicts
    if any(c != liveness.id and conflicts.sets_conflict((area,), wanted) for c, wanted in occupancy.wanted.items()):
        return True
    held = {c: a for c, a in occupancy.held.items() if a and c != liveness.id}
    near = conflicts.neighbours(area)
    for courier, areas in held.items():
        if len(areas) != 1:
            continue
        (rests,) = areas
        exits = [tr.target for tr in liveness.planner.outgoing.get(rests, ()) if tr.certificate is not None]
        if not exits or not any(e in near for e in exits):
            continue
        others = set().union(*(a for c, a in held.items() if c != courier))
        free = [e for e in exits if not conflicts.sets_conflict((e,), others)]
        if free and all(e in near for e in free):
            return True
    return False


def through_block(config: BrainConfig, here: Here, area: str, liveness: Liveness) -> tuple[frozenset[str], bool]:
    """Rule 2' (`BrainConfig.through`): the plan's next areas from ``area`` up to the first where waiting blocks
    nobody (`blocks_somebody`), or the plan's end, at most ``through_limit``; and whether the areas after ``area``
    are free of what the others hold. ``({area}, True)`` when ``area`` itself blocks nobody."""
    if not config.through or liveness.source is None or here.plan is None:
        return frozenset({area}), True
    liveness.fresh()
    block: list[str] = []
    for step in here.plan.legs[here.leg + 1:here.leg + 1 + config.through_limit]:
        if step.area in here.held:
            break
        block.append(step.area)
        if not blocks_somebody(liveness, here, step.area):
            break
    if len(block) <= 1:
        return frozenset({area}), True
    others = set().union(*(a for c, a in liveness.occupancy.held.items() if c != liveness.id))
    return frozenset(block), not liveness.conflicts.sets_conflict(block[1:], others)


def next_request(config: BrainConfig, here: Here, t: float, area: str, at_rest: bool, planner: RoutePlanner,
                 conflicts: ConflictRelation, liveness: Liveness) -> Decision:
    """What to do for the plan's next area (the module docstring's rules 1–4, with 2b).

    Parameters
    ----------
    config : BrainConfig
        The brain's tunables (``blocks``, ``avoid_cycles``, ``hold_back``, ``block_wait``).
    here : Here
        Where the courier stands, what it holds and plans (no pending request).
    t : float
        The time (s, the runtime's clock).
    area : str
        The plan's next area.
    at_rest : bool
        Whether the courier is at rest (only then may it re-route: its pose is known).
    planner : RoutePlanner
        The courier's planner (waiting places, routes).
    conflicts : ConflictRelation
        The layout's conflict relation.
    liveness : Liveness
        The courier's liveness rules and the state of its holds (``hold_since``).

    Returns
    -------
    Request, Hold or Reroute
        The decision for the brain to execute.
    """
    if liveness.boxes_in(here, t, area):
        return Hold("box-in")
    block, free = blocks.block_ahead(config, here.plan, here.leg, here.held, planner, conflicts, liveness)
    if not free and here.area in planner.waiting_places(conflicts) and liveness.may_hold(t):
        return Hold("block")
    block = block if free else frozenset()
    if not block:
        passing, free = through_block(config, here, area, liveness)
        if len(passing) > 1:
            if not free and (liveness.hold_since is None or t - liveness.hold_since < config.hold_back):
                return Hold("through")
            block = passing if free else frozenset()
    since = liveness.hold_since
    if since is None or t - since < config.hold_back:
        cycle = closes_cycle(liveness, here, area, block)
        if cycle is not None:
            if not at_rest:
                return Hold("cycle")  # decide at rest, where a re-route can start
            alt = _around(liveness, here, area, cycle)
            return Reroute(alt) if alt is not None else Hold("cycle")
    return Request(block)
