"""Occupancy views: the committee tells the nodes outside it what it granted and queues, for planning only.

A courier's brain (agents layer) plans around what the others hold and wait for. A committee voter knows it from its
own tables (`Voter.voter_view`); a node outside the committee has an empty voter, so the committee publishes its view
to it (``OccupancyView`` messages, docs/protocol.md "Occupancy views"). Nothing here enters the safety argument: a
view only steers which areas a courier asks for and when, never what it may enter (that is `Granted`).

Theory of operation
-------------------
Two objects, one per side, each with its own state; the node (``node.py``) calls them at the end of every event
(`ViewPublisher.publish`), hands them received views (`ViewBoard.on_view`) and includes their deadlines in
`next_deadline`.

`ViewPublisher` (a committee voter, when the roster has nodes outside the committee)::

    state        event                                        effect
    ----------   ------------------------------------------   -----------------------------------------------
    quiet        the voter abstains (start check, lost state)  nothing is sent; the next refresh is due at once
    due refresh  ``now ≥ refresh_at``                          the view to *every* node outside the committee;
                                                               ``refresh_at = now + view_refresh``
    changed      ``view_version`` moved and ``now ≥ last +     the view to this voter's *own* share of them
                 view_interval``                                (non-members ``i`` with ``i mod K`` = its index)

So a change reaches each non-member within ``view_interval`` (100 ms) from one voter, bursts of changes are
coalesced into one view per interval per voter, and every voter refreshes every non-member every ``view_refresh``
(1 s): a lost view, a node that started late or a voter that went quiet is caught up within a second. Each view
carries ``(inc, serial)``: the voter's incarnation and a counter of its views in it; and ``done``: the requests that
finished at this voter within the last refresh period (`Voter.finished`: released — also one it never saw, thrifty
—, below a low-water mark, force-released; a finish is a change).

`ViewBoard` (a node outside the committee): the newest view of each voter (by ``(inc, serial)``; an older one is
ignored — a voter's incarnation only grows — unless the kept one is 30 s old, `REGRESSION_AFTER`). The occupancy view
is the **merge of the fresh views** (received within ``view_stale_after``, 3 s; if none is, the most recent one),
without the requests a view said ``done`` (hidden while a kept view shows them, and for at least 3 s): so a release
shows at once, from the voter of the receiver's share, although the other voters' views may be a refresh period
old. A request is shown granted if any of them grants it (with the intersection of their areas: areas only shrink),
else waiting if any of them queues it. A merge rather than one voter's view because, with thrifty requests, a request
first reaches only a quorum of the committee: any single voter misses some of the others' requests.

Invariants: the board's result is rebuilt only when an included view's content or the set of included views
changes (and only when read: a burst of views between two reads is merged once), so `ViewBoard.view` returns the
same object until then (the agents layer caches on identity); the
publisher never sends while its voter abstains (its tables are not trustworthy then).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Collection
from dataclasses import dataclass

from minifab.protocol.config import NodeConfig
from minifab.protocol.context import NodeContext
from minifab.protocol.messages import (
    MAX_MESSAGE_BYTES,
    MAX_VIEW_ENTRIES,
    MalformedMessage,
    OccupancyView,
    encode,
    request_owner,
)
from minifab.protocol.voter import ViewEntries, Voter, VoterView

__all__ = ["EMPTY_VIEW", "REGRESSION_AFTER", "ViewBoard", "ViewPublisher", "fit_view"]

EMPTY_VIEW: VoterView = ((), ())
"""No grant, no waiting request."""
REGRESSION_AFTER = 10
"""A view ordered at or below the kept one of its voter is ignored unless the kept one is this many
``view_stale_after`` old (30 s): a voter's incarnation only grows (a restart, a recovery after lost state resume it
above what every peer saw), so an older order is a late or repeated view; the fallback only keeps a voter whose
numbering did restart (a store replaced outside the protocol) from being ignored for good."""

_Entry = tuple[str, int, frozenset[str]]


def fit_view(message: OccupancyView) -> tuple[OccupancyView, bytes]:
    """``message`` and its wire form, or, if that would exceed the message bound, the same view with its oldest
    finished requests, then its youngest waiting requests, then grants left out until it fits (a view is for
    planning only: a cut one still helps)."""
    grants, queue = message.grants[:MAX_VIEW_ENTRIES], message.queue[:MAX_VIEW_ENTRIES]
    done = message.done[-MAX_VIEW_ENTRIES:]
    while True:
        candidate = OccupancyView(message.sender, message.lc, message.inc, message.serial, grants, queue, done)
        try:
            data = encode(candidate)
            if len(data) <= MAX_MESSAGE_BYTES:
                return candidate, data
        except MalformedMessage:
            pass
        if done:
            done = done[len(done) // 2 + 1 :]  # the oldest first: the receivers have most likely heard of them
        elif queue:
            queue = queue[: len(queue) // 2]
        else:
            grants = grants[: len(grants) // 2]


class ViewPublisher:
    """A committee voter's publication of its occupancy view to the nodes outside the committee."""

    def __init__(self, ctx: NodeContext, config: NodeConfig, voter: Voter) -> None:
        membership = ctx.membership
        self._ctx = ctx
        self._config = config
        self._voter = voter
        outside = tuple(n for n in membership.roster if n not in membership.voters)
        self.targets: tuple[str, ...] = outside if membership.is_voter else ()
        index = membership.voters.index(ctx.node_id) if membership.is_voter else 0
        share = len(membership.voters)
        self.share: tuple[str, ...] = tuple(n for i, n in enumerate(self.targets) if i % share == index)
        voter.track_finished = bool(self.targets)
        self._done: deque[tuple[float, str]] = deque()  # (when, rid) of the requests finished lately
        self._serial = 0
        self._sent_version = -1  # the voter's view version last sent to this voter's share
        self._last = float("-inf")  # when a view last went to this voter's share
        self._refresh_at: float | None = None  # None: due at once (first time, or after abstaining)

    def publish(self, now: float) -> None:
        """Send what is due by ``now`` (called at the end of every event)."""
        if not self.targets:
            return
        if self._voter.abstaining:
            self._refresh_at = None
            return
        if self._refresh_at is None or now >= self._refresh_at:
            self._send(self.targets, now)
            self._refresh_at = now + self._config.view_refresh
        elif self._voter.view_version != self._sent_version and now >= self._last + self._config.view_interval:
            self._send(self.share, now)

    def next_deadline(self) -> float | None:
        """When `publish` next has something to send (None: nothing, e.g. no node is outside the committee)."""
        if not self.targets or self._voter.abstaining or self._refresh_at is None:
            return None
        if self._voter.view_version != self._sent_version:
            return min(self._refresh_at, self._last + self._config.view_interval)
        return self._refresh_at

    def _send(self, targets: tuple[str, ...], now: float) -> None:
        ctx, voter = self._ctx, self._voter
        grants, queue = voter.view_entries()
        done = self._recently_finished(now, {e[0] for table in (grants, queue) for e in table})
        self._serial += 1
        message, data = fit_view(
            OccupancyView(ctx.node_id, ctx.clock, ctx.incarnation, self._serial, grants, queue, done)
        )
        if message.grants != grants or message.queue != queue or message.done != done:
            ctx.counters["view_truncated"] += 1
        ctx.send_each(targets, message, data)
        self._sent_version = voter.view_version
        self._last = now

    def _recently_finished(self, now: float, present: set[str]) -> tuple[str, ...]:
        """The requests finished here within the last refresh period (and a coalescing interval), oldest first:
        every node outside the committee hears of each in the next view it gets from this voter."""
        done, keep = self._done, self._config.view_refresh + self._config.view_interval
        for rid in self._voter.finished:
            done.append((now, rid))
        self._voter.finished.clear()
        while done and done[0][0] + keep < now:
            done.popleft()
        return tuple(dict.fromkeys(rid for _, rid in done if rid not in present))


@dataclass
class _Received:
    """The newest view of one voter and when it arrived (receiver's time)."""

    order: tuple[int, int]  # (inc, serial)
    at: float
    entries: ViewEntries


class ViewBoard:
    """What a node outside the committee knows of the committee's grants and queues (see the module docstring)."""

    def __init__(self, ctx: NodeContext, config: NodeConfig) -> None:
        self._ctx = ctx
        self._config = config
        self._views: dict[str, _Received] = {}
        self._gone: dict[str, float] = {}  # requests a voter said finished → when (kept while shown, or 3 s)
        self._included: tuple[str, ...] = ()
        self._view: VoterView = EMPTY_VIEW
        self._merge_at: float | None = None  # the time of the change not merged yet (None: `_view` is current)

    @property
    def view(self) -> VoterView:
        """The merged view as (courier, areas), oldest request first; the same object until it changes. Merged
        when read (a burst of views between two reads costs one merge), as of the last view or tick."""
        if self._merge_at is not None:
            self._merge(self._merge_at)
        return self._view

    @property
    def sources(self) -> tuple[str, ...]:
        """The voters whose views the merged view is built from now."""
        return self._included

    def on_view(self, msg: OccupancyView, now: float) -> None:
        """A voter's view arrived (the node checked that its sender is a committee voter)."""
        old = self._views.get(msg.sender)
        order = (msg.inc, msg.serial)
        if old is not None and order <= old.order and old.at + REGRESSION_AFTER * self._config.view_stale_after > now:
            self._ctx.ignore("old_view")  # reordered, duplicated, or late from an older incarnation
            return
        entries = (msg.grants, msg.queue)
        self._views[msg.sender] = _Received(order, now, entries)
        gone = [rid for rid in msg.done if rid not in self._gone]
        self._gone.update(dict.fromkeys(gone, now))
        if len(self._gone) > 4 * MAX_VIEW_ENTRIES:
            self._merge(now)  # a board nobody reads still forgets old finishes (bounded memory)
        self._update(now, force=old is None or old.entries != entries or bool(gone))

    def tick(self, now: float) -> None:
        """Leave out the views that went stale."""
        self._update(now, force=False)

    def next_deadline(self) -> float | None:
        """When an included view goes stale and the merge changes (None: never by itself)."""
        if len(self._included) < 2:
            return None  # the last fresh view is kept when it goes stale: nothing changes
        return min(self._views[v].at for v in self._included) + self._config.view_stale_after

    def _update(self, now: float, force: bool) -> None:
        stale_after = self._config.view_stale_after
        fresh = tuple(sorted(v for v, r in self._views.items() if r.at + stale_after > now))
        if not fresh and self._views:
            fresh = (max(self._views, key=lambda v: (self._views[v].at, v)),)
        if fresh == self._included and not force:
            return
        self._included = fresh
        self._merge_at = now

    def _merge(self, now: float) -> None:
        self._merge_at = None
        stale_after = self._config.view_stale_after
        shown = {e[0] for r in self._views.values() for table in r.entries for e in table}
        for rid in [r for r, at in self._gone.items() if r not in shown and at + stale_after <= now]:
            del self._gone[rid]  # no kept view shows it, and a late view of before its finish is stale by now
        merged = _merge([self._views[v].entries for v in self._included], self._gone.keys())
        if merged != self._view:
            self._view = merged


def _merge(views: list[ViewEntries], gone: Collection[str]) -> VoterView:
    """Grants and queues of several voters as one view, without the requests some voter said finished (``gone``):
    granted if any grants it (areas: their intersection), otherwise waiting if any queues it; oldest first."""
    granted: dict[str, _Entry] = {}
    for grants, _ in views:
        for rid, ts, areas in grants:
            if rid in gone:
                continue
            seen = granted.get(rid)
            granted[rid] = (rid, ts, areas if seen is None else seen[2] & areas)
    waiting: dict[str, _Entry] = {}
    for _, queue in views:
        for rid, ts, areas in queue:
            if rid not in granted and rid not in gone:
                seen = waiting.get(rid)
                waiting[rid] = (rid, ts, areas if seen is None else seen[2] & areas)

    def ordered(entries: dict[str, _Entry]) -> tuple[tuple[str, frozenset[str]], ...]:
        rows = sorted((ts, request_owner(rid), rid, areas) for rid, ts, areas in entries.values())
        return tuple((courier, areas) for _, courier, _, areas in rows if areas)

    return ordered(granted), ordered(waiting)
