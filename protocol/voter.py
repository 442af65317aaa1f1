"""The voter side of a node: the ballots of every request it heard of, who gets its vote, and who must yield.

Theory of operation
-------------------
Rule 1: everything that affects this node's votes lives here — the grants and the queue (`Ballot`s in two
area-indexed tables), the vote counter, the tombstones and low-water marks that stop late duplicates, and the
inquiries that ask younger grants to yield. A non-voter has empty tables (the node never hands it a ``Request``,
``Release``, ``Relinquish`` or ``Held``).

One ballot's sub-machine (per request id, at this voter)::

    from       event                                                   to         effect
    --------   -----------------------------------------------------   --------   ----------------------------------
    (none)     Request, not stale (forced incarnation, tombstone or    WAITING    `_schedule`; Queued if it still
               below the low-water mark)                                          waits
    WAITING    no conflicting grant of another courier and no older    GRANTED    new vote number, persisted; Grant
               conflicting waiting request of another courier
    GRANTED    Request again                                           GRANTED    the same Grant again
    GRANTED    Relinquish(g), g its vote number, current incarnation   WAITING    vote deleted; `_schedule`
    GRANTED    Held(g)                                                 GRANTED    held: never inquired again
    any        Release(keep), areas ∩ keep ≠ ∅                         same       areas ∩= keep; ReleaseAck
    any        Release(keep), areas ∩ keep = ∅                         (none)     deleted + tombstone; ReleaseAck
    any        low-water mark above its seq / force-release of it      (none)     deleted

Invariants:

* **Voter invariant** (docs/protocol.md, safety argument, step 1): no two grants of different couriers have
  conflicting areas. `_schedule` grants only a ballot that conflicts with no grant of another courier; areas only
  shrink. Every grant is written to the batch before its ``Grant`` is sent (the node commits first).
* Vote numbers are unique: ``_next_grant`` > every number given (persisted, meta ``next_grant``).
* Priority is age ``(ts, courier)``: a waiting ballot never overtakes an older conflicting waiting one (no
  starvation); only younger, not-held grants are asked to yield (`Inquire`), for an older waiting request.
* ``_status[rid]`` is exact for every waiting ballot not in ``_dirty`` (see `_schedule`).
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictIndex, ConflictRelation
from minifab.protocol.context import Incarnations, NodeContext
from minifab.protocol.messages import (
    MAX_PATH,
    MAX_VIEW_ENTRIES,
    Blocker,
    Grant,
    Held,
    Inquire,
    Message,
    Queued,
    Release,
    ReleaseAck,
    Relinquish,
    Request,
    request_id,
    request_owner,
    request_seq,
)
from minifab.protocol.requester import RetransmitTimeout
from minifab.protocol.store import Batch

__all__ = ["Ballot", "ViewEntries", "Voter", "VoterView"]

VoterView = tuple[tuple[tuple[str, frozenset[str]], ...], tuple[tuple[str, frozenset[str]], ...]]
"""This voter's grants and queue as (courier, areas), oldest first (`Voter.voter_view`)."""
ViewEntries = tuple[tuple[tuple[str, int, frozenset[str]], ...], tuple[tuple[str, int, frozenset[str]], ...]]
"""This voter's grants and queue as (rid, ts, areas), oldest first (`Voter.view_entries`)."""


@dataclass
class Ballot:
    """A request as one voter sees it: waiting (``grant is None``) or granted with vote number ``grant``."""

    rid: str
    requester: str
    inc: int  # the requester's newest incarnation that asked for it (a relinquish from an older one is void)
    seq: int
    ts: int
    areas: frozenset[str]  # only shrinks
    grant: int | None = None
    held: bool = False  # the requester told us it holds (so inquiring is pointless)
    silent: bool = False  # installed for a maybe-held request after lost state: blocks, never sent as a vote
    inquire_at: float | None = None  # next Inquire due (None: not asking)
    inquire_backoff: float = 0.0
    echo_at: float | None = None  # restored vote: re-sent until the requester shows it knows (None: it does)
    echo_backoff: float = 0.0

    @property
    def priority(self) -> tuple[int, str]:
        """Age: older first; the courier id breaks ties (a total order)."""
        return (self.ts, self.requester)

    def record(self) -> dict[str, Any]:
        """The persisted form of a grant (table ``grants``)."""
        return {
            "requester": self.requester,
            "inc": self.inc,
            "seq": self.seq,
            "ts": self.ts,
            "areas": sorted(self.areas),
            "grant": self.grant,
            **({"silent": True} if self.silent else {}),
        }


class Voter:
    """This node's votes (see the module docstring for the ballot sub-machine and its invariants)."""

    def __init__(
        self,
        ctx: NodeContext,
        config: NodeConfig,
        conflicts: ConflictRelation,
        rto: RetransmitTimeout,
        incarnations: Incarnations,
    ) -> None:
        self._ctx = ctx
        self._me = ctx.node_id
        self._config = config
        self.conflicts = conflicts
        self._rto = rto
        self._incarnations = incarnations
        # rid -> ballot, indexed by area: scheduling looks only at ballots that can conflict (same order as a scan).
        # A rid is in at most one of the two tables.
        self._grants: ConflictIndex = ConflictIndex(conflicts, self._voter_tables_changed)
        self._waiting: ConflictIndex = ConflictIndex(conflicts, self._voter_tables_changed)
        # waiting rid -> (an older conflicting waiting request exists, rids of the conflicting grants), kept by
        # `_schedule` for the waiting requests not in `_dirty` (those near a change of either table since)
        self._status: dict[str, tuple[bool, tuple[str, ...]]] = {}
        self._dirty: set[str] = set()
        self._view: VoterView | None = None  # cache of `voter_view` (None: changed since)
        self._entries: ViewEntries | None = None  # cache of `view_entries` (None: changed since)
        self.view_version = 0  # grows whenever a grant or a waiting request changes (occupancy.py publishes then)
        self.track_finished = False  # record `finished` (set by the publisher when someone reads it)
        # requests finished here since the publisher last took them (a view's ``done``); bounded like a view (a
        # voter that abstains sends none for as long as it abstains, and its first view after carries at most this)
        self.finished: deque[str] = deque(maxlen=MAX_VIEW_ENTRIES)
        self._tombs: dict[str, set[int]] = {}  # requester -> finished seqs ≥ its low-water mark (persisted)
        self._low_water: dict[str, int] = {}  # requester -> every lower seq is finished (persisted, only grows)
        self._next_grant = 0  # the next vote number (persisted as meta next_grant)
        self.abstaining = False  # start check or lost state (recovery.py): answer no request, grant nothing
        self.own_maybe: Callable[[], list[frozenset[str]]] = list  # areas of this courier's maybe-held requests
        self._unheard: list[Request] = []  # this node's own requests ignored while abstaining (never re-sent)

    # -------------------------------------------------------------------------------------- shared plumbing
    @property
    def counters(self) -> Counter[str]:
        """The node's counters."""
        return self._ctx.counters

    @property
    def _batch(self) -> Batch:
        return self._ctx.batch

    def _send(self, to: str, message: Message) -> None:
        self._ctx.send(to, message)

    # ------------------------------------------------------------------------------------------------ views
    def voter_grants(self) -> dict[str, tuple[str, frozenset[str]]]:
        """The grants this voter holds: request id → (courier, areas)."""
        return {rid: (b.requester, b.areas) for rid, b in self._grants.items()}

    def voter_view(self) -> VoterView:
        """This voter's grants and queue as (courier, areas), oldest request first; the same object until a grant
        or a waiting request changes."""
        if self._view is None:
            self._view = (
                tuple((b.requester, b.areas) for b in sorted(self._grants.values(), key=lambda b: b.priority)),
                tuple((b.requester, b.areas) for b in sorted(self._waiting.values(), key=lambda b: b.priority)),
            )
        return self._view

    def view_entries(self) -> ViewEntries:
        """This voter's grants and queue as ``(rid, ts, areas)``, oldest request first: what an ``OccupancyView``
        carries (``occupancy.py``); the same object until a grant or a waiting request changes."""
        if self._entries is None:
            grants, waiting = (
                tuple((b.rid, b.ts, b.areas) for b in sorted(table.values(), key=lambda b: b.priority))
                for table in (self._grants, self._waiting)
            )
            self._entries = (grants, waiting)
        return self._entries

    def snapshot_grants(self) -> list[dict[str, Any]]:
        """The ``voter_grants`` of a snapshot."""
        return [
            {"request_id": b.rid, "courier": b.requester, "areas": sorted(b.areas), "grant": b.grant}
            for b in sorted(self._grants.values(), key=lambda b: b.priority)
        ]

    def snapshot_queue(self) -> list[dict[str, Any]]:
        """The ``voter_queue`` of a snapshot."""
        return [
            {"request_id": b.rid, "courier": b.requester, "areas": sorted(b.areas)}
            for b in sorted(self._waiting.values(), key=lambda b: b.priority)
        ]

    @property
    def next_grant(self) -> int:
        """The next vote number (every number given is lower)."""
        return self._next_grant

    def about(
        self, courier: str
    ) -> tuple[list[tuple[str, int, frozenset[str]]], list[tuple[str, int, frozenset[str]]], int]:
        """What this voter knows of ``courier``'s requests (a `SyncState` answer, recovery.py): its grants
        ``(rid, ts, areas)``, its waiting ballots, and one past the highest request seq of it known here."""
        grants = [(b.rid, b.ts, b.areas) for b in self._grants.values() if b.requester == courier]
        waits = [(b.rid, b.ts, b.areas) for b in self._waiting.values() if b.requester == courier]
        seqs = [b.seq for t in (self._grants, self._waiting) for b in t.values() if b.requester == courier]
        seqs.extend(self._tombs.get(courier, ()))
        top = max(seqs, default=-1) + 1
        return grants, waits, max(top, self._low_water.get(courier, 0))

    def resume_numbers(self, seen: int) -> None:
        """After a recovery: vote numbers continue above ``seen`` (one past the highest any peer received)."""
        if seen > self._next_grant:
            self._next_grant = seen
        self._batch.set_meta("next_grant", self._next_grant)

    def conflicts_with_grants(self, courier: str, areas: frozenset[str]) -> bool:
        """Whether a grant here of another courier than ``courier`` conflicts with ``areas``."""
        probe = Ballot("", courier, 0, 0, 0, areas)
        return any(True for _ in self._conflicting(probe, self._grants))

    def install(
        self, rid: str, courier: str, ts: int, areas: frozenset[str], now: float, silent: bool = False
    ) -> None:
        """After a recovery or start check: request ``rid`` of ``courier`` is held or maybe held; hold a grant for it
        here so that this voter never grants against a vote it may have forgotten. One that conflicts with a grant
        of another courier here (its release is then on its way) waits instead. ``silent`` (maybe held): the grant
        is never sent, so never counted — this voter's forgotten vote may have gone to a conflicting maybe-held
        request instead, and at most one of them is held; the others' votes decide (docs/protocol.md)."""
        seq, inc = request_seq(rid), self._incarnations.newest.get(courier, 0)
        if rid in self._grants or rid in self._waiting or not areas or self._stale(courier, inc, seq):
            return  # finished, or its courier force-released since the report
        ballot = Ballot(rid, courier, inc, seq, ts, areas, held=True, silent=silent)
        if any(True for _ in self._conflicting(ballot, self._grants)):
            self._waiting[rid] = ballot
            return
        ballot.grant = self._next_grant
        self._next_grant += 1
        self._grants[rid] = ballot
        self._batch.set_meta("next_grant", self._next_grant)
        self._batch.put_grant(rid, ballot.record())
        self.counters["installed_grants"] += 1

    def waiting_blockers(self, rid: str) -> tuple[Blocker, ...] | None:
        """What waiting request ``rid`` waits for here (``None``: it is not waiting here)."""
        ballot = self._waiting.get(rid)
        return None if ballot is None else self._blockers(ballot)

    # -------------------------------------------------------------------------------------------- restart
    def restore(
        self,
        grants: Mapping[str, dict[str, Any]],
        tombstones: Mapping[str, Iterable[int]],
        low_water: Mapping[str, int],
        next_grant: int,
    ) -> None:
        """At start: reload the persisted votes (`echo` re-sends them once the start check allows this voter to
        vote), then the tombstones and low-water marks."""
        self._next_grant = next_grant
        for rid, rec in grants.items():
            self._grants[rid] = Ballot(
                rid, rec["requester"], rec["inc"], rec["seq"], rec["ts"], frozenset(rec["areas"]), rec["grant"],
                held=bool(rec.get("silent")), silent=bool(rec.get("silent")),
            )
            self._next_grant = max(self._next_grant, rec["grant"] + 1)
            self._incarnations.note(rec["requester"], rec["inc"])
        self._tombs = {r: set(s) for r, s in tombstones.items()}
        self._low_water = dict(low_water)

    def echo(self, now: float) -> None:
        """Re-send every vote to its requester (reconciliation after a restart: a pending requester counts it, a
        finished one frees it), stamped with this boot; then hear this node's own requests ignored while it
        abstained (its requester never re-sends them to itself)."""
        for ballot in sorted(self._grants.values(), key=lambda b: b.priority):
            if not ballot.silent:
                self._send(ballot.requester, self._grant_message(ballot))
                ballot.echo_at, ballot.echo_backoff = now + self._rto.current(), self._rto.current()
        unheard, self._unheard = self._unheard, []
        for msg in unheard:  # asked in an incarnation a recovery may have left since: heard as the current one's
            self.on_request(replace(msg, inc=max(msg.inc, self._ctx.incarnation)), now)

    def forget(self) -> None:
        """A rollback was found: drop every ballot (as if wiped; the recovery learns what is held). Tombstones and
        low-water marks stay: a request finished before the backup is finished still."""
        for rid in list(self._grants):
            self._batch.delete_grant(rid)
            del self._grants[rid]
        for rid in list(self._waiting):
            del self._waiting[rid]

    def holds_vote(self, rid: str, grant: int) -> bool:
        """Whether this voter holds vote number ``grant`` for ``rid`` (a peer counts it: the start check), or has
        since seen the request finished (released after the peer answered)."""
        ballot = self._grants.get(rid)
        courier, seq = request_owner(rid), request_seq(rid)
        finished = seq < self._low_water.get(courier, 0) or seq in self._tombs.get(courier, ())
        return finished or (ballot is not None and ballot.grant == grant)

    # ---------------------------------------------------------------------------------------- messages in
    def on_request(self, msg: Request, now: float) -> None:
        """A request (new, repeated, or asked again after the requester restarted): vote or queue it."""
        requester = msg.sender
        self._incarnations.note(requester, msg.inc)
        if self.abstaining:
            self._ctx.ignore("abstaining")  # lost state (recovery.py): no vote, no queue report
            if requester == self._me:
                self._unheard.append(msg)
            return
        self._advance_low_water(requester, msg.lwm)
        if self._stale(requester, msg.inc, msg.seq) or not msg.areas:
            self._ctx.ignore("stale_request")  # finished here: "not granted" (a recovering request learns it)
            echo = self._incarnations.newest.get(requester, 0)
            self._send(requester, Queued(self._me, self._ctx.clock, msg.rid, (), echo))
            return
        rid = msg.rid
        granted = self._grants.get(rid)
        if granted is not None:
            granted.echo_at = None  # the requester knows of it
        if granted is not None and granted.silent:
            self._ctx.ignore("silent_grant")  # maybe held after lost state: this vote is never counted
            return
        if granted is not None:
            if msg.inc > granted.inc:  # asked again by a restarted requester (recovery): its old relinquish is void
                granted.inc = msg.inc
                self._batch.put_grant(rid, granted.record())
            self._send(requester, self._grant_message(granted))
            return
        ballot = self._waiting.get(rid)
        if ballot is not None and msg.inc > ballot.inc:
            ballot.inc = msg.inc
        if ballot is None:
            ballot = Ballot(rid, requester, msg.inc, msg.seq, msg.ts, msg.areas)
            self._waiting[rid] = ballot
            self._schedule(now)
            if rid in self._grants:
                return
        echo = self._incarnations.newest.get(requester, 0)
        self._send(requester, Queued(self._me, self._ctx.clock, rid, self._blockers(ballot), echo))

    def on_relinquish(self, msg: Relinquish, now: float) -> None:
        """The requester gave vote ``g`` back (it will never count it): the ballot waits again."""
        self._incarnations.note(msg.sender, msg.inc)
        ballot = self._grants.get(msg.rid)
        if ballot is None or ballot.grant != msg.grant:
            return
        if msg.inc < ballot.inc:  # from before the requester restarted: the recovery may have counted this vote
            self._ctx.ignore("old_relinquish")
            return
        del self._grants[msg.rid]
        self._batch.delete_grant(msg.rid)
        ballot.grant = None
        ballot.held = False
        ballot.inquire_at = None
        self._waiting[msg.rid] = ballot
        self.counters["relinquished"] += 1
        self._schedule(now)

    def on_held(self, msg: Held, now: float) -> None:
        """The requester holds vote ``g``'s request: stop inquiring, wait for its release."""
        ballot = self._grants.get(msg.rid)
        if ballot is not None and ballot.grant == msg.grant:
            ballot.held = True
            ballot.inquire_at = ballot.echo_at = None

    def on_release(self, msg: Release, now: float) -> None:
        """The requester keeps only ``keep`` of the request (∅: finished): shrink or drop the ballot, acknowledge."""
        requester = msg.sender
        self._incarnations.note(requester, msg.inc)
        self._advance_low_water(requester, msg.lwm)
        seq = request_seq(msg.rid)
        ballot = self._grants.get(msg.rid) or self._waiting.get(msg.rid)
        if ballot is not None:
            remaining = ballot.areas & msg.keep
            if remaining:
                ballot.areas = remaining
                (self._grants if ballot.grant is not None else self._waiting).reindex(ballot.rid)
                if ballot.grant is not None:
                    self._batch.put_grant(ballot.rid, ballot.record())
            else:
                if ballot.grant is not None:
                    del self._grants[msg.rid]
                    self._batch.delete_grant(msg.rid)
                else:
                    del self._waiting[msg.rid]
                self._tombstone(requester, seq)
        elif not msg.keep:
            self._tombstone(requester, seq)
        self._send(requester, ReleaseAck(self._me, self._ctx.clock, msg.rid, msg.keep))
        self._unsilence()
        self._schedule(now)

    def _unsilence(self) -> None:
        """A silent grant (`install`) votes again once no other courier's silent grant and no maybe-held request
        of this courier conflicts with it: the requests it contended with are resolved."""
        silent = [b for b in self._grants.values() if b.silent]
        if not silent:
            return
        mine = self.own_maybe()
        conflict = self.conflicts.sets_conflict
        for ballot in silent:
            contested = any(
                o.silent and o.requester != ballot.requester and conflict(o.areas, ballot.areas) for o in silent
            )
            if not contested and not any(conflict(areas, ballot.areas) for areas in mine):
                ballot.silent = False
                self._batch.put_grant(ballot.rid, ballot.record())
                self._send(ballot.requester, self._grant_message(ballot))

    def drop_courier(self, courier: str, up_to: int | None = None) -> int | None:
        """Force-release: delete every ballot of ``courier`` (of its incarnations up to ``up_to`` only, if given: an
        operator's signed bound); the highest incarnation among them (``None``: none)."""
        highest: int | None = None
        for table in (self._grants, self._waiting):
            for rid in [r for r, b in table.items() if b.requester == courier and (up_to is None or b.inc <= up_to)]:
                inc = table[rid].inc
                highest = inc if highest is None else max(highest, inc)
                if table is self._grants:
                    self._batch.delete_grant(rid)
                del table[rid]
                self._finish(rid)
        return highest

    # ------------------------------------------------------------------------------------------ scheduling
    def schedule(self, now: float) -> None:
        """Grant what can be granted and inquire where needed (after a change made outside this voter)."""
        self._schedule(now)

    def tick(self, now: float) -> None:
        """Send the inquiries that are due, and repeat the restart echo of votes not yet confirmed (a lost echo
        would leave the vote of a request finished before a rollback of this store lingering)."""
        if any(g.inquire_at is not None and g.inquire_at <= now for g in self._grants.values()):
            self._schedule(now)
        for ballot in self._grants.values():
            if ballot.echo_at is not None and ballot.echo_at <= now:
                self._send(ballot.requester, self._grant_message(ballot))
                ballot.echo_backoff = min(2 * ballot.echo_backoff, self._config.max_backoff)
                ballot.echo_at = now + ballot.echo_backoff

    def next_deadline(self) -> float | None:
        """When the next inquiry or echo is due."""
        times = [t for b in self._grants.values() for t in (b.inquire_at, b.echo_at) if t is not None]
        return min(times) if times else None

    def _schedule(self, now: float) -> None:
        """Grant every waiting request, oldest first, that conflicts with no grant and no older waiting request;
        then ask younger, not-held grants standing in an older request's way to yield.

        Taken oldest first, an older waiting request that conflicts with ``ballot`` ends up either granted or still
        waiting, and blocks ``ballot`` either way; so ``ballot`` is granted exactly when it conflicts with no older
        waiting request and no grant held before this call. A request left waiting with no older conflicting one is
        in the way of no grant made by this call (a new grant conflicting with it would be older than it), so only
        earlier grants are asked to yield for it. Each waiting request's status (an older conflicting waiting
        request? which conflicting grants?) changes only when a conflicting ballot enters or leaves a table, so it
        is kept (`_status`) and computed again, through the area indexes, only for the requests near such a change
        (`_dirty`, from `_voter_tables_changed`).
        """
        if self.abstaining:
            return  # lost state (recovery.py): nothing is granted until the recovery ends
        grants, waiting, status = self._grants, self._waiting, self._status
        sets_conflict = self.conflicts.sets_conflict
        for rid in self._dirty:
            ballot = waiting.get(rid)
            if ballot is None:
                status.pop(rid, None)
                continue
            me, areas, priority = ballot.requester, ballot.areas, ballot.priority
            if any(
                (other := waiting[key]).requester != me and other.priority < priority
                and sets_conflict(other.areas, areas)
                for key in waiting.conflicting_keys(areas)
            ):
                status[rid] = (True, ())
                continue
            status[rid] = (False, tuple(
                key for key in grants.conflicting_keys(areas)
                if (grant := grants[key]).requester != me and sets_conflict(grant.areas, areas)
            ))
        self._dirty.clear()
        grantable: list[Ballot] = []
        wanted: set[str] = set()
        for ballot in waiting.values():
            older_first, in_way = status[ballot.rid]
            if older_first:
                continue  # an older waiting request goes first
            if not in_way:
                grantable.append(ballot)
            elif all((g := grants[key]).priority > ballot.priority and not g.held for key in in_way):
                wanted.update(in_way)
        for ballot in sorted(grantable, key=lambda b: b.priority):
            del self._waiting[ballot.rid]
            ballot.grant = self._next_grant
            self._next_grant += 1
            self._grants[ballot.rid] = ballot
            self._batch.set_meta("next_grant", self._next_grant)
            self._batch.put_grant(ballot.rid, ballot.record())
            self.counters["votes_granted"] += 1
            self._send(ballot.requester, self._grant_message(ballot))
        self._inquire(wanted, now)

    def _inquire(self, wanted: set[str], now: float) -> None:
        """Ask the holders of the grants ``wanted`` (younger, not held, in an older request's way) to yield, with
        backoff; stop asking for every other grant."""
        for grant in self._grants.values():
            if grant.rid not in wanted:
                grant.inquire_at = None
                continue
            if grant.inquire_at is None:
                grant.inquire_at = now
                grant.inquire_backoff = self._rto.current()
            if grant.inquire_at <= now:
                self.counters["inquiries"] += 1
                self._send(grant.requester, Inquire(self._me, self._ctx.clock, grant.rid, grant.grant or 0))
                grant.inquire_at = now + grant.inquire_backoff
                grant.inquire_backoff = min(2 * grant.inquire_backoff, self._config.max_backoff)

    def _conflicting(self, ballot: Ballot, others: Iterable[Ballot] | ConflictIndex) -> list[Ballot]:
        """The ballots of ``others`` (a `ConflictIndex` is searched through its area index, in its order) of other
        couriers whose areas conflict with ``ballot``'s."""
        if isinstance(others, ConflictIndex):
            others = others.conflicting(ballot.areas)
        return [
            o for o in others if o.requester != ballot.requester and self.conflicts.sets_conflict(o.areas, ballot.areas)
        ]

    def _blockers(self, ballot: Ballot) -> tuple[Blocker, ...]:
        """What ``ballot`` really waits for here: conflicting grants that will not yield to it (older, or known to
        be held) and older conflicting waiting requests. Younger unheld grants yield on inquiry, so they are left
        out (they would only make deadlock probes see cycles that the protocol resolves by itself)."""
        hard = [g for g in self._conflicting(ballot, self._grants) if g.held or g.priority < ballot.priority]
        older = [w for w in self._conflicting(ballot, self._waiting) if w.priority < ballot.priority]
        found = hard + older
        return tuple(Blocker(b.requester, b.rid, b.ts) for b in found[:MAX_PATH])

    def _voter_tables_changed(self, rid: str, areas: frozenset[str]) -> None:
        """A ballot with ``areas`` entered or left `_grants` or `_waiting` (or its areas changed): the status of
        every waiting request conflicting with them, and its own, must be computed again."""
        self._dirty.add(rid)
        self._dirty.update(self._waiting.conflicting_keys(areas))
        self._view = self._entries = None
        self.view_version += 1

    # ------------------------------------------------------------------------------------------ internals
    def _grant_message(self, ballot: Ballot) -> Grant:
        """This voter's vote for ``ballot``, echoing the requester's newest incarnation it has heard of."""
        echo = self._incarnations.newest.get(ballot.requester, 0)
        return Grant(self._me, self._ctx.clock, ballot.rid, ballot.grant or 0, echo, self._ctx.boot)

    def _stale(self, requester: str, inc: int, seq: int) -> bool:
        if self._incarnations.is_forced(requester, inc):
            return True
        return seq < self._low_water.get(requester, 0) or seq in self._tombs.get(requester, ())

    def _advance_low_water(self, requester: str, low: int) -> None:
        if low <= self._low_water.get(requester, 0):
            return
        self._low_water[requester] = low
        self._batch.set_low_water(requester, low)
        tombs = self._tombs.get(requester)
        if tombs:
            tombs.difference_update({s for s in tombs if s < low})
        for table in (self._grants, self._waiting):
            for rid in [r for r, b in table.items() if b.requester == requester and b.seq < low]:
                if table is self._grants:
                    self._batch.delete_grant(rid)
                del table[rid]
                self._finish(rid)

    def _tombstone(self, requester: str, seq: int) -> None:
        if seq in self._tombs.get(requester, ()) or seq < self._low_water.get(requester, 0):
            return
        self._tombs.setdefault(requester, set()).add(seq)
        self._batch.add_tombstone(requester, seq)
        self._finish(request_id(requester, seq))

    def _finish(self, rid: str) -> None:
        """Request ``rid`` is finished here (released, below a low-water mark, force-released): an occupancy view
        says so (``done``), even if this voter never saw the request (thrifty), so that a node outside the
        committee stops showing it from an older view of another voter."""
        if self.track_finished:
            self.finished.append(rid)
            self.view_version += 1
