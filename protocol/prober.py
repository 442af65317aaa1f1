"""Deadlock detection: Chandy–Misra–Haas edge chasing over the wait-for edges the voters report.

Theory of operation
-------------------
Rule 1: everything about deadlock probes lives here — when each of this courier's pending requests starts a probe
round (`ProbeSchedule`), which probes were forwarded recently, and the report (`Deadlock`). Probes only produce
reports: nothing here ever changes a vote, a request or a holding, so the prober is outside the safety argument.
It reads the requester's records (their ``queued`` blockers; ``refresh_local_blockers`` reads this node's own
vote live) and never writes them otherwise.

Wait-for edges: a pending request ``R`` of courier ``P`` waits for the requests its voters named in ``Queued``
(conflicting grants that will not yield to it and older conflicting waiting requests). A probe carries a path of
pending requests, starting at its initiator's, and is sent along those edges:

==========================================  ======================================================================
a probe arrives here, ``via`` names…         this node
==========================================  ======================================================================
a finished (or unknown) request              drops it (a stale edge)
a request of the initiator (this node)       reports `Deadlock` if the cycle closes on its waiting request (at
                                             most once per ``deadlock_after`` and request); yielder = the courier of
                                             the youngest request on the path
a pending request                            forwards it through that request's blockers
a held request                               forwards it through every pending request of this courier (none: the
                                             probe ends: this courier holds and waits for nothing)
==========================================  ======================================================================

Invariants:

* Only a request pending for ``deadlock_after`` while its courier holds areas starts rounds (then doubling up to
  ``max_probe_interval``): the yielder of every cycle holds while it waits, so it still detects it
  (docs/protocol.md, "Who probes").
* A node forwards each round of an initiator's probe at most once per waiting request of its own (rounds are at
  least ``deadlock_after`` apart): at most one message per wait-for edge and round.
* ``_schedules`` has an entry for every PENDING request of the requester (armed when it asks the voters);
  entries of requests that left PENDING are dropped at the next `arm`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from minifab.protocol.config import NodeConfig
from minifab.protocol.context import NodeContext
from minifab.protocol.messages import MAX_PATH, Blocker, Probe
from minifab.protocol.outputs import Deadlock
from minifab.protocol.requester import OwnRequest, Requester, RequestState

__all__ = ["ProbeSchedule", "Prober"]

_log = logging.getLogger("minifab.protocol.node")  # the node's log, wherever in it a record arises


@dataclass
class ProbeSchedule:
    """When one pending request probes next, how often, and when it last reported a deadlock."""

    at: float  # the next probe round is due (if the courier holds areas and the request is blocked)
    interval: float  # the round period: doubles up to max_probe_interval
    reported: float = float("-inf")  # the last Deadlock this request reported


class Prober:
    """Deadlock probes of this courier's pending requests (see the module docstring)."""

    def __init__(self, ctx: NodeContext, config: NodeConfig, requester: Requester) -> None:
        self._ctx = ctx
        self._me = ctx.node_id
        self._roster_size = len(ctx.membership.roster)
        self._config = config
        self._requester = requester
        self._schedules: dict[str, ProbeSchedule] = {}  # rid -> schedule; ⊇ the requester's PENDING requests
        self._forwarded: dict[tuple[str, str, str], float] = {}  # (initiator, its rid, our rid) -> when forwarded

    def arm(self, rid: str, now: float) -> None:
        """Pending request ``rid`` was (re)sent to the voters: its first probe round is ``deadlock_after`` away."""
        stale = [r for r in self._schedules if not self._requester.is_pending(r)]
        for r in stale:
            del self._schedules[r]
        after = self._config.deadlock_after
        schedule = self._schedules.get(rid)
        if schedule is None:
            self._schedules[rid] = ProbeSchedule(now + after, after)
        else:
            schedule.at, schedule.interval = now + after, after

    def _schedule(self, own: OwnRequest) -> ProbeSchedule:
        """``own``'s probe schedule (a request adopted by a recovery or start check gets one from its creation)."""
        schedule = self._schedules.get(own.rid)
        if schedule is None:
            after = self._config.deadlock_after
            schedule = self._schedules[own.rid] = ProbeSchedule(own.created + after, after)
        return schedule

    def next_deadline(self, holding: bool) -> float | None:
        """When the next probe round is due (only a courier that holds areas probes)."""
        if not holding:
            return None
        me = self._me
        times = [self._schedule(o).at for o in self._requester.pending() if o.blocking_couriers(me)]
        return min(times) if times else None

    def tick(self, own: OwnRequest, now: float, holding: bool) -> None:
        """Tick, PENDING ``own``: start a probe round if one is due (only while the courier holds areas)."""
        if not holding:
            return
        cfg = self._config
        schedule = self._schedule(own)
        if schedule.at > now:
            return
        # Only a courier that holds areas while it waits can be on a deadlock cycle as the yielder (see
        # docs/protocol.md), so only such a request starts probe rounds, backing off to max_probe_interval.
        self._requester.refresh_local_blockers(own)
        if own.blocking_couriers(self._me):
            schedule.interval = min(max(schedule.interval, cfg.deadlock_after), cfg.max_probe_interval)
            schedule.at = now + schedule.interval
            schedule.interval *= 2
            if now - own.created >= cfg.deadlock_after:
                self._ctx.counters["probe_rounds"] += 1
                path = (Blocker(self._me, own.rid, own.ts),)
                self._send_probes(own, self._me, path, {self._me})

    def on_probe(self, msg: Probe, now: float) -> None:
        """A probe along a wait-for edge into ``msg.via``: report the cycle it closes, or forward it."""
        requests = self._requester.own
        target = requests.get(msg.via)
        if target is None or target.state not in (RequestState.PENDING, RequestState.HELD):
            return  # the edge is stale: that request is finished
        if msg.initiator == self._me:
            first = msg.path[0]
            own = requests.get(first.rid)
            if own is None or own.state is not RequestState.PENDING:
                return
            if first.rid != msg.via and target.state is not RequestState.HELD:
                return
            schedule = self._schedules[own.rid]
            if now - schedule.reported < self._config.deadlock_after:
                return
            schedule.reported = now
            youngest = max(msg.path, key=lambda b: (b.ts, b.courier))
            cycle = tuple(b.courier for b in msg.path)
            self._ctx.counters["deadlocks"] += 1
            _log.info("%s: deadlock %s, %s should yield %s", self._me, cycle, youngest.courier, youngest.rid)
            self._ctx.emit(Deadlock(cycle, youngest.courier, youngest.rid))
            return
        on_path = {b.courier for b in msg.path}
        if self._me in on_path or len(msg.path) >= min(self._roster_size, MAX_PATH):
            return
        # A pending target waits itself; a held one is kept until this courier's pending requests are granted (a
        # courier that holds and waits for nothing ends the probe here).
        waiting = [target] if target.state is RequestState.PENDING else self._requester.pending()
        for own in waiting:
            self._requester.refresh_local_blockers(own)
            # Edge chasing forwards each round of an initiator's probe once per waiting request of this node (rounds
            # are at least deadlock_after apart): at most one message per wait-for edge and round.
            key = (msg.initiator, msg.path[0].rid, own.rid)
            if now - self._forwarded.get(key, float("-inf")) < self._config.deadlock_after / 2:
                continue
            self._forwarded[key] = now
            path = (*msg.path, Blocker(self._me, own.rid, own.ts))
            self._send_probes(own, msg.initiator, path, on_path)
        if len(self._forwarded) > 4 * self._roster_size**2:
            horizon = now - self._config.deadlock_after
            self._forwarded = {k: t for k, t in self._forwarded.items() if t >= horizon}

    def _send_probes(self, own: OwnRequest, initiator: str, path: tuple[Blocker, ...], on_path: set[str]) -> None:
        ctx = self._ctx
        for blocker in sorted(own.blocking(self._me), key=lambda b: (b.courier, b.rid)):
            if blocker.courier == initiator or blocker.courier not in on_path:
                ctx.counters["probes"] += 1
                ctx.send(blocker.courier, Probe(self._me, ctx.clock, initiator, path, blocker.rid))
