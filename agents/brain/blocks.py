"""The block reservation of `CourierBrain`: an opt-in coordination policy (`BrainConfig.blocks`).

With it, the request for the next area A_{i+1} of a plan is one atomic request for the plan's areas up to the next
place where a courier may wait (`minifab.layouts.analysis.wait_areas`: a waiting place or a queue area) or the plan's
last area: a courier with a granted block drives through it without stopping for a grant (docs/fleet-sim.md
"The coordination policy"). The brain keeps the block of its pending request in ``pending_block`` (``pending`` is
its first area) and withdraws the whole block. A block that conflicts with what another courier holds is not
requested from a waiting place: the courier holds back (HOLD wakes) for at most ``block_wait`` s
(`Liveness.may_hold`); elsewhere, or after that, it requests A_{i+1} alone.

Pure functions over the brain's state, passed explicitly; the brain calls them and keeps the state.
"""

from __future__ import annotations

from collections.abc import Set
from typing import TYPE_CHECKING

from minifab.agents import recording as rec
from minifab.agents.brain.actions import BrainOutput, RequestAreas, WithdrawRequest

if TYPE_CHECKING:
    from minifab.agents.brain.config import BrainConfig
    from minifab.agents.brain.liveness import Liveness
    from minifab.agents.planning.planner import Plan, RoutePlanner
    from minifab.protocol.conflicts import ConflictRelation

__all__ = ["block_ahead", "request", "withdraw"]


def block_ahead(config: BrainConfig, plan: Plan | None, leg: int, held: Set[str], planner: RoutePlanner,
                conflicts: ConflictRelation, liveness: Liveness) -> tuple[frozenset[str], bool]:
    """The areas to request with the next one, and whether they are free.

    Parameters
    ----------
    config : BrainConfig
        The brain's tunables; without ``blocks`` there is no block.
    plan : Plan or None
        The plan the courier follows (None: none, no block).
    leg : int
        The index of the plan's active leg; the block starts at the next one.
    held : set of str
        The areas the courier holds: the block ends before the first of them.
    planner : RoutePlanner
        The courier's planner (`RoutePlanner.wait_areas`: where a courier may wait, computed once).
    conflicts : ConflictRelation
        The layout's conflict relation.
    liveness : Liveness
        The courier's liveness rules: what it knows of the other couriers (`Liveness.fresh`, only with a
        ``source``).

    Returns
    -------
    tuple of (frozenset of str, bool)
        The plan's next areas up to and including the first where the courier may wait (or the plan's last area),
        stopping before a held one (empty without ``config.blocks`` or a plan); and whether the block is free: it
        conflicts with nothing another courier holds, as far as known (a single area is always free).
    """
    if not config.blocks or plan is None:
        return frozenset(), True
    wait = planner.wait_areas(conflicts)
    block = []
    for step in plan.legs[leg + 1:]:
        if step.area in held:
            break
        block.append(step.area)
        if step.area in wait:
            break
    if len(block) > 1 and liveness.source is not None:
        others = set().union(*liveness.fresh().held.values())
        if conflicts.sets_conflict(block, others):
            return frozenset(block), False  # somebody is in the way: wait unrequested (`Liveness.may_hold`)
    return frozenset(block), True


def request(t: float, courier: str, area: str, block: frozenset[str]) -> BrainOutput:
    """One atomic request for ``block``: its action and its records, ``area`` first.

    Parameters
    ----------
    t : float
        The time stamp of the records (s).
    courier : str
        The requesting courier's id.
    area : str
        The area the courier waits for first (``pending``); one of ``block``.
    block : frozenset of str
        Every area of the request (``pending_block``; ``{area}`` without the block reservation).

    Returns
    -------
    BrainOutput
        A `RequestAreas` for ``block`` and a request record per area: ``area``, then the others sorted.
    """
    records = [rec.Request(t, courier, a) for a in (area, *sorted(block - {area}))]
    return BrainOutput(actions=[RequestAreas(block)], records=records)


def withdraw(t: float, courier: str, block: frozenset[str], reason: str, request_id: str | None = None
             ) -> BrainOutput:
    """Give up the pending request for ``block``, the whole block at once.

    Parameters
    ----------
    t : float
        The time stamp of the records (s).
    courier : str
        The withdrawing courier's id.
    block : frozenset of str
        Every area of the pending request.
    reason : str
        Why, as the withdraw records give it.
    request_id : str or None, optional
        The pending request's id if known (else the runtime looks it up, `WithdrawRequest`).

    Returns
    -------
    BrainOutput
        A `WithdrawRequest` for ``block`` and a withdraw record per area, sorted.
    """
    return BrainOutput(actions=[WithdrawRequest(block, request_id)],
                       records=[rec.Withdraw(t, courier, a, reason) for a in sorted(block)])
