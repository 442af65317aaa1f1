"""Lost state: a node whose store lost its records (or was rolled back) learns from its peers what it lost, and its
voter abstains meanwhile; the records of a store are checked at every start (`check_state`).

Theory of operation
-------------------
A voter's safety rests on its persisted votes (docs/protocol.md, safety argument, step 1). A store that lost them —
a deleted WAL, an emptied file, a restored older snapshot — must not vote from what is left: a vote it gave and forgot
may still be counted by a requester, for a held or a pending request. The file alone cannot always tell (a deleted
WAL leaves a valid-looking database), so the peers help:

* Every restart of a store that is not new runs the **start check**: `Sync(store, recover=0, inc, boot)` to every
  peer until it answered; meanwhile (`checking`) the voter abstains, no request id is issued and the records are
  kept as they are (pending ones maybe held, ghosts not released, ``durable_seq`` kept). Each peer answers
  `SyncState`: what it knows of this node (its newest incarnation, its highest request seq and vote number, the
  votes of this node it counts), the peer's own held (or maybe held) requests, the grants and waiting ballots the
  peer (as a voter) holds for this node's requests, and its force-releases; from then on the peer counts only votes
  stamped with this node's new boot (`stale_vote`), so a vote sent before the restart and forgotten by a rollback
  is never counted. When all answered and nothing shows a lost vote, the check ends (`_end_check`): the others'
  held and maybe-held requests become grants here, stale held records are released, requests a rollback may have
  hidden are held or asked again, the rest is withdrawn or released, and the voter votes.
* A node starts **recovering** when its store is amnesic (no store id, or a recovery was under way: `StoreState`),
  or when an answer shows that the peers saw more of it than its store remembers (a rollback: an incarnation, a
  request seq or a vote number beyond its own, or a counted vote the store does not hold). It takes a new store
  id (persisted with a ``recovering`` mark) and sends ``Sync(recover=1)``. While recovering its voter **abstains**
  (answers no request) and its requester refuses new requests (``Refused(…, "recovering lost state; request
  again")``); releases, force-releases and sync answers are handled as usual.
* A peer that receives ``Sync(recover=1)`` from a voter, with a store id it has not handled yet
  (`Resync.on_sync`), withdraws every pending request (they may carry a forgotten vote of the sender:
  ``Refused(…, "voter V lost its state; request again")``) and moves its recovering requests (maybe held: never
  withdrawn) to a new incarnation, so that only answers to that incarnation count for them — an old vote of the
  sender still in flight can no longer be counted. Its answer then lists its held and recovering requests. A peer
  that is recovering itself does not answer yet.
* Once every roster peer answered (an operator-removed courier, force-released and not heard of since, excepted),
  the node installs every reported held (or maybe held) request of another courier as a grant of its voter (so it
  never grants against a vote it may have forgotten), resumes its incarnation, request ids and vote numbers above
  everything reported; of its own requests the voters report, it holds again those a quorum grants, gives its own
  vote again to those that only its forgotten vote can have made held (if nothing held conflicts), asks the voters
  again for the ambiguous ones (a recovering request) and releases the others; then it clears the mark and votes.

Contested maybe-held requests (two conflicting ones, or one and this courier's request only its forgotten vote can
have made held) get a *silent* grant here after a recovery (`Voter.install`): it blocks, and is never counted until
the contest is over; the courier itself resolves what votes cannot (`ReservationNode.abandon_recovering`).

Safety (docs/protocol.md, "Lost state"): every request that may count a forgotten vote of the node was, when its
courier answered, either held (then installed as a grant here until released) or pending (then withdrawn, or moved
to an incarnation whose answers the forgotten vote cannot be); requests created later never met the forgotten votes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.context import Incarnations, Membership, NodeContext
from minifab.protocol.messages import MAX_INT, MAX_PATH, Grant, Sync, SyncState, request_owner, request_seq
from minifab.protocol.outputs import Granted, Released
from minifab.protocol.requester import OwnRequest, Requester, RequestState, RetransmitTimeout
from minifab.protocol.store import StoreDamaged, StoreState
from minifab.protocol.voter import Voter

__all__ = ["Resync", "check_state"]

_log = logging.getLogger("minifab.protocol.node")

_GRANT_KEYS = frozenset({"requester", "inc", "seq", "ts", "areas", "grant"})  # and "silent", if set
_OWN_KEYS = frozenset({"seq", "ts", "areas", "state", "keep"})
_META_KEYS = ("incarnation", "next_seq", "durable_seq", "lamport", "next_grant", "recovering")


def _bad(state: StoreState, what: str) -> StoreDamaged:
    return StoreDamaged(f"{state.where}: the reservation store is inconsistent: {what}; refusing to start")


def _int_ok(value: Any) -> bool:
    return type(value) is int and 0 <= value <= MAX_INT


def check_state(state: StoreState, membership: Membership, conflicts: ConflictRelation) -> None:
    """Refuse (`StoreDamaged`, naming the file and the damage) records this node could not have written: missing or
    unknown keys, unknown request states, numbers outside 0..2^53-1, couriers outside the roster, areas outside the
    layout's conflict relation, a held request whose areas conflict with another courier's grant here."""
    roster, areas = set(membership.roster), conflicts.areas
    for key, value in state.meta.items():
        if not _int_ok(value):
            raise _bad(state, f"meta {key!r} = {value!r} is not an integer in 0..2^53-1")
    for rid, rec in state.grants.items():
        if set(rec) - {"silent"} != _GRANT_KEYS or rec.get("silent", True) is not True:
            raise _bad(state, f"grant {rid!r} has keys {sorted(rec)}, expected {sorted(_GRANT_KEYS)}")
        if rec["requester"] not in roster or request_owner(rid) != rec["requester"]:
            raise _bad(state, f"grant {rid!r}: requester {rec['requester']!r} is not its roster courier")
        for name in ("inc", "seq", "ts", "grant"):
            if not _int_ok(rec[name]):
                raise _bad(state, f"grant {rid!r}: {name} = {rec[name]!r} is not an integer in 0..2^53-1")
        _check_areas(state, f"grant {rid!r}", rec["areas"], areas)
    grants = list(state.grants.items())
    for i, (rid_a, a) in enumerate(grants):
        for rid_b, b in grants[i + 1 :]:
            if a["requester"] != b["requester"] and conflicts.sets_conflict(
                frozenset(a["areas"]), frozenset(b["areas"])
            ):
                raise _bad(state, f"grants {rid_a!r} and {rid_b!r} of different couriers conflict")
    for rid, rec in state.own.items():
        keys = set(rec) - {"lazy"}
        if keys != _OWN_KEYS:
            raise _bad(state, f"own request {rid!r} has keys {sorted(rec)}, expected {sorted(_OWN_KEYS)}")
        if request_owner(rid) != membership.node_id:
            raise _bad(state, f"own request {rid!r} is not this node's")
        if rec["state"] not in {s.value for s in RequestState}:
            raise _bad(state, f"own request {rid!r}: unknown state {rec['state']!r}")
        for name in ("seq", "ts"):
            if not _int_ok(rec[name]):
                raise _bad(state, f"own request {rid!r}: {name} = {rec[name]!r} is not an integer in 0..2^53-1")
        _check_areas(state, f"own request {rid!r}", rec["areas"], areas)
        _check_areas(state, f"own request {rid!r}", rec["keep"], areas)
        if not set(rec["keep"]) <= set(rec["areas"]):
            raise _bad(state, f"own request {rid!r}: keep {rec['keep']} is not within its areas")
    for table, values in (("tombstones", state.tombstones), ("low_water", state.low_water), ("forced", state.forced)):
        for courier in values:
            if courier not in roster:
                raise _bad(state, f"{table}: courier {courier!r} is not in the roster")
    for op, courier in state.forces.items():
        if courier not in roster:
            raise _bad(state, f"force-release {op!r}: courier {courier!r} is not in the roster")


def _check_areas(state: StoreState, where: str, value: Any, known: frozenset[str]) -> None:
    if not isinstance(value, list) or not all(isinstance(a, str) for a in value):
        raise _bad(state, f"{where}: areas {value!r} are not a list of area ids")
    unknown = sorted(set(value) - known)
    if unknown:
        raise _bad(state, f"{where}: area(s) {unknown} not in the layout's conflict relation")


class Resync:
    """The start check and the recovery of lost state (see the module docstring)."""

    def __init__(
        self,
        ctx: NodeContext,
        config: NodeConfig,
        rto: RetransmitTimeout,
        incarnations: Incarnations,
        requester: Requester,
        voter: Voter,
        new_store_id: Callable[[], int],
    ) -> None:
        self._ctx = ctx
        self._m = ctx.membership
        self._config = config
        self._rto = rto
        self._incarnations = incarnations
        self._requester = requester
        self._voter = voter
        self._conflicts = voter.conflicts
        self._new_store_id = new_store_id
        self.store_id = 0
        self.recovering = False
        self.checking = False  # the start check runs: this voter abstains until every peer answered
        self.voter_boot: dict[str, int] = {}  # peer -> its boot, from its newest Sync: only its votes count
        self._restored: set[str] = set()  # own request ids in the store at start
        self._durable_seq = 0  # the store's durable_seq at start
        self._restored_held: set[str] = set()  # own requests held in the store at start (a rollback may be stale)
        self._restored_pending: set[str] = set()  # own requests pending (not lazy) in the store at start
        self._answers: dict[str, SyncState] = {}
        self._due: dict[str, float] = {}
        self._backoff: dict[str, float] = {}
        self._handled: dict[str, int] = {}  # peer -> its recovering store id whose Sync this node handled
        self._lost_seen: dict[str, int] = {}  # peer -> its newest recovering store id seen in a Sync
        self._reask_at = 0.0

    # -------------------------------------------------------------------------------------------- start
    def start(self, state: StoreState, now: float) -> None:
        """At start: recover if the store lost its state, else check it against the peers (`Sync(recover=0)`,
        repeated until every peer answered; the voter abstains meanwhile)."""
        self._restored = set(state.own)  # finished since, they are gone from the requester, not unknown
        meta = state.meta  # every own request below durable_seq without a record is finished, rolled back or not
        self._durable_seq = 0 if state.amnesic else meta.get("durable_seq", meta.get("next_seq", 0))
        self._restored_held = {rid for rid, rec in state.own.items() if rec["state"] == RequestState.HELD.value}
        self._restored_pending = {  # kept, maybe held, until the check resolves them (a rollback may hide a grant)
            rid for rid, rec in state.own.items() if rec["state"] == RequestState.PENDING.value and not rec.get("lazy")
        }
        if state.amnesic:
            self._begin(now, "its store lost its state" if state.store_id is None else "a recovery was under way")
            return
        self.store_id = state.store_id or 0
        if state.meta.get("incarnation", 0) == 0:
            self._voter.echo(now)
            self._requester.release_ghosts(now)
            return  # a new store: nothing to check against
        self.checking = True
        self._voter.abstaining = True
        self._requester.recovering_state = True  # request ids in use may be beyond the store's: none is issued
        self._answers.clear()
        self._reask_at = now + self._config.max_backoff
        for peer in self._m.peers:  # asked with the first tick (due now)
            self._due[peer] = now
            self._backoff[peer] = self._rto.current()
        self._maybe_finish(now)

    def _begin(self, now: float, why: str) -> None:
        ctx = self._ctx
        self.recovering = True
        self.checking = False
        self._voter.abstaining = True
        self._requester.recovering_state = True
        self.store_id = self._new_store_id()
        self._answers.clear()
        self._reask_at = now + self._config.max_backoff
        ctx.batch.set_identity(self.store_id)
        ctx.batch.set_meta("recovering", 1)
        ctx.must_commit = True
        ctx.counters["lost_state"] += 1
        for own in self._requester.own.values():  # maybe held (lazy, or kept pending): this voter's "queued" for it
            if own.state is RequestState.PENDING and own.recovering:  # proves nothing, the vote may be the one lost
                own.forgot = True
        _log.warning(
            "%s: %s: the voter abstains and requests are refused until every peer told what it lost", ctx.node_id, why
        )
        for peer in self._m.peers:
            self._due[peer] = now
            self._backoff[peer] = self._rto.current()
        self._send_syncs(now, force=True)
        self._maybe_finish(now)

    # ------------------------------------------------------------------------------------------ messages
    def on_sync(self, msg: Sync, now: float) -> None:
        """A peer asks what this node knows of it (and, if it lost its state, withdraws what may count its votes)."""
        ctx, peer = self._ctx, msg.sender
        if msg.recover and self._lost_seen.get(peer) != msg.store:  # the peer lost its store since it answered us:
            self._lost_seen[peer] = msg.store  # what it reported (its maybe-held requests) may be gone: ask again
            if peer in self._answers and (self.checking or self.recovering):
                del self._answers[peer]
                self._due[peer] = now
                self._backoff[peer] = self._rto.current()
        if self.recovering:
            ctx.ignore("sync_while_recovering")  # our own view is incomplete: it asks again
            return
        known_inc = self._incarnations.newest.get(peer, 0)
        new_store = bool(msg.recover) and self._handled.get(peer) != msg.store  # a lost store: its inc starts low
        if msg.inc >= known_inc or new_store:  # its newest start: from now on only votes of this boot count
            self.voter_boot[peer] = msg.boot
        if new_store:
            self._handled[peer] = msg.store
            if peer in self._m.voters:  # only a voter's forgotten votes can be counted
                self._requester.voter_lost_state(peer, now)
        self._incarnations.note(peer, msg.inc)
        ctx.send(peer, self._answer(peer, msg.store, known_inc, msg.boot))

    def _answer(self, peer: str, store: int, known_inc: int, boot: int) -> SyncState:
        ctx = self._ctx
        own = self._requester.own.values()
        held = [(o.rid, o.ts, o.keep) for o in own if o.state is RequestState.HELD and o.keep]
        # maybe held: recovering (a lazy record, or resolved so by a check or recovery); a record kept pending during
        # this node's own start check is maybe held only if this store was rolled back too (not covered: one lost
        # store at a time)
        maybe = [(o.rid, o.ts, o.areas) for o in own if o.recovering and o.lazy]
        mine, waits, vseq = self._voter.about(peer)
        forced = sorted(self._incarnations.forced.items())
        votes = [(o.rid, o.votes[peer]) for o in own if o.state is not RequestState.DONE and peer in o.votes]
        return SyncState(
            ctx.node_id, ctx.clock, store, known_inc, vseq, self._requester.vote_seen.get(peer, 0),
            tuple(held[:MAX_PATH]), tuple(maybe[:MAX_PATH]), tuple(mine[:MAX_PATH]), tuple(waits[:MAX_PATH]),
            tuple(forced[:MAX_PATH]), tuple(votes[:MAX_PATH]), boot,
        )

    def stale_vote(self, msg: Grant) -> bool:
        """Whether ``msg`` is a vote of an older boot of its voter than the one whose `Sync` this node answered
        (sent before a restart that may have rolled the voter's store back): never counted."""
        known = self.voter_boot.get(msg.sender)
        if known is None or msg.boot == known:
            return False
        seen = self._requester.vote_seen
        seen[msg.sender] = max(seen.get(msg.sender, 0), msg.grant + 1)  # what the peers saw: the next check's
        return True

    def on_state(self, msg: SyncState, now: float) -> None:
        """A peer's answer: a rollback shows here (start check), or one more piece of a recovery."""
        ctx, peer = self._ctx, msg.sender
        if msg.store != self.store_id or msg.boot != ctx.boot:  # an answer to another store, or to an earlier start
            ctx.ignore("old_sync_answer")
            return
        if any(request_owner(rid) != peer for rid, _, _ in msg.held + msg.maybe) or any(
            request_owner(rid) != ctx.node_id for rid, _, _ in msg.mine
        ) or any(request_owner(rid) != ctx.node_id for rid, _, _ in msg.waits) or any(
            request_owner(rid) != peer for rid, _ in msg.votes
        ) or any(
            not areas <= self._conflicts.areas for _, _, areas in msg.held + msg.maybe + msg.mine + msg.waits
        ):
            ctx.ignore("bad_sync_answer")
            return
        self._due.pop(peer, None)
        if not self.recovering and not self.checking:
            ctx.ignore("late_sync_answer")
            return
        if self.checking:
            behind = self._behind(msg)
            if behind:
                self._voter.forget()  # its votes are those of an older copy: recover like a wiped voter
                self._begin(now, f"peer {peer} knows {behind}: the store was rolled back")
                return
        self._answers[peer] = msg
        self._maybe_finish(now)

    def _behind(self, msg: SyncState) -> str:
        """What ``msg`` shows this node forgot (empty: nothing)."""
        ctx = self._ctx
        if msg.vinc > ctx.incarnation:
            return f"incarnation {msg.vinc} (this store is at {ctx.incarnation})"
        if msg.vseq > self._requester.next_seq:
            return f"request seq {msg.vseq - 1} (this store reserved up to {self._requester.next_seq - 1})"
        if msg.vgrant > self._voter.next_grant:
            return f"vote number {msg.vgrant - 1} (this store numbered up to {self._voter.next_grant - 1})"
        for rid, grant in msg.votes:
            if not self._voter.holds_vote(rid, grant):
                return f"this node's vote {grant} for {rid}, which the store does not hold"
        return ""

    def _granting(self) -> dict[str, set[str]]:
        """Own request id → the committee members whose answers report a grant for it."""
        by: dict[str, set[str]] = {}
        for answer in self._answers.values():
            if answer.sender in self._m.voters:
                for rid, _, _ in answer.mine:
                    by.setdefault(rid, set()).add(answer.sender)
        return by

    def _release_unbacked(self, now: float) -> None:
        """Release every held request of this node that `_unbacked` finds (counted, one ``Released``)."""
        stale = self._unbacked()
        if stale:
            requester, ctx = self._requester, self._ctx
            before = requester.held()
            for own in stale:
                ctx.counters["stale_holdings_released"] += 1
                requester.begin_release(own, frozenset(), now)
            ctx.emit(Released(before - requester.held()))

    def _unbacked(self) -> list[OwnRequest]:
        """Own requests held in the store at start that too few voters grant for them to be held: records of a
        store rolled back to before their release (this node's own vote and excused voters' count as given)."""
        by = self._granting()
        unknown = (1 if self._m.is_voter else 0) + sum(1 for v in self._m.voter_peers if v not in self._answers)
        return [
            own for rid in sorted(self._restored_held, key=request_seq)
            if (own := self._requester.own.get(rid)) is not None and own.state is RequestState.HELD and own.keep
            and len(by.get(rid, ())) + unknown < self._m.quorum
        ]

    def _deferred(self) -> list[OwnRequest]:
        """The pending records of the store still kept, maybe held, until the check or recovery resolves them."""
        own = self._requester.own
        pending = [own.get(rid) for rid in sorted(self._restored_pending, key=request_seq)]
        self._restored_pending.clear()
        return [o for o in pending if o is not None and o.state is RequestState.PENDING and o.recovering]

    def _end_check(self, now: float) -> None:
        """Every peer answered the start check and none showed that the voter lost a vote (`_behind`): learn the
        holdings, resolve this courier's records that a rollback may have made stale, then vote again.

        Others' held and maybe-held requests become grants here (never sent), so that this voter never grants
        against a vote of a lost part of its store; a held record too few voters grant is released (stale); a
        request the store does not know, or has as pending, that a quorum grants is held again, one that only this
        node's own (maybe forgotten) vote or an excused voter's can have made held is asked of the voters again
        (maybe held: the courier does not move) with this voter's vote, and the others are withdrawn or released.
        """
        ctx, requester, voter, quorum = self._ctx, self._requester, self._voter, self._m.quorum
        votes = self._m.is_voter
        own_maybe = voter.own_maybe()  # this courier's own maybe-held requests
        for answer in self._answers.values() if votes else ():  # (maybe) held elsewhere: a grant here
            for rid, ts, areas in answer.held:
                voter.install(rid, answer.sender, ts, areas, now)
            for rid, ts, areas in answer.maybe:  # no vote was lost here (the check passed): it may vote for it,
                # unless it conflicts with this courier's own maybe-held request, which a rollback the check cannot
                # see (one that took only this node's vote for its own request) may hide: then silent (`_contested`)
                mine = any(self._conflicts.sets_conflict(areas, theirs) for theirs in own_maybe)
                voter.install(rid, answer.sender, ts, areas, now, silent=mine)
        self._release_unbacked(now)
        by = self._granting()
        # this voter's own vote may be lost (a rollback); a removed voter's is not counted here: a rollback together
        # with a removal is two faults, what only both knew is gone (docs/protocol.md "Lost state", known limits)
        unknown = 1 if votes else 0
        held_elsewhere = [frozenset(a) for x in self._answers.values() for _, _, a in x.held]
        maybe_elsewhere = [frozenset(a) for x in self._answers.values() for _, _, a in x.maybe]
        sets_conflict = self._conflicts.sets_conflict

        def not_held(areas: frozenset[str], granted: int) -> bool:  # no quorum, or another courier holds a conflict
            return granted + unknown < quorum or any(sets_conflict(areas, theirs) for theirs in held_elsewhere)

        def own_vote(rid: str, ts: int, areas: frozenset[str]) -> None:  # given again unless a maybe-held conflicts
            if self._m.is_voter and not any(sets_conflict(areas, theirs) for theirs in maybe_elsewhere):
                voter.install(rid, ctx.node_id, ts, areas, now)

        reported: dict[str, tuple[int, frozenset[str]]] = {}
        for answer in self._answers.values():
            for rid, ts, areas in answer.mine + answer.waits:
                if rid not in requester.own:
                    old = reported.get(rid, (ts, frozenset()))
                    reported[rid] = (old[0], old[1] | areas)
        lost: list[str] = []
        for rid, (ts, areas) in sorted(reported.items(), key=lambda kv: request_seq(kv[0])):
            granted = len(by.get(rid, ()))
            if self._known(rid) or not_held(areas, granted):
                lost.append(rid)  # no quorum can have granted it: released
            elif granted >= quorum:
                requester.adopt_held(rid, ts, areas, now)
            else:
                own_vote(rid, ts, areas)
                requester.adopt_recovering(rid, ts, areas, now)
        requester.release_lost(lost, now)
        for own in self._deferred():
            granted = len(by.get(own.rid, ()))
            if not_held(own.areas, granted):
                requester.withdraw_restarted(own, now)
            elif granted >= quorum:  # held since (a rollback): held again
                own.state, own.keep, own.recovering = RequestState.HELD, own.areas, False
                ctx.batch.put_own(own.rid, own.record())
                ctx.counters["adopted_held"] += 1
                ctx.emit(Granted(own.rid, own.areas))
            else:
                own_vote(own.rid, own.ts, own.areas)
                own.forgot = own.lazy = True
                requester.ask_voters(own, now, sample=False)
        requester.release_ghosts(now)
        self.checking = False
        self._due.clear()
        self._restored_held.clear()
        voter.abstaining = False
        requester.recovering_state = False
        ctx.counters["checked_state"] += 1
        voter.echo(now)
        voter.schedule(now)

    def _contested(self, courier: str, areas: frozenset[str]) -> bool:
        """Whether a maybe-held request of ``courier`` conflicts with another courier's maybe-held request, or with
        one of this node's requests the store lost or left pending: this voter's forgotten vote may have gone to
        either, so it votes for neither (`Voter.install`, ``silent``)."""
        conflict = self._conflicts.sets_conflict
        others = [frozenset(a) for x in self._answers.values() if x.sender != courier for _, _, a in x.maybe]
        if courier != self._ctx.node_id:
            others += [o.areas for o in self._requester.own.values() if o.recovering]
            others += [frozenset(a) for x in self._answers.values() for rid, _, a in x.mine + x.waits
                       if rid not in self._requester.own]
        return any(conflict(areas, theirs) for theirs in others)

    def durable_floor(self) -> int | None:
        """The ``durable_seq`` every commit keeps while the check or recovery runs (``None``: the requester's)."""
        return self._durable_seq if self.checking or self.recovering else None

    def _known(self, rid: str) -> bool:
        """Whether own request ``rid`` is known to the requester, or known to be finished (not lost in a rollback)."""
        return rid in self._requester.own or rid in self._restored or request_seq(rid) < self._durable_seq

    # ---------------------------------------------------------------------------------------------- end
    def _waiting_for(self) -> list[str]:
        """The peers whose answer the recovery still needs (force-released couriers not heard of are excused)."""
        forced: dict[str, int] = dict(self._incarnations.forced)
        for answer in self._answers.values():
            for courier, inc in answer.forced:
                forced[courier] = max(inc, forced.get(courier, -1))
        newest = self._incarnations.newest
        return [
            p for p in self._m.peers if p not in self._answers and not forced.get(p, -1) >= newest.get(p, 0)
        ]

    def _maybe_finish(self, now: float) -> None:
        if not (self.recovering or self.checking) or self._waiting_for():
            return
        if self.checking:
            self._end_check(now)
            return
        ctx, requester, voter = self._ctx, self._requester, self._voter
        answers = list(self._answers.values())
        for answer in answers:
            for courier, inc in answer.forced:
                if inc > self._incarnations.forced.get(courier, -1):
                    self._incarnations.forced[courier] = inc
                    ctx.batch.set_forced(courier, inc)
        newest = max((a.vinc for a in answers), default=0)
        if newest >= ctx.incarnation:
            ctx.incarnation = newest + 1
        ctx.batch.set_meta("incarnation", ctx.incarnation)
        voter.resume_numbers(max((a.vgrant for a in answers), default=0))
        requester.resume_ids(max((a.vseq for a in answers), default=0))
        votes = self._m.is_voter
        for answer in answers if votes else ():  # held elsewhere: a grant here, so nothing is granted against them
            for rid, ts, areas in answer.held:
                voter.install(rid, answer.sender, ts, areas, now)
        grants: dict[str, tuple[int, set[str], set[str]]] = {}  # own rid -> ts, areas, voters that grant it
        for answer in answers:  # what the voters know of this node's requests: granted, or waiting there
            for entries, granting in ((answer.mine, True), (answer.waits, False)):
                for rid, ts, areas in entries:
                    entry = grants.setdefault(rid, (ts, set(), set()))
                    entry[1].update(areas)
                    if granting and answer.sender in self._m.voters:
                        entry[2].add(answer.sender)
        maybe_elsewhere = [(a.sender, frozenset(areas)) for a in answers for _, _, areas in a.maybe]
        quorum = self._m.quorum
        excused = sum(1 for v in self._m.voter_peers if v not in self._answers)
        adopted = recovered = 0
        for rid, (ts, areas_set, by) in sorted(grants.items(), key=lambda kv: request_seq(kv[0])):
            areas = frozenset(areas_set)
            if self._known(rid):
                continue
            unknown = (1 if votes else 0) + excused  # our own forgotten vote, and those of excused voters
            if len(by) >= quorum:  # a quorum of live grants: held (the courier may be in its areas)
                pass
            elif len(by) + unknown < quorum or voter.conflicts_with_grants(ctx.node_id, areas):
                continue  # no quorum can have granted it (a conflicting request is held): released below
            elif not votes or len(by) + 1 < quorum or any(
                self._conflicts.sets_conflict(areas, theirs) for _, theirs in maybe_elsewhere
            ):
                # held only if forgotten votes went to it (ours, or an excused voter's: a removed courier's), and
                # ours alone cannot make it a quorum now, or another courier's maybe-held request conflicts: it is
                # asked of the voters again and stays maybe held (the courier does not move) until resolved
                recovered += 1
                requester.adopt_recovering(rid, ts, areas, now)
                continue
            # else: held only if our forgotten vote went to it, nothing held conflicts: our vote goes to it again
            adopted += 1
            requester.adopt_held(rid, ts, areas, now)
            if votes:
                voter.install(rid, ctx.node_id, ts, areas, now)
        for answer in answers if votes else ():  # maybe held elsewhere: kept out too (or queued behind ours)
            for rid, ts, areas in answer.maybe:
                voter.install(rid, answer.sender, ts, areas, now, self._contested(answer.sender, areas))
        unknown_rids = (r for r in grants if r not in requester.own)  # finished, or not held: released
        requester.release_lost(sorted(unknown_rids, key=request_seq), now)
        requester.release_ghosts(now)
        for own in self._deferred():  # pending in a rolled-back store: held since, maybe, or never
            by = grants.get(own.rid, (0, set(), set()))[2]
            if len(by) >= quorum:  # a quorum of live grants: held (the courier may be in its areas)
                own.state, own.keep, own.recovering = RequestState.HELD, own.areas, False
                ctx.batch.put_own(own.rid, own.record())
                ctx.counters["adopted_held"] += 1
                ctx.emit(Granted(own.rid, own.areas))
            elif len(by) + excused + (1 if votes else 0) >= quorum:  # held only if forgotten votes went to it
                recovered += 1
                own.forgot = own.lazy = True
                requester.ask_voters(own, now, sample=False)  # the courier does not move until it is resolved
            else:
                requester.withdraw_restarted(own, now)
        self._release_unbacked(now)  # a rolled-back store's holdings released since: give them up again
        self._restored_held.clear()
        self._due.clear()
        self.recovering = False
        voter.abstaining = False
        requester.recovering_state = False
        ctx.batch.set_meta("recovering", 0)
        ctx.must_commit = True
        ctx.counters["recovered_state"] += 1
        _log.warning(
            "%s: lost state recovered from %d peers: %d held request(s) of others kept out, %d of its own adopted,"
            " %d asked of the voters again; voting again", ctx.node_id, len(answers),
            sum(len(a.held) for a in answers), adopted, recovered,
        )
        voter.echo(now)
        voter.schedule(now)

    # ------------------------------------------------------------------------------------------- timers
    def _send_syncs(self, now: float, force: bool = False) -> None:
        ctx = self._ctx
        for peer, due in list(self._due.items()):
            if due > now and not force:
                continue
            sync = Sync(ctx.node_id, ctx.clock, self.store_id, int(self.recovering), ctx.incarnation, ctx.boot)
            ctx.send(peer, sync)
            self._due[peer] = now + self._rto.next_interval(self._backoff, peer)

    def tick(self, now: float) -> None:
        """Repeat the recovery's `Sync` to the peers that owe an answer (and, while some still do, to the others
        now and then, whose force-release records may excuse a removed courier)."""
        if not self.recovering and not self.checking:
            return
        for peer in self._waiting_for():
            self._due.setdefault(peer, now)
        if now >= self._reask_at:  # later answers may carry force-releases that excuse a removed courier
            self._reask_at = now + self._config.max_backoff
            for peer in self._answers:
                self._due.setdefault(peer, now)
        self._send_syncs(now)

    def next_deadline(self) -> float | None:
        """When the next `Sync` is due."""
        return min(self._due.values()) if self._due else None

    def peer_back(self, peer: str, now: float) -> None:
        """A peer came back: ask it at once."""
        if (self.recovering or self.checking) and peer in self._due:
            self._due[peer] = now
