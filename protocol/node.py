"""`ReservationNode`: the sans-I/O reservation state machine of one agent, both requester and voter.

Events come in (`request`, `release`, `withdraw`, `receive`, `tick`, `peer_liveliness`, `force_release`), each with
the current time; outputs come out (`Send` for the transport, `Granted`/`Refused`/`Released`/`Deadlock` for the
agents layer). The node never does I/O itself except through its `Store`, whose batch for an event is committed
before the event's outputs are returned, so no message and no output ever depends on unpersisted state.

Protocol (see ``docs/protocol.md``): a request is sent to every voter of the committee (by default the whole roster)
and holds its areas once a strict majority of the committee granted it. A voter never holds two grants of different
couriers with conflicting areas, keeps a grant until the requester releases or relinquishes that numbered vote, and
persists grants before replying. Contention: a voter asks a younger, not-yet-held grant to yield (`Inquire`) on behalf
of an older waiting request; the requester gives the vote back (`Relinquish`) and never counts that vote number again.
Priority is the request's age ``(ts, courier)``. A request's own record is written lazily (committed with the event
that makes it held, before `Granted`); request ids come from a block reserved on disk, so they are never reused.

Theory of operation
-------------------
The node is a composition of role objects, each with its own state, and this core, which owns none of the
protocol's decisions:

======================  ==================================================================  ===================
object                  state and decisions                                                 module
======================  ==================================================================  ===================
`Requester`             this courier's requests, vote counting, releases, request ids, RTT  ``requester.py``
`Voter`                 ballots, grants, queue, scheduling, inquiries, tombstones           ``voter.py``
`Prober`                deadlock probe rounds and forwarding                                ``prober.py``
`ForceReleaser`         force-release operations and their handling                         ``force_release.py``
`Resync`                the start check against the peers, the recovery of lost state       ``recovery.py``
`ViewPublisher` & co.   occupancy views out (a voter) and in (outside the committee)        ``occupancy.py``
`NodeContext` & co.     membership, Lamport clock, incarnation, counters, the event         ``context.py``
======================  ==================================================================  ===================

The core keeps four rules:

* **Rule 1 — one commit point.** Every entry point runs as one *event* (`_event`): the body and the messages it
  addressed to this node itself, then the commit of the event's batch, then the outputs are returned. If the
  commit fails, the node refuses every further call (memory would be ahead of disk).
* **Rule 2 — deferred commits.** An event whose outputs assert nothing that must survive a crash (`_deferrable`:
  only ``req``, ``queued``, ``inquire``, ``probe`` and ``view`` messages, or a lazy `Granted` whose pending record is
  on disk)
  is not committed: its batch is kept, in order, and committed first thing with the next event that commits, or by
  `flush`.
* **Rule 3 — dispatch.** A decoded message goes to exactly one role's handler (`_handlers`); messages for voters
  reach only a voter, and votes (and occupancy views) count only from committee members (safety: majorities of one
  committee).
* **Rule 4 — views last.** At the end of every event, after its local deliveries, a committee voter publishes its
  occupancy view if one is due (`ViewPublisher.publish`); views are for planning only and never wait for a commit.

Restart (`start`) restores each role from the store in a fixed order — the voter (and its reconciliation echo of
every persisted vote), the force-release operations, the removal record, then the requester (withdrawal or recovery
of pending requests — kept, maybe held, while the start check runs —, resumed releases), then the start check or, for
a store that lost its state, the recovery from the peers (``recovery.py``; ghosts are released and votes echoed when
it ends) — as one event that always commits. The store's records are checked
first (`check_state`): an inconsistent store refuses to start, naming the file and the damage.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.context import Incarnations, Membership, NodeContext
from minifab.protocol.errors import ProtocolError
from minifab.protocol.force_release import ForceAuthorizer, ForceReleaser
from minifab.protocol.ingress import DropLog, IngressGuard
from minifab.protocol.messages import (
    VERSION,
    ForceAck,
    ForceRelease,
    Grant,
    Held,
    Inquire,
    MalformedMessage,
    Message,
    OccupancyView,
    Probe,
    Queued,
    Release,
    ReleaseAck,
    Relinquish,
    Request,
    Sync,
    SyncState,
    VersionMismatch,
    decode,
)
from minifab.protocol.occupancy import ViewBoard, ViewPublisher
from minifab.protocol.outputs import Granted, Output, Send
from minifab.protocol.prober import Prober
from minifab.protocol.recovery import Resync, check_state
from minifab.protocol.requester import Requester, RequestState, RetransmitTimeout
from minifab.protocol.store import Batch, Store, new_store_id
from minifab.protocol.voter import Voter, VoterView

__all__ = ["ReservationNode"]

_log = logging.getLogger(__name__)

_DEFERRABLE_TAGS = ("req", "queued", "inquire", "probe", "view")
_DEFERRABLE_PREFIXES = tuple(f'{{"v":{VERSION},"t":"{tag}"'.encode() for tag in _DEFERRABLE_TAGS)
_TO_VOTERS = frozenset({Request, Relinquish, Held, Release})  # handled by a voter only
_FROM_VOTERS = frozenset({Grant, Queued, Inquire, ReleaseAck, OccupancyView})  # only from a committee member
_DEFAULT_CONFIG = NodeConfig()


class ReservationNode:
    """The reservation state machine of agent ``node_id`` among ``roster``.

    ``voters`` (or ``config.voters``; default: the whole roster) is the committee: a request needs grants from a
    strict majority of it. Non-voters only request. Every node of a cluster must use the same roster and committee.
    """

    def __init__(
        self,
        node_id: str,
        roster: Sequence[str],
        conflicts: ConflictRelation,
        store: Store,
        config: NodeConfig = _DEFAULT_CONFIG,
        *,
        voters: Iterable[str] | None = None,
        force_authority: ForceAuthorizer | None = None,
    ) -> None:
        """``force_authority``: checks the operator's authorization of every ``ForceRelease`` (None: believe any)."""
        membership = Membership.of(node_id, roster, voters if voters is not None else config.voters)
        self.membership = membership
        self.node_id = node_id
        self.roster: tuple[str, ...] = membership.roster
        self.peers: tuple[str, ...] = membership.peers
        self.voters: tuple[str, ...] = membership.voters
        self.voter_peers: tuple[str, ...] = membership.voter_peers
        self.is_voter = membership.is_voter
        self.conflicts = conflicts
        self.store = store
        self.config = config
        self.alive: dict[str, bool] = {}  # telemetry only (peer_liveliness): never used for safety
        self._started = False  # start() ran: every other entry point requires it
        self._broken = ""  # why a commit failed: every later call is refused
        self._deferred = Batch()  # durable changes no output depends on yet: committed with the next batch
        self._held: frozenset[str] | None = frozenset()  # `held`, cached between events (None: compute again)
        self._ctx = ctx = NodeContext(membership)
        self._incarnations = Incarnations()
        self._rto = RetransmitTimeout(config)
        self._voter = Voter(ctx, config, conflicts, self._rto, self._incarnations)
        self._requester = Requester(
            ctx, config, conflicts, self._rto, self._incarnations, local_blockers=self._voter.waiting_blockers
        )
        self._voter.own_maybe = lambda: [o.areas for o in self._requester.own.values() if o.recovering]
        self._prober = Prober(ctx, config, self._requester)
        self._guard = IngressGuard(membership.roster, conflicts.areas)  # bounds of hostile input (ingress.py)
        self._drops = DropLog(_log, node_id, self._guard.bounds.warn_interval)
        self._forcer = ForceReleaser(
            ctx, config, self._rto, self._incarnations, self._requester, self._voter, force_authority
        )
        self._new_identity: Callable[[], int] = getattr(store, "new_identity", new_store_id)
        self._resync = Resync(
            ctx, config, self._rto, self._incarnations, self._requester, self._voter, self._new_identity
        )
        self._publisher = ViewPublisher(ctx, config, self._voter)  # occupancy views out (a voter), occupancy.py
        self._board = ViewBoard(ctx, config)  # and in (a node outside the committee)
        self._handlers: dict[type[Message], Callable[[Any, float], None]] = {
            Request: self._voter.on_request,
            Grant: self._requester.on_grant,
            Queued: self._requester.on_queued,
            Inquire: self._requester.on_inquire,
            Relinquish: self._voter.on_relinquish,
            Held: self._voter.on_held,
            Release: self._voter.on_release,
            ReleaseAck: self._requester.on_release_ack,
            Probe: self._prober.on_probe,
            ForceRelease: self._forcer.on_force,
            ForceAck: self._forcer.on_force_ack,
            Sync: self._resync.on_sync,
            SyncState: self._resync.on_state,
            OccupancyView: self._on_view,
        }

    # ------------------------------------------------------------------------------------------------ views
    @property
    def quorum(self) -> int:
        """Votes a request needs: a strict majority of the committee."""
        return self.membership.quorum

    @property
    def counters(self) -> Counter[str]:
        """What this node did and dropped (``sent_<tag>``, ``ignored_*``, ``malformed``, ``granted``, …)."""
        return self._ctx.counters

    @property
    def held(self) -> frozenset[str]:
        """Areas this courier holds now (granted, not yet released)."""
        if self._held is None:
            self._held = self._requester.held()
        return self._held

    @property
    def incarnation(self) -> int:
        """This node's incarnation: grows at every start (and when an operator force-released this courier)."""
        return self._ctx.incarnation

    @property
    def ghost_requests(self) -> frozenset[str]:
        """Request ids released at the last start: sent (maybe) but never persisted, so never granted."""
        return self._requester.ghost_requests

    @property
    def lost_state(self) -> bool:
        """The store lost its state (or was rolled back) and the node is recovering it from its peers: its voter
        abstains and new requests are refused (``recovery.py``)."""
        return self._resync.recovering

    @property
    def checking_state(self) -> bool:
        """The start check runs: the store looks intact and its voter abstains until every peer answered what it
        knows of this node (a rolled-back store then starts recovering, ``lost_state``; ``recovery.py``)."""
        return self._resync.checking

    @property
    def flush_after_request(self) -> bool:
        """Whether the runner should `flush` right after sending a request (``NodeConfig.lazy_held``)."""
        return self.config.lazy_held

    @property
    def recovering(self) -> dict[str, frozenset[str]]:
        """Requests pending at the last restart and not yet resolved (each ends in `Granted` or `Refused`): until
        then the courier may physically occupy their areas, so the agents layer waits before it moves."""
        return self._requester.recovering()

    def pending_requests(self) -> dict[str, frozenset[str]]:
        """This courier's requests still waiting for a majority (recovering ones excluded): request id → areas."""
        return self._requester.pending_requests()

    def voter_grants(self) -> dict[str, tuple[str, frozenset[str]]]:
        """The grants this voter holds: request id → (courier, areas)."""
        return self._voter.voter_grants()

    def voter_view(self) -> VoterView:
        """This voter's grants and queue as (courier, areas), oldest request first: the ``voter_grants`` and
        ``voter_queue`` of `snapshot` without building the rest of it (the agents layer reads it often). The same
        object is returned until a grant or a waiting request changes."""
        return self._voter.voter_view()

    def occupancy_view(self) -> VoterView:
        """The grants and queue as (courier, areas), oldest first, that this courier's brain plans with: a committee
        voter's own `voter_view`; for a node outside the committee, the merge of the fresh views the committee publishes
        to it (``OccupancyView`` messages, ``occupancy.py``, docs/protocol.md "Occupancy views"; empty until the
        first arrives). Planning only, never safety. The same object until it changes."""
        if self.is_voter:
            return self._voter.voter_view()
        return self._board.view

    @property
    def occupancy_sources(self) -> tuple[str, ...]:
        """The committee voters whose published views `occupancy_view` merges now (a voter: itself)."""
        return (self.node_id,) if self.is_voter else self._board.sources

    def snapshot(self) -> dict[str, Any]:
        """A JSON-able view: what this courier holds and waits for, and what this voter granted."""
        requester, voter = self._requester, self._voter
        return {
            "node": self.node_id,
            "incarnation": self._ctx.incarnation,
            "incarnations": dict(sorted(self._incarnations.newest.items())),  # of the others, as heard (force-release)
            "voters": list(self.voters),
            "quorum": self.quorum,
            "retransmit_timeout_s": self._rto.current(),
            "held": sorted(self.held),
            "holdings": requester.snapshot_holdings(),
            "waiting": requester.snapshot_waiting(),
            "releasing": requester.snapshot_releasing(),
            "voter_grants": voter.snapshot_grants(),
            "voter_queue": voter.snapshot_queue(),
            "peers_alive": dict(sorted(self.alive.items())),
            "counters": dict(sorted(self.counters.items())),
            "lost_state": self._resync.recovering,
            "checking_state": self._resync.checking,
        }

    # ------------------------------------------------------------------------------------------ entry points
    def start(self, now: float) -> list[Output]:
        """(Re)start: load persisted state, recover requests that were pending, resume unfinished releases.

        A request on disk as "pending" may have been held before the crash (its "held" is written lazily, see
        `_deferrable`): it is asked of the voters again, in the new incarnation, and becomes held (`Granted`) when the
        answers show it may be held, or is withdrawn (`Refused`) once they show it cannot have been (`recovering`)."""
        if self._started:
            raise ProtocolError(f"node {self.node_id!r} is already started")
        state = self.store.load()
        check_state(state, self.membership, self.conflicts)  # StoreDamaged: names the file and the damage
        self._started = True

        def run() -> None:
            ctx = self._ctx
            ctx.must_commit = True  # the new incarnation is on disk before anything else happens
            ctx.boot = self._new_identity()  # this start's grants carry it (recovery.py: rollback)
            meta = state.meta
            ctx.incarnation = meta.get("incarnation", 0) + 1
            next_seq = meta.get("next_seq", 0)  # the end of the reserved block
            durable_seq = meta.get("durable_seq", next_seq)
            if state.amnesic:  # its request ids are not known: none is a ghost (the recovery releases what it must)
                durable_seq = next_seq
            ctx.clock = meta.get("lamport", 0)
            ctx.batch.set_meta("incarnation", ctx.incarnation)
            self._voter.restore(state.grants, state.tombstones, state.low_water, meta.get("next_grant", 0))
            self._forcer.restore(state.forces, now)
            self._incarnations.forced.update(state.forced)
            # a pending record is kept, maybe held, until the start check or the recovery resolves it (recovery.py):
            # a store that recovers (or whose recovery was under way) may have been rolled back from after its grant
            check = state.amnesic or meta.get("incarnation", 0) > 0
            for rid in self._requester.restore(state.own, next_seq, durable_seq, now, check):
                self._prober.arm(rid, now)
            self._resync.start(state, now)  # lost state: recover it from the peers; else check the store with them

        return self._event(now, run)

    def request(self, areas: Iterable[str], now: float) -> tuple[str, list[Output]]:
        """Ask for ``areas``; returns the request id. A `Granted` or `Refused` output follows, now or later."""
        self._require_started()
        wanted = frozenset(areas)
        rid = self._requester.next_request_id()

        def run() -> None:
            own = self._requester.request(wanted, now)
            if own is not None:
                self._prober.arm(own.rid, now)

        return rid, self._event(now, run)

    def release(self, areas: Iterable[str], now: float) -> list[Output]:
        """Give up ``areas`` (the courier is out of them); areas not held are ignored."""
        self._require_started()
        gone = frozenset(areas)
        return self._event(now, lambda: self._requester.release(gone, now))

    def withdraw(self, request_id: str, now: float) -> list[Output]:
        """Abandon a pending request (e.g. to resolve a deadlock): `Refused(..., "withdrawn")`. Held and recovering
        ones: no-op."""
        self._require_started()
        return self._event(now, lambda: self._requester.withdraw(request_id, now))

    def abandon_recovering(self, request_id: str, now: float) -> list[Output]:
        """The courier is physically outside recovering request ``request_id``'s areas (the agents layer knows its
        pose): give the request up — safe like any release — with `Refused`. Other requests: no-op. This is what
        resolves two conflicting maybe-held requests after lost state, which the votes alone cannot tell apart."""
        self._require_started()
        return self._event(now, lambda: self._requester.abandon(request_id, now))

    def receive(self, data: bytes, sender: str, now: float) -> list[Output]:
        """Handle bytes from peer ``sender``; malformed or forged-looking input is counted, logged and dropped."""
        self._require_started()
        counters = self._ctx.counters
        counters["received"] += 1
        if sender not in self.peers:
            counters["unknown_sender"] += 1
            self._drops.drop("unknown_sender", sender, "not a roster peer", now)
            return []
        try:
            message = decode(data, sender=sender)
        except VersionMismatch as error:
            counters["malformed"] += 1
            counters["wrong_version"] += 1
            self._drops.once("wrong_version", sender, f"refused the messages of peer {sender!r}: {error}")
            return []
        except MalformedMessage as error:
            counters["malformed"] += 1
            self._drops.drop("malformed", sender, str(error), now)
            return []
        bad = self._guard.check(message, self._ctx.clock, now)  # before anything is handled or persisted
        if bad is not None:
            counters["out_of_bounds"] += 1
            counters[f"out_of_bounds_{bad[0]}"] += 1
            self._drops.drop(f"out-of-bounds ({bad[0]})", sender, f"{message.TAG}: {bad[1]}", now)
            return []
        self._guard.accept(message, self._ctx.clock, now)
        counters[f"received_{message.TAG}"] += 1
        return self._event(now, lambda: self._dispatch(message, now))

    def tick(self, now: float) -> list[Output]:
        """Do the work due by ``now``: retransmissions, inquiries, deadlock probes."""
        self._require_started()
        return self._event(now, lambda: self._tick(now))

    def flush(self, now: float) -> list[Output]:
        """Commit durable changes whose commit was deferred (a new request's record); never needed for safety."""
        self._require_started()

        def run() -> None:
            ctx = self._ctx
            ctx.must_commit = bool(self._deferred)
            if ctx.must_commit:
                ctx.batch.set_meta("durable_seq", self._requester.next_seq)

        return self._event(now, run)

    def next_deadline(self) -> float | None:
        """When `tick` next has work (``None``: nothing scheduled)."""
        removed = self._incarnations.removed()
        candidates = (
            self._requester.next_deadline(removed),
            self._prober.next_deadline(self._requester.holding()),
            self._forcer.next_deadline(removed),
            self._voter.next_deadline(),
            self._resync.next_deadline(),
            self._publisher.next_deadline(),
            self._board.next_deadline(),
        )
        times = [t for t in candidates if t is not None]
        return min(times) if times else None

    def peer_liveliness(self, peer: str, alive: bool, now: float) -> list[Output]:
        """Membership news (telemetry and faster retransmission only; never used for safety)."""
        self._require_started()
        if peer not in self.peers:
            return []
        was = self.alive.get(peer)
        self.alive[peer] = alive
        if alive and was is False:
            self._requester.peer_back(peer, now)
            self._forcer.peer_back(peer, now)
            self._resync.peer_back(peer, now)
        return self.tick(now)

    def force_release(self, courier: str, now: float, auth: str = "") -> list[Output]:
        """Operator: drop every grant and request of ``courier`` everywhere (only after removing it physically);
        ``auth``: the operator's authorization (`ProtocolError` if this node has a force authority it fails)."""
        self._require_started()
        if courier not in self.roster:
            raise ProtocolError(f"force-release: courier {courier!r} is not in the roster {list(self.roster)}")
        self._forcer.check(courier, auth)
        return self._event(now, lambda: self._forcer.force_release(courier, now, auth))

    # ----------------------------------------------------------------------------------------- event plumbing
    def _require_started(self) -> None:
        if self._broken:
            raise ProtocolError(f"node {self.node_id!r} stopped after a store failure: {self._broken}")
        if not self._started:
            raise ProtocolError(f"node {self.node_id!r}: call start() first")

    def _event(self, now: float, body: Callable[[], None]) -> list[Output]:
        """Run ``body`` and the local deliveries it caused as one event; commit (or defer) its durable changes;
        return its outputs. The single commit point of the node (Rule 1)."""
        ctx = self._ctx
        ctx.begin()
        self._held = None
        body()
        while ctx.local:
            self._dispatch(ctx.local.popleft(), now)
        self._publisher.publish(now)  # occupancy views: planning only, never waits for the commit (Rule 2)
        batch = ctx.batch
        if batch and not ctx.must_commit and self._deferrable(ctx.out):
            self._deferred.ops.extend(batch.ops)  # kept in event order; committed before any later batch
        elif batch:
            if self._deferred:
                batch = Batch(self._deferred.ops + batch.ops)
                self._deferred = Batch()
            batch.set_meta("lamport", ctx.clock)
            self._requester.stamp(batch)  # durable_seq, and the reserved ids extended ahead of need
            floor = self._resync.durable_floor()
            if floor is not None:  # until the start check ends, the ids without a record stay ghosts (recovery.py)
                batch.set_meta("durable_seq", floor)
            try:
                self.store.apply(batch)
            except Exception as error:  # memory is ahead of disk now: never answer from it again
                self._broken = str(error) or type(error).__name__
                ctx.out = []
                raise
            for op, args in batch.ops:
                if op == "put_own":
                    self._requester.mark_durable(args[0])

        out, ctx.out = ctx.out, []
        self._held = None
        return out

    def _deferrable(self, outputs: list[Output]) -> bool:
        """Whether no output of this event depends on its durable changes, so that their commit can wait for the
        next event that commits: true when the event only sends requests, queue reports, inquiries and probes
        (a new request and this node's vote for its own request, typically), or reports a grant of a request whose
        record is already on disk. That record says "pending" until the deferred "held" reaches the disk; a restart
        in between recovers it from the voters, who keep their votes (`start`), so the courier never loses an area
        it may physically occupy."""
        for item in outputs:
            if isinstance(item, Granted):
                if not self._requester.grant_deferrable(item.request_id):
                    return False
            elif not isinstance(item, Send) or not item.data.startswith(_DEFERRABLE_PREFIXES):
                return False
        return True

    def _dispatch(self, message: Message, now: float) -> None:
        """Hand a decoded message to its role's handler (Rule 3), after advancing the Lamport clock. A message the
        role checks ignore leaves the clock alone (and so the next commit)."""
        ctx = self._ctx
        kind = type(message)
        if kind in _TO_VOTERS and not self.is_voter:
            ctx.ignore("not_a_voter")  # a misconfigured peer: a non-voter never votes
            return
        if kind in _FROM_VOTERS and message.sender not in self.voters:
            ctx.ignore("not_a_voter")  # only committee votes count (safety: majorities of one committee)
            return
        if kind is OccupancyView and self.is_voter:
            ctx.ignore("view_at_voter")  # a voter plans with its own view
            return
        if kind is Grant and self._resync.stale_vote(message):  # type: ignore[arg-type]
            ctx.ignore("old_boot")  # a vote of the voter's life before its last start: maybe rolled back since
            return
        ctx.clock = max(ctx.clock, message.lc) + 1
        self._handlers[kind](message, now)

    def _tick(self, now: float) -> None:
        """The timers, in the order that makes the trajectory: per request (its retransmissions, then its probe
        round), then force-release repetitions, then the voter's inquiries."""
        removed = self._incarnations.removed()
        holding = self._requester.holding()
        requester = self._requester
        for own in list(requester.own.values()):
            if own.state is RequestState.PENDING:
                requester.retransmit_request(own, now, removed)
                self._prober.tick(own, now, holding)
            elif own.release_out:
                requester.retransmit_release(own, now, removed)
        self._forcer.tick(now, removed)
        self._voter.tick(now)
        self._resync.tick(now)
        self._board.tick(now)

    def _on_view(self, msg: OccupancyView, now: float) -> None:
        """A committee voter's occupancy view: kept by a node outside the committee (`_dispatch` ignores one at a
        voter, which plans with its own)."""
        self._board.on_view(msg, now)
