"""The requester side of a node: this courier's own requests, from `request` to the last release acknowledgement.

Theory of operation
-------------------
Rule 1: everything that affects this courier's requests lives here — the request records (`OwnRequest`), the
request ids (reserved in blocks on disk, never reused), the vote counting, the relinquishments, the releases and
their retransmission, and the round-trip estimator that times every retransmission of the node
(`RetransmitTimeout`). The node (``node.py``) calls in with decoded messages and entry points; the deadlock prober
(``prober.py``) only reads these records.

One request's sub-machine (`RequestState`; a stored record keeps the state's string value)::

    from      event                                                     to        effect
    -------   -------------------------------------------------------   -------   ------------------------------------
    (new)     request(), valid                                          PENDING   Request → the voters (thrifty: a
                                                                                  quorum first); record written lazily
    (new)     request(), invalid                                        (none)    Refused(reason)
    PENDING   Grant(g) of a voter, g > what we gave back to it          PENDING   count g; quorum reached: → HELD
    PENDING   quorum of counted votes                                   HELD      record "held"; Granted
    PENDING   Inquire(g)                                                PENDING   Relinquish(g); never count ≤ g again
    PENDING   Queued(blockers)                                          PENDING   remember them (deadlock probes)
    PENDING   withdraw() / restart (not lazy) / force-released          DONE      Refused; Release(keep=∅)
    PENDING   recovering: > K − quorum voters answer "queued"           DONE      Refused; Release(keep=∅)
    HELD      release(some)                                             HELD      Release(keep) until acknowledged
    HELD      release(all) / force-released                             DONE      Release(keep=∅) until acknowledged
    DONE      every voter in service acknowledged                       (gone)    record deleted

Invariants:

* A vote is counted only from a committee member (the node filters), only while PENDING, and never a vote number
  ≤ ``relinquished[voter]``: a counted vote is a live vote (docs/protocol.md, safety argument, step 2).
* HELD is written to the batch before `Granted` is emitted; the node commits the batch before returning `Granted`
  (or, for a lazy request whose pending record is already on disk, defers it: a restart then recovers the request).
* ``next_seq`` ≤ ``seq_reserved`` = ``next_seq`` on disk: every id handed out is below the persisted bound, so no
  id is ever reused, even for a request whose record was lost with the process (a *ghost*, released at restart).
* ``keep`` only shrinks; a Release is retransmitted until every voter in service acknowledged that exact ``keep``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.context import Incarnations, NodeContext
from minifab.protocol.messages import (
    Blocker,
    Grant,
    Held,
    Inquire,
    Queued,
    Release,
    ReleaseAck,
    Relinquish,
    Request,
    request_id,
    request_owner,
    request_seq,
)
from minifab.protocol.outputs import Granted, Refused, Released
from minifab.protocol.store import Batch
from minifab.protocol.timing import RetransmitTimeout, RttEstimator

__all__ = ["OwnRequest", "RequestState", "Requester", "RetransmitTimeout", "RttEstimator"]

_RESTARTED = "restarted before the grant; request again"
_RECOVERING = "recovering lost state; request again"


class RequestState(Enum):
    """Where one of this courier's requests is; the value is the ``state`` string of its stored record."""

    PENDING = "pending"  # asked of the voters, not yet granted by a quorum
    HELD = "held"  # granted: the courier may occupy ``keep``
    DONE = "done"  # released or withdrawn; a Release(keep=∅) is out until acknowledged


@dataclass
class OwnRequest:
    """One of this node's requests: pending → held → done (all areas released or withdrawn, acks outstanding)."""

    rid: str
    seq: int
    ts: int  # Lamport timestamp: priority (ts, courier), older first
    areas: frozenset[str]
    state: RequestState
    keep: frozenset[str]  # ⊆ areas, only shrinks; DONE: ∅
    created: float
    votes: dict[str, int] = field(default_factory=dict)  # voter -> counted grant number (PENDING only)
    relinquished: dict[str, int] = field(default_factory=dict)  # voter -> highest grant number given back
    sent_at: dict[str, float] = field(default_factory=dict)  # peer -> first transmission (RTT sample, Karn's rule)
    queued: dict[str, tuple[Blocker, ...]] = field(default_factory=dict)  # voter -> blockers it reported
    due: dict[str, float] = field(default_factory=dict)  # peer -> next (re)transmission
    backoff: dict[str, float] = field(default_factory=dict)
    release_out: bool = False  # a Release(keep) is not yet acknowledged by every peer
    acked: set[str] = field(default_factory=set)  # voters that acknowledged the current Release(keep)
    durable: bool = True  # its record is on disk (a new request's record is written lazily: False until then)
    lazy: bool = False  # created with ``lazy_held``: its "held" may not reach the disk before `Granted`
    recovering: bool = False  # pending at a restart: maybe held before the crash, resolved by the voters' answers
    denied: set[str] = field(default_factory=set)  # recovering: voters that answered the new incarnation "queued"
    forgot: bool = False  # recovering after lost state: this node's own vote may be given and forgotten

    def record(self) -> dict[str, Any]:
        """The persisted form (table ``own``): plain values, the state as its string."""
        return {
            "seq": self.seq,
            "ts": self.ts,
            "areas": sorted(self.areas),
            "state": self.state.value,
            "keep": sorted(self.keep),
            **({"lazy": True} if self.lazy else {}),
        }

    def blocking_couriers(self, me: str) -> set[str]:
        """The other couriers this request waits for."""
        return {b.courier for b in self.blocking(me)}

    def blocking(self, me: str) -> set[Blocker]:
        """Other couriers' requests this one waits for, as the voters that have not granted it reported them."""
        return {b for v, bs in self.queued.items() if v not in self.votes for b in bs if b.courier != me}


class Requester:
    """This courier's requests (see the module docstring for the sub-machine and its invariants).

    ``local_blockers(rid)``: what this node's own voter says request ``rid`` waits for (``None``: not waiting there).
    """

    def __init__(
        self,
        ctx: NodeContext,
        config: NodeConfig,
        conflicts: ConflictRelation,
        rto: RetransmitTimeout,
        incarnations: Incarnations,
        local_blockers: Callable[[str], tuple[Blocker, ...] | None],
    ) -> None:
        self._ctx = ctx
        self._m = ctx.membership
        self._me = ctx.node_id
        self._config = config
        self._conflicts = conflicts
        self._rto = rto
        self._incarnations = incarnations
        self._local_blockers = local_blockers
        self.own: dict[str, OwnRequest] = {}  # rid -> record, in issue order; a DONE one until its release is acked
        self.next_seq = 0  # the next request's seq; every lower id was handed out (or skipped at a restart)
        self.seq_reserved = 0  # ids below this are reserved on disk (meta next_seq): next_seq ≤ seq_reserved
        self.ghost_requests: frozenset[str] = frozenset()  # ids released at start: sent (maybe) but never persisted
        self.recovering_state = False  # the store lost its state (recovery.py): new requests are refused
        self.vote_seen: dict[str, int] = {}  # voter -> one past the highest vote number received from it

    # ------------------------------------------------------------------------------------------------- views
    def held(self) -> frozenset[str]:
        """Areas this courier holds now (granted, not yet released); the node caches it between events."""
        return frozenset().union(*(o.keep for o in self.own.values() if o.state is RequestState.HELD))

    def holding(self) -> bool:
        """Whether this courier holds any area (only then may its waiting requests be on a deadlock cycle)."""
        return any(o.state is RequestState.HELD and o.keep for o in self.own.values())

    def pending(self) -> list[OwnRequest]:
        """The PENDING requests, in issue order."""
        return [o for o in self.own.values() if o.state is RequestState.PENDING]

    def is_pending(self, rid: str) -> bool:
        """Whether ``rid`` is one of this courier's PENDING requests."""
        own = self.own.get(rid)
        return own is not None and own.state is RequestState.PENDING

    def pending_requests(self) -> dict[str, frozenset[str]]:
        """Requests still waiting for a majority (recovering ones excluded): request id → areas."""
        return {o.rid: o.areas for o in self.own.values() if o.state is RequestState.PENDING and not o.recovering}

    def recovering(self) -> dict[str, frozenset[str]]:
        """Requests pending at the last restart and not yet resolved: request id → areas."""
        return {rid: own.areas for rid, own in self.own.items() if own.recovering}

    def snapshot_holdings(self) -> list[dict[str, Any]]:
        """The ``holdings`` of a snapshot."""
        return [
            {"request_id": o.rid, "areas": sorted(o.keep)} for o in self.own.values() if o.state is RequestState.HELD
        ]

    def snapshot_waiting(self) -> list[dict[str, Any]]:
        """The ``waiting`` of a snapshot."""
        return [
            {
                "request_id": o.rid,
                "areas": sorted(o.areas),
                "ts": o.ts,
                "since": o.created,
                "votes": sorted(o.votes),
                "blocked_by": sorted(o.blocking_couriers(self._me)),
            }
            for o in self.own.values()
            if o.state is RequestState.PENDING
        ]

    def snapshot_releasing(self) -> list[str]:
        """The ``releasing`` of a snapshot."""
        return sorted(o.rid for o in self.own.values() if o.release_out)

    def next_request_id(self) -> str:
        """The id the next `request` will get."""
        return request_id(self._me, self.next_seq)

    # ------------------------------------------------------------------------------------- persistence hooks
    def restore(
        self, records: Mapping[str, dict[str, Any]], next_seq: int, durable_seq: int, now: float, check: bool = False
    ) -> list[str]:
        """At start: reload the records, withdraw what was pending (or recover it, if lazy; ``check``: keep it, maybe
        held, until the start check resolves it, recovery.py), resume releases, note the ghosts (ids in
        ``[durable_seq, next_seq)`` without a record, `release_ghosts`), reserve a new block of ids. Returns the
        recovering requests (to arm their deadlock probes)."""
        ctx = self._ctx
        self.next_seq = next_seq  # the end of the reserved block: skip what was left of it
        asked: list[str] = []
        for rid, rec in sorted(records.items(), key=lambda kv: kv[1]["seq"]):
            own = OwnRequest(
                rid, rec["seq"], rec["ts"], frozenset(rec["areas"]), RequestState(rec["state"]),
                frozenset(rec["keep"]), now, lazy=bool(rec.get("lazy", False)),
            )
            self.next_seq = max(self.next_seq, own.seq + 1)
            ctx.clock = max(ctx.clock, own.ts)
            self.own[rid] = own
            if own.state is RequestState.PENDING and not own.lazy:  # never granted: its Granted needed "held" on disk
                own.recovering = check  # unless the store was rolled back from after that
                if check:
                    asked.append(rid)
                else:
                    self.withdraw_restarted(own, now)
            elif own.state is RequestState.PENDING:
                own.recovering = True
                ctx.counters["recovering"] += 1
                self.ask_voters(own, now, sample=False)
                asked.append(rid)
            elif own.state is RequestState.DONE or own.keep != own.areas:
                self.begin_release(own, own.keep, now)
        self.ghost_requests = frozenset(request_id(self._me, seq) for seq in range(durable_seq, self.next_seq))
        self.seq_reserved = self.next_seq + max(1, self._config.seq_block)
        ctx.batch.set_meta("next_seq", self.seq_reserved)
        return asked

    def withdraw_restarted(self, own: OwnRequest, now: float) -> None:
        """Withdraw ``own``, pending at the restart and never held: `Refused`, released everywhere."""
        own.recovering = False
        self._ctx.counters["refused"] += 1
        self._ctx.emit(Refused(own.rid, own.areas, _RESTARTED))
        self.begin_release(own, frozenset(), now)

    def release_ghosts(self, now: float) -> None:
        """Once the start check (or recovery) allows it: release everywhere the requests possibly sent but not yet
        on disk when the node stopped (ghosts: never granted), so that no vote for them lingers; their ids are never
        reused. With no other record, one release of the last id does it (its low-water mark covers the rest)."""
        ghosts = [rid for rid in sorted(self.ghost_requests, key=request_seq) if rid not in self.own]
        for rid in ghosts if self.own else ghosts[-1:]:
            ghost = OwnRequest(rid, request_seq(rid), self._ctx.clock, frozenset(), RequestState.DONE, frozenset(), now)
            self.own[rid] = ghost
            self._ctx.counters["ghost_releases"] += 1
            self.begin_release(ghost, frozenset(), now)

    def stamp(self, batch: Batch) -> None:
        """Before a commit: record ``durable_seq`` (every issued request's record is in ``batch`` or on disk) and
        extend the reserved block of ids ahead of need."""
        batch.set_meta("durable_seq", self.next_seq)
        block = max(1, self._config.seq_block)
        if self.seq_reserved - self.next_seq < (block + 1) // 2:
            self.seq_reserved = self.next_seq + block
            batch.set_meta("next_seq", self.seq_reserved)

    def mark_durable(self, rid: str) -> None:
        """``rid``'s record reached the disk."""
        own = self.own.get(rid)
        if own is not None:
            own.durable = True

    def grant_deferrable(self, rid: str) -> bool:
        """Whether `Granted` for ``rid`` may leave before its "held" is on disk (lazy, pending record durable)."""
        own = self.own.get(rid)
        return own is not None and own.lazy and own.durable

    # ------------------------------------------------------------------------------------------- entry points
    def request(self, wanted: frozenset[str], now: float) -> OwnRequest | None:
        """A new request for ``wanted`` (``None``: refused as invalid)."""
        ctx = self._ctx
        seq = self.next_seq
        rid = request_id(self._me, seq)
        if self.recovering_state:  # the ids in use are not known yet (recovery.py): this one is never sent
            ctx.counters["refused"] += 1
            ctx.emit(Refused(rid, wanted, _RECOVERING))
            return None
        self.next_seq += 1
        if self.next_seq > self.seq_reserved:  # reserve a block of ids: unique forever, one commit per block
            self.seq_reserved = seq + max(1, self._config.seq_block)
            ctx.batch.set_meta("next_seq", self.seq_reserved)
            ctx.must_commit = True
        reason = self._invalid_request(wanted)
        if reason:
            ctx.counters["refused"] += 1
            ctx.emit(Refused(rid, wanted, reason))
            return None
        ctx.clock += 1
        own = OwnRequest(
            rid, seq, ctx.clock, wanted, RequestState.PENDING, wanted, now, durable=False, lazy=self._config.lazy_held
        )
        self.own[rid] = own
        # No message depends on this record: the event's batch is deferred to the next commit (at the latest the
        # one that makes the request held, before `Granted`); a crash before that is covered by the ghost release.
        ctx.batch.put_own(rid, own.record())
        ctx.counters["requests"] += 1
        self.ask_voters(own, now, self._thrifty_targets(seq))
        return own

    def release(self, gone: frozenset[str], now: float) -> None:
        """Shrink every held request by ``gone``; `Released` for what is no longer held."""
        before = self.held()
        for own in list(self.own.values()):
            if own.state is RequestState.HELD and not own.keep.isdisjoint(gone):
                self.begin_release(own, own.keep - gone, now)
        released = before - self.held()
        if released:
            self._ctx.emit(Released(released))

    def withdraw(self, rid: str, now: float) -> None:
        """Abandon pending request ``rid`` (held and recovering ones: no-op)."""
        own = self.own.get(rid)
        if own is None or own.state is not RequestState.PENDING or own.recovering:
            return  # recovering: maybe held, never withdrawn
        self._ctx.counters.update(("withdrawn", "refused"))
        self._ctx.emit(Refused(rid, own.areas, "withdrawn"))
        self.begin_release(own, frozenset(), now)

    def abandon(self, rid: str, now: float) -> None:
        """The courier is not in recovering request ``rid``'s areas: give it up like a release (`Refused`)."""
        own = self.own.get(rid)
        if own is not None and own.state is RequestState.PENDING and own.recovering:
            self._ctx.counters["abandoned_recovering"] += 1
            self.withdraw_restarted(own, now)

    def forced_out(self, now: float) -> None:
        """An operator removed this courier: give everything up, properly released so that no vote lingers."""
        ctx = self._ctx
        gone = self.held()
        for own in list(self.own.values()):
            if own.state is RequestState.PENDING:
                ctx.counters["refused"] += 1
                ctx.emit(Refused(own.rid, own.areas, "force-released by an operator"))
            if own.state is not RequestState.DONE or own.keep:
                self.begin_release(own, frozenset(), now)
        if gone:
            ctx.emit(Released(gone))

    # ------------------------------------------------------------------------------------- lost state
    def voter_lost_state(self, voter: str, now: float) -> None:
        """``voter`` lost its state (recovery.py): withdraw every pending request (it may count a forgotten vote of
        that voter) and move the recovering ones (maybe held: never withdrawn) to a new incarnation, so that only
        answers to it count for them."""
        ctx = self._ctx
        recovering = [o for o in self.own.values() if o.state is RequestState.PENDING and o.recovering]
        for own in [o for o in self.own.values() if o.state is RequestState.PENDING and not o.recovering]:
            ctx.counters.update(("withdrawn_voter_lost_state", "refused"))
            ctx.emit(Refused(own.rid, own.areas, f"voter {voter} lost its state; request again"))
            self.begin_release(own, frozenset(), now)
        if recovering:
            ctx.incarnation += 1
            ctx.batch.set_meta("incarnation", ctx.incarnation)
            ctx.must_commit = True
            for own in recovering:
                own.votes.clear()
                own.denied.clear()
                own.queued.clear()
                self.ask_voters(own, now, sample=False)

    def resume_ids(self, seen: int) -> None:
        """After a recovery: request ids continue above ``seen`` (one past the highest any peer knows)."""
        self.next_seq = max(self.next_seq, seen)
        self.seq_reserved = self.next_seq + max(1, self._config.seq_block)
        self._ctx.batch.set_meta("next_seq", self.seq_reserved)
        self._ctx.batch.set_meta("durable_seq", self.next_seq)

    def adopt_held(self, rid: str, ts: int, areas: frozenset[str], now: float) -> None:
        """After a recovery: a request of this courier that a quorum may have granted is held (the courier may be
        in its areas): `Granted`; the agents layer releases what it does not occupy."""
        ctx = self._ctx
        own = OwnRequest(rid, request_seq(rid), ts, areas, RequestState.HELD, areas, now)
        self.own[rid] = own
        self.next_seq = max(self.next_seq, own.seq + 1)
        ctx.batch.put_own(rid, own.record())
        ctx.counters["adopted_held"] += 1
        ctx.emit(Granted(rid, areas))

    def adopt_recovering(self, rid: str, ts: int, areas: frozenset[str], now: float) -> None:
        """After a recovery: a request of this courier that was held only if this node's own forgotten vote was
        given is asked of the voters again, like a lazy request found pending at a restart (`recovering`)."""
        ctx = self._ctx
        own = OwnRequest(
            rid, request_seq(rid), ts, areas, RequestState.PENDING, areas, now, lazy=True, recovering=True, forgot=True
        )
        self.own[rid] = own
        self.next_seq = max(self.next_seq, own.seq + 1)
        ctx.batch.put_own(rid, own.record())
        ctx.counters["recovering"] += 1
        self.ask_voters(own, now, sample=False)

    def release_lost(self, rids: list[str], now: float) -> None:
        """After a recovery: release everywhere this courier's requests that voters still know but that cannot be
        held (no quorum may have granted them), so that no vote for them lingers."""
        for rid in rids:
            if rid in self.own:
                continue
            lost = OwnRequest(rid, request_seq(rid), self._ctx.clock, frozenset(), RequestState.DONE, frozenset(), now)
            self.own[rid] = lost
            self._ctx.counters["lost_releases"] += 1
            self.begin_release(lost, frozenset(), now)

    # ------------------------------------------------------------------------------------------ sending
    def ask_voters(self, own: OwnRequest, now: float, targets: list[str] | None = None, sample: bool = True) -> None:
        """Send ``own``'s request to the voters (``targets``: only these other voters for now, see
        `_thrifty_targets`) and arm its retransmission timers — for a voter not asked yet, its first transmission;
        ``sample``: time the first answers (RTT)."""
        ctx = self._ctx
        message = self._request_message(own)
        if targets is None:
            ctx.to_voters(message)
        else:
            if self._m.is_voter:
                ctx.to_self(message)
            for voter in targets:
                ctx.send(voter, message)
        timeout = self._rto.current()
        for peer in self._m.voter_peers:
            own.backoff[peer] = timeout
            own.due[peer] = now + timeout
            if sample and (targets is None or peer in targets):
                own.sent_at[peer] = now

    def begin_release(self, own: OwnRequest, keep: frozenset[str], now: float) -> None:
        """Shrink ``own`` to ``keep`` (∅: DONE) and send `Release(keep)` to every voter until acknowledged."""
        own.keep = keep
        own.state = own.state if keep else RequestState.DONE
        own.release_out = True
        own.acked = set()
        own.votes.clear()
        own.queued.clear()
        self._ctx.batch.put_own(own.rid, own.record())
        timeout = self._rto.current()
        own.due.clear()
        own.sent_at.clear()
        for peer in self._m.voter_peers:
            own.backoff[peer] = timeout
            own.due[peer] = now + timeout
            own.sent_at[peer] = now
        self._ctx.to_voters(self._release_message(own))
        if not self._m.voter_peers:
            self._release_acked(own)

    def required_acks(self) -> set[str]:
        """Who must acknowledge a release: every other voter still in service."""
        return set(self._m.voter_peers) - self._incarnations.removed()

    def complete_releases(self) -> None:
        """Finish every release acknowledged by all that must (after a courier was removed: it owes no ack)."""
        required = self.required_acks()
        for own in list(self.own.values()):
            if own.release_out and own.acked.issuperset(required):
                self._release_acked(own)

    def refresh_local_blockers(self, own: OwnRequest) -> None:
        """This node's own vote is never re-asked by retransmission: read what its request waits for here now."""
        if self._me not in own.votes:
            blockers = self._local_blockers(own.rid)
            if blockers is not None:
                own.queued[self._me] = blockers

    # ---------------------------------------------------------------------------------------- messages in
    def on_grant(self, msg: Grant, now: float) -> None:
        """A voter's vote: count it (quorum: HELD, `Granted`), or answer a stale one."""
        ctx = self._ctx
        own = self._own_request(msg.rid)
        voter = msg.sender
        if msg.grant >= self.vote_seen.get(voter, 0):
            self.vote_seen[voter] = msg.grant + 1
        if self.recovering_state:
            return  # this courier's requests are not known yet: the recovery adopts or releases them
        if own is None and request_owner(msg.rid) == self._me and request_seq(msg.rid) < self.next_seq:
            # A vote for a request finished long ago (a voter restored it, or a late duplicate): free it.
            ctx.counters["stale_grants"] += 1
            self.release_lost([msg.rid], now)  # retransmitted until every voter acknowledged
            return
        if own is not None and own.release_out:  # the voter missed our release (or rolled back its ack): again
            own.acked.discard(voter)
            ctx.send(voter, self._release_message(own))
            return
        if own is not None and own.state is RequestState.HELD:
            if voter in own.votes:  # a vote counted already: a restarted voter's echo, confirmed
                ctx.send(voter, Held(self._me, ctx.clock, own.rid, msg.grant))
            return
        if own is None or own.state is not RequestState.PENDING:
            return
        if own.recovering and msg.inc < ctx.incarnation:
            ctx.counters["ignored_old_answer"] += 1  # sent before the crash: maybe relinquished since
            return
        if msg.grant <= own.relinquished.get(voter, -1):
            ctx.send(voter, Relinquish(self._me, ctx.clock, ctx.incarnation, own.rid, msg.grant))
            return
        self._rtt_sample(own, voter, now)
        own.votes[voter] = max(msg.grant, own.votes.get(voter, -1))
        own.queued.pop(voter, None)
        own.denied.discard(voter)
        if len(own.votes) >= self._m.quorum:
            own.state = RequestState.HELD
            own.due.clear()
            own.queued.clear()
            if own.recovering:
                own.recovering = False
                ctx.counters["recovered_held"] += 1
            ctx.batch.put_own(own.rid, own.record())
            ctx.counters["granted"] += 1
            ctx.emit(Granted(own.rid, own.areas))

    def on_queued(self, msg: Queued, now: float) -> None:
        """A voter says the request waits there (and for what); a recovering request may learn it was never held."""
        ctx = self._ctx
        own = self._own_request(msg.rid)
        voter = msg.sender
        if own is None or own.state is not RequestState.PENDING or voter in own.votes:
            return
        if own.recovering:
            if msg.inc < ctx.incarnation:
                ctx.counters["ignored_old_answer"] += 1
                return
            # Every vote of a request held before the crash is still given (votes last until released): once
            # more than K - quorum voters say "not granted", no quorum can have granted it, so it was never held.
            if not (own.forgot and voter == self._me):  # a forgotten vote's "queued" proves nothing
                own.denied.add(voter)
            if len(own.denied) > len(self._m.voters) - self._m.quorum:
                ctx.counters["recovered_refused"] += 1
                self.withdraw_restarted(own, now)
                return
        self._rtt_sample(own, voter, now)
        own.queued[voter] = msg.blockers
        if voter != self._me:
            own.due[voter] = max(own.due.get(voter, now), now + self._config.requery_after)

    def on_inquire(self, msg: Inquire, now: float) -> None:
        """A voter asks the request to yield vote ``g``: a pending one gives it back, a held one says so."""
        ctx = self._ctx
        own = self._own_request(msg.rid)
        voter = msg.sender
        if own is None:
            return
        if own.state is RequestState.HELD or own.recovering:  # recovering: maybe held, it never gives a vote back
            ctx.send(voter, Held(self._me, ctx.clock, own.rid, msg.grant))
        elif own.state is RequestState.PENDING and msg.grant >= own.votes.get(voter, -1):
            # Yield: never count this vote (or any older one of this voter) again, then give it back.
            own.votes.pop(voter, None)
            own.relinquished[voter] = max(msg.grant, own.relinquished.get(voter, -1))
            ctx.counters["yielded"] += 1
            ctx.send(voter, Relinquish(self._me, ctx.clock, ctx.incarnation, own.rid, msg.grant))
            if voter != self._me:
                own.backoff[voter] = self._rto.current()
                own.due[voter] = now + self._config.requery_after

    def on_release_ack(self, msg: ReleaseAck, now: float) -> None:
        """A voter applied our current ``Release(keep)``; once all that must have, the release is finished."""
        own = self._own_request(msg.rid)
        if own is None or not own.release_out or msg.keep != own.keep:
            return
        self._rtt_sample(own, msg.sender, now)
        own.acked.add(msg.sender)
        if own.acked.issuperset(self.required_acks()):
            self._release_acked(own)

    # -------------------------------------------------------------------------------------------- timers
    def retransmit_request(self, own: OwnRequest, now: float, removed: set[str]) -> None:
        """Tick, PENDING ``own``: repeat its request to every voter that has not voted and is due."""
        ctx, cfg = self._ctx, self._config
        for peer, due in list(own.due.items()):
            if peer in own.votes or due > now:
                continue
            ctx.send(peer, self._request_message(own))
            own.sent_at.pop(peer, None)  # Karn: an answer now may be to either copy, no RTT sample
            ctx.counters["retransmits"] += 1
            if peer in removed:  # force-released: it may come back under a new incarnation; ask rarely
                own.due[peer] = now + cfg.max_backoff
            elif peer in own.queued:  # it will grant unprompted when it can; re-ask ever more slowly
                interval = max(own.backoff.get(peer, cfg.requery_after), cfg.requery_after)
                own.backoff[peer] = min(2 * interval, cfg.max_backoff)
                own.due[peer] = now + interval
            else:
                own.due[peer] = now + self._rto.next_interval(own.backoff, peer)

    def retransmit_release(self, own: OwnRequest, now: float, removed: set[str]) -> None:
        """Tick, ``own`` being released: repeat the release to every voter in service that has not acknowledged."""
        ctx = self._ctx
        for peer, due in list(own.due.items()):
            if peer in own.acked or peer in removed or due > now:
                continue
            ctx.send(peer, self._release_message(own))
            own.sent_at.pop(peer, None)
            ctx.counters["retransmits"] += 1
            own.due[peer] = now + self._rto.next_interval(own.backoff, peer)

    def next_deadline(self, removed: set[str]) -> float | None:
        """The earliest retransmission due (requests and releases)."""
        times: list[float] = []
        for own in self.own.values():
            if own.state is RequestState.PENDING:
                times.extend(t for p, t in own.due.items() if p not in own.votes)
            elif own.release_out:
                times.extend(t for p, t in own.due.items() if p not in own.acked and p not in removed)
        return min(times) if times else None

    def peer_back(self, peer: str, now: float) -> None:
        """``peer`` came back: whatever it owes us is due at once."""
        for own in self.own.values():
            if peer in own.due:
                own.due[peer] = now
                own.backoff[peer] = self._rto.current()

    # ------------------------------------------------------------------------------------------ internals
    def _release_acked(self, own: OwnRequest) -> None:
        own.release_out = False
        own.due.clear()
        if own.state is RequestState.DONE:
            del self.own[own.rid]
            self._ctx.batch.delete_own(own.rid)

    def _own_request(self, rid: str) -> OwnRequest | None:
        if request_owner(rid) != self._me:
            self._ctx.ignore("not_mine")
            return None
        return self.own.get(rid)

    def _rtt_sample(self, own: OwnRequest, peer: str, now: float) -> None:
        sent = own.sent_at.pop(peer, None)
        if sent is not None:
            self._rto.rtt.sample(now - sent)

    def _thrifty_targets(self, seq: int) -> list[str] | None:
        """With ``NodeConfig.thrifty``: the other voters a new request goes to first — just enough for a quorum
        with this node's own vote, rotating with the request number so that the load spreads (``None``: all).
        Fewer messages, and fewer commits contending for one disk; a slow or lost voter costs one retransmission
        timeout, after which every voter that has not answered is asked."""
        need = self._m.quorum - (1 if self._m.is_voter else 0)
        peers = self._m.voter_peers
        if not self._config.thrifty or need >= len(peers):
            return None
        start = seq % len(peers)
        return [peers[(start + i) % len(peers)] for i in range(need)]

    def _invalid_request(self, wanted: frozenset[str]) -> str:
        if not wanted:
            return "empty request: name at least one area"
        if len(wanted) > self._config.max_areas:
            return f"request names {len(wanted)} areas, more than the limit {self._config.max_areas}"
        for area in sorted(wanted):
            if not isinstance(area, str) or area not in self._conflicts:
                return f"unknown area {area!r}: not in the conflict relation"
        return ""

    def _low_water_mark(self) -> int:
        return min((o.seq for o in self.own.values()), default=self.next_seq)

    def _request_message(self, own: OwnRequest) -> Request:
        ctx = self._ctx
        return Request(self._me, ctx.clock, ctx.incarnation, own.seq, own.ts, own.areas, self._low_water_mark())

    def _release_message(self, own: OwnRequest) -> Release:
        ctx = self._ctx
        return Release(self._me, ctx.clock, ctx.incarnation, own.rid, own.keep, self._low_water_mark())
