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
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from minifab.protocol.conflicts import ConflictIndex, ConflictRelation
from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import (
    MAX_AREAS,
    MAX_PATH,
    VERSION,
    Blocker,
    ForceAck,
    ForceRelease,
    Grant,
    Held,
    Inquire,
    MalformedMessage,
    Message,
    Probe,
    Queued,
    Release,
    ReleaseAck,
    Relinquish,
    Request,
    decode,
    encode,
    request_id,
    request_owner,
)
from minifab.protocol.store import Batch, Store

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------------------------------------- outputs
@dataclass(frozen=True)
class Send:
    """Hand ``data`` to the transport for peer ``to`` (``None``: broadcast to every roster peer but this node)."""

    to: str | None
    data: bytes


@dataclass(frozen=True)
class Granted:
    """The courier now holds ``areas`` (a strict majority of voters granted request ``request_id``)."""

    request_id: str
    areas: frozenset[str]


@dataclass(frozen=True)
class Refused:
    """Request ``request_id`` will never be granted: ``reason`` says why (invalid, withdrawn, restarted, forced)."""

    request_id: str
    areas: frozenset[str]
    reason: str


@dataclass(frozen=True)
class Released:
    """The courier no longer holds ``areas``."""

    areas: frozenset[str]


@dataclass(frozen=True)
class Deadlock:
    """A cycle of couriers each waiting for the next; ``yielder`` (youngest request ``request_id``) should yield."""

    cycle: tuple[str, ...]
    yielder: str
    request_id: str


Output = Send | Granted | Refused | Released | Deadlock


@dataclass(frozen=True)
class NodeConfig:
    """Timing (seconds), limits and the voter committee of a node.

    ``voters``: the committee, a fixed subset of the roster that votes (``None``: every roster node). Every node of a
    cluster must be given the same committee, like the same roster. ``retransmit_after`` is the floor of the adaptive
    retransmission timeout (RFC 6298 style: smoothed round trip + 4 × its deviation, Karn's rule, capped at
    ``max_backoff``); ``adaptive_retransmit=False`` keeps it fixed.

    ``lazy_held``: a request's record is written right after it is sent (`flush_after_request`, overlapping the
    round trip), and its grant is reported without waiting for the disk: one fsync less before `Granted`. A restart
    then recovers such requests from the voters (`start`). Off by default: a recovery can stall (never break safety)
    while a voter is removed for good, since its votes are then unknown (docs/protocol.md, "Lazy held").
    """

    retransmit_after: float = 0.05  # first retransmission of an unanswered message (floor of the adaptive timeout)
    max_backoff: float = 1.0  # retransmission interval doubles up to this
    requery_after: float = 0.25  # re-ask a voter that queued us (its later grant may have been lost)
    deadlock_after: float = 0.5  # a request waiting this long while its courier holds areas starts deadlock probes
    max_probe_interval: float = 2.0  # probe rounds of one request back off (doubling) up to this period
    max_areas: int = MAX_AREAS  # areas in one request
    voters: tuple[str, ...] | None = None  # the voter committee (None: the whole roster)
    adaptive_retransmit: bool = True
    seq_block: int = 4  # request ids reserved ahead on disk (extended with ordinary commits)
    lazy_held: bool = False
    thrifty: bool = False  # a new request goes to a quorum of the committee first; the others get it on retransmission


# ------------------------------------------------------------------------------------------------------ inner state
@dataclass
class _Own:
    """One of this node's requests: pending → held → done (all areas released or withdrawn, acks outstanding)."""

    rid: str
    seq: int
    ts: int
    areas: frozenset[str]
    state: str  # "pending" | "held" | "done"
    keep: frozenset[str]
    created: float
    votes: dict[str, int] = field(default_factory=dict)  # voter -> counted grant number
    relinquished: dict[str, int] = field(default_factory=dict)  # voter -> highest grant number given back
    sent_at: dict[str, float] = field(default_factory=dict)  # peer -> first transmission (RTT sample, Karn's rule)
    queued: dict[str, tuple[Blocker, ...]] = field(default_factory=dict)  # voter -> blockers it reported
    due: dict[str, float] = field(default_factory=dict)  # peer -> next (re)transmission
    backoff: dict[str, float] = field(default_factory=dict)
    release_out: bool = False  # a Release(keep) is not yet acknowledged by every peer
    acked: set[str] = field(default_factory=set)
    probe_at: float = 0.0
    probe_interval: float = 0.0
    deadlock_at: float = float("-inf")
    durable: bool = True  # its record is on disk (a new request's record is written lazily: False until then)
    lazy: bool = False  # created with ``lazy_held``: its "held" may not reach the disk before `Granted`
    recovering: bool = False  # pending at a restart: maybe held before the crash, resolved by the voters' answers
    denied: set[str] = field(default_factory=set)  # recovering: voters that answered the new incarnation "queued"

    def record(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "ts": self.ts,
            "areas": sorted(self.areas),
            "state": self.state,
            "keep": sorted(self.keep),
            **({"lazy": True} if self.lazy else {}),
        }

    def blocking_couriers(self, me: str) -> set[str]:
        return {b.courier for b in self.blocking(me)}

    def blocking(self, me: str) -> set[Blocker]:
        """Other couriers' requests this one waits for, as the voters that have not granted it reported them."""
        return {b for v, bs in self.queued.items() if v not in self.votes for b in bs if b.courier != me}


@dataclass
class _Ballot:
    """A request as one voter sees it: waiting (``grant is None``) or granted with vote number ``grant``."""

    rid: str
    requester: str
    inc: int
    seq: int
    ts: int
    areas: frozenset[str]
    grant: int | None = None
    held: bool = False  # the requester told us it holds (so inquiring is pointless)
    inquire_at: float | None = None
    inquire_backoff: float = 0.0

    @property
    def priority(self) -> tuple[int, str]:
        return (self.ts, self.requester)

    def record(self) -> dict[str, Any]:
        return {
            "requester": self.requester,
            "inc": self.inc,
            "seq": self.seq,
            "ts": self.ts,
            "areas": sorted(self.areas),
            "grant": self.grant,
        }


@dataclass
class _RttEstimator:
    """Round-trip estimate of a node's exchanges (RFC 6298): smoothed RTT and mean deviation."""

    srtt: float | None = None
    rttvar: float = 0.0
    samples: int = 0

    def sample(self, rtt: float) -> None:
        rtt = max(0.0, rtt)
        self.samples += 1
        if self.srtt is None:
            self.srtt, self.rttvar = rtt, rtt / 2
        else:
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - rtt)
            self.srtt = 0.875 * self.srtt + 0.125 * rtt

    def timeout(self, floor: float, ceiling: float) -> float:
        if self.srtt is None:
            return floor
        return min(ceiling, max(floor, self.srtt + 4 * self.rttvar))


@dataclass
class _Force:
    courier: str
    acked: set[str] = field(default_factory=set)
    due: dict[str, float] = field(default_factory=dict)
    backoff: dict[str, float] = field(default_factory=dict)


def _seq_of(rid: str) -> int:
    return int(rid.rpartition("#")[2])


# ------------------------------------------------------------------------------------------------------------- node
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
        config: NodeConfig = NodeConfig(),
        *,
        voters: Iterable[str] | None = None,
    ) -> None:
        roster_list = list(roster)
        if len(set(roster_list)) != len(roster_list):
            raise ProtocolError(f"roster {roster_list!r}: a node id appears twice")
        if node_id not in roster_list:
            raise ProtocolError(f"node {node_id!r} is not in the roster {roster_list!r}")
        for peer in roster_list:
            if not isinstance(peer, str) or not peer or "#" in peer or len(peer) > 64 or not peer.isprintable():
                raise ProtocolError(f"roster id {peer!r}: a node id is 1..64 printable characters without '#'")
        committee = voters if voters is not None else config.voters
        committee_list = list(roster_list if committee is None else committee)
        if isinstance(committee, str):
            raise ProtocolError(f"voters {committee!r}: expected a list of node ids, not one string")
        if not committee_list or len(set(committee_list)) != len(committee_list):
            raise ProtocolError(f"voters {committee_list!r}: the committee needs at least one node, none twice")
        strangers = sorted(set(committee_list) - set(roster_list))
        if strangers:
            raise ProtocolError(f"voters {committee_list!r}: {strangers} are not in the roster {roster_list!r}")
        self.node_id = node_id
        self.roster: tuple[str, ...] = tuple(sorted(roster_list))
        self.peers: tuple[str, ...] = tuple(p for p in self.roster if p != node_id)
        self.voters: tuple[str, ...] = tuple(sorted(committee_list))
        self.voter_peers: tuple[str, ...] = tuple(v for v in self.voters if v != node_id)
        self.is_voter = node_id in self.voters
        self._whole_roster_votes = self.voters == self.roster
        self.quorum = len(self.voters) // 2 + 1
        self.conflicts = conflicts
        self.store = store
        self.config = config
        self.counters: Counter[str] = Counter()
        self.alive: dict[str, bool] = {}
        self._started = False
        self._broken = ""
        self._held: frozenset[str] | None = frozenset()
        # durable counters
        self._incarnation = 0
        self._next_seq = 0
        self._next_grant = 0
        self._clock = 0
        # requester side
        self._own: dict[str, _Own] = {}
        self._forces: dict[str, _Force] = {}
        self._force_count = 0
        self._probes_forwarded: dict[tuple[str, str, str], float] = {}
        self._rtt = _RttEstimator()
        self._seq_reserved = 0  # sequence numbers below this are reserved on disk (unique forever)
        self._deferred = Batch()  # durable changes no output depends on yet: committed with the next batch
        self._must_commit = False
        self.ghost_requests: frozenset[str] = frozenset()  # ids released at start: sent (maybe) but never persisted
        # voter side
        # rid -> ballot, indexed by area: scheduling looks only at ballots that can conflict (same order as a scan)
        self._grants: ConflictIndex = ConflictIndex(conflicts, self._voter_tables_changed)
        self._waiting: ConflictIndex = ConflictIndex(conflicts, self._voter_tables_changed)
        # waiting rid -> (an older conflicting waiting request exists, rids of the conflicting grants), kept by
        # `_schedule` for the waiting requests not in `_dirty` (those near a change of either table since)
        self._status: dict[str, tuple[bool, tuple[str, ...]]] = {}
        self._dirty: set[str] = set()
        self._view: tuple[tuple[tuple[str, frozenset[str]], ...], tuple[tuple[str, frozenset[str]], ...]] | None = None
        self._tombs: dict[str, set[int]] = {}
        self._low_water: dict[str, int] = {}
        self._forced: dict[str, int] = {}
        self._max_inc: dict[str, int] = {}
        # per-event scratch
        self._out: list[Output] = []
        self._batch = Batch()
        self._local: deque[Message] = deque()
        self._now = 0.0

    # ------------------------------------------------------------------------------------------------ public API
    @property
    def held(self) -> frozenset[str]:
        """Areas this courier holds now (granted, not yet released)."""
        if self._held is None:
            self._held = frozenset().union(*(o.keep for o in self._own.values() if o.state == "held"))
        return self._held

    @property
    def incarnation(self) -> int:
        return self._incarnation

    @property
    def flush_after_request(self) -> bool:
        """Whether the runner should `flush` right after sending a request (``NodeConfig.lazy_held``)."""
        return self.config.lazy_held

    @property
    def recovering(self) -> dict[str, frozenset[str]]:
        """Requests pending at the last restart and not yet resolved (each ends in `Granted` or `Refused`): until
        then the courier may physically occupy their areas, so the agents layer waits before it moves."""
        return {rid: own.areas for rid, own in self._own.items() if own.recovering}

    def pending_requests(self) -> dict[str, frozenset[str]]:
        """This courier's requests still waiting for a majority (recovering ones excluded): request id → areas."""
        return {o.rid: o.areas for o in self._own.values() if o.state == "pending" and not o.recovering}

    def voter_grants(self) -> dict[str, tuple[str, frozenset[str]]]:
        """The grants this voter holds: request id → (courier, areas)."""
        return {rid: (b.requester, b.areas) for rid, b in self._grants.items()}

    def start(self, now: float) -> list[Output]:
        """(Re)start: load persisted state, recover requests that were pending, resume unfinished releases.

        A request on disk as "pending" may have been held before the crash (its "held" is written lazily, see
        `_deferrable`): it is asked of the voters again, in the new incarnation, and becomes held (`Granted`) when the
        answers show it may be held, or is withdrawn (`Refused`) once they show it cannot have been (`recovering`)."""
        if self._started:
            raise ProtocolError(f"node {self.node_id!r} is already started")
        state = self.store.load()
        self._started = True

        def run() -> None:
            self._must_commit = True  # the new incarnation is on disk before anything else happens
            meta = state.meta
            self._incarnation = meta.get("incarnation", 0) + 1
            self._next_seq = meta.get("next_seq", 0)  # the end of the reserved block: skip what was left of it
            durable_seq = meta.get("durable_seq", self._next_seq)
            self._next_grant = meta.get("next_grant", 0)
            self._clock = meta.get("lamport", 0)
            self._batch.set_meta("incarnation", self._incarnation)
            for rid, rec in state.grants.items():
                self._grants[rid] = _Ballot(
                    rid, rec["requester"], rec["inc"], rec["seq"], rec["ts"], frozenset(rec["areas"]), rec["grant"]
                )
                self._next_grant = max(self._next_grant, rec["grant"] + 1)
                self._max_inc[rec["requester"]] = max(self._max_inc.get(rec["requester"], 0), rec["inc"])
            for ballot in sorted(self._grants.values(), key=lambda b: b.priority):
                # Reconcile: the requester counts it if still pending, frees it if long finished.
                self._send(ballot.requester, self._grant_message(ballot))
            for op, courier in state.forces.items():
                force = _Force(courier)
                for peer in self.peers:
                    force.due[peer] = now
                    force.backoff[peer] = self.config.retransmit_after
                self._forces[op] = force
            self._tombs = {r: set(s) for r, s in state.tombstones.items()}
            self._low_water = dict(state.low_water)
            self._forced = dict(state.forced)
            for rid, rec in sorted(state.own.items(), key=lambda kv: kv[1]["seq"]):
                own = _Own(
                    rid, rec["seq"], rec["ts"], frozenset(rec["areas"]), rec["state"], frozenset(rec["keep"]), now,
                    lazy=bool(rec.get("lazy", False)),
                )
                self._next_seq = max(self._next_seq, own.seq + 1)
                self._clock = max(self._clock, own.ts)
                self._own[rid] = own
                if own.state == "pending" and not own.lazy:  # never granted: its Granted needed "held" on disk
                    self._out.append(Refused(rid, own.areas, "restarted before the grant; request again"))
                    self.counters["refused"] += 1
                    self._begin_release(own, frozenset(), now)
                elif own.state == "pending":
                    own.recovering = True
                    self.counters["recovering"] += 1
                    self._ask_voters(own, now, sample=False)
                elif own.state == "done" or own.keep != own.areas:
                    self._begin_release(own, own.keep, now)
            # Requests possibly sent but not yet on disk when the node stopped (their record is written lazily):
            # release them everywhere, so that no vote for them lingers. Their ids are never reused (reserved block).
            # With no older record, one release of the last id does it: its low-water mark covers all lower ids.
            ghosts = [request_id(self.node_id, seq) for seq in range(durable_seq, self._next_seq)]
            self.ghost_requests = frozenset(ghosts)
            for rid in ghosts if self._own else ghosts[-1:]:
                ghost = _Own(rid, _seq_of(rid), self._clock, frozenset(), "done", frozenset(), now)
                self._own[rid] = ghost
                self.counters["ghost_releases"] += 1
                self._begin_release(ghost, frozenset(), now)
            self._seq_reserved = self._next_seq + max(1, self.config.seq_block)
            self._batch.set_meta("next_seq", self._seq_reserved)

        return self._event(now, run)

    def request(self, areas: Iterable[str], now: float) -> tuple[str, list[Output]]:
        """Ask for ``areas``; returns the request id. A `Granted` or `Refused` output follows, now or later."""
        self._require_started()
        wanted = frozenset(areas)
        seq = self._next_seq
        rid = request_id(self.node_id, seq)

        def run() -> None:
            self._next_seq += 1
            if self._next_seq > self._seq_reserved:  # reserve a block of ids: unique forever, one commit per block
                self._seq_reserved = seq + max(1, self.config.seq_block)
                self._batch.set_meta("next_seq", self._seq_reserved)
                self._must_commit = True
            reason = self._invalid_request(wanted)
            if reason:
                self.counters["refused"] += 1
                self._out.append(Refused(rid, wanted, reason))
                return
            self._clock += 1
            own = _Own(rid, seq, self._clock, wanted, "pending", wanted, now, durable=False,
                       lazy=self.config.lazy_held)
            self._own[rid] = own
            # No message depends on this record: the event's batch is deferred to the next commit (at the latest the
            # one that makes the request held, before `Granted`); a crash before that is covered by the ghost release.
            self._batch.put_own(rid, own.record())
            self.counters["requests"] += 1
            self._ask_voters(own, now, self._thrifty_targets(seq))

        return rid, self._event(now, run)

    def release(self, areas: Iterable[str], now: float) -> list[Output]:
        """Give up ``areas`` (the courier is out of them); areas not held are ignored."""
        self._require_started()
        gone = frozenset(areas)

        def run() -> None:
            before = frozenset().union(*(o.keep for o in self._own.values() if o.state == "held"))
            for own in list(self._own.values()):
                if own.state == "held" and not own.keep.isdisjoint(gone):
                    self._begin_release(own, own.keep - gone, now)
            self._held = None
            released = before - self.held
            if released:
                self._out.append(Released(released))

        return self._event(now, run)

    def withdraw(self, request_id: str, now: float) -> list[Output]:
        """Abandon a pending request (e.g. to resolve a deadlock): `Refused(..., "withdrawn")`. Held and recovering
        ones: no-op."""
        self._require_started()

        def run() -> None:
            own = self._own.get(request_id)
            if own is None or own.state != "pending" or own.recovering:  # recovering: maybe held, never withdrawn
                return
            self.counters["withdrawn"] += 1
            self.counters["refused"] += 1
            self._out.append(Refused(request_id, own.areas, "withdrawn"))
            self._begin_release(own, frozenset(), now)

        return self._event(now, run)

    def receive(self, data: bytes, sender: str, now: float) -> list[Output]:
        """Handle bytes from peer ``sender``; malformed or forged-looking input is counted, logged and dropped."""
        self._require_started()
        self.counters["received"] += 1
        if sender not in self.peers:
            self.counters["unknown_sender"] += 1
            log.warning("%s: dropped a message from %r, not a roster peer", self.node_id, sender)
            return []
        try:
            message = decode(data, sender=sender)
        except MalformedMessage as error:
            self.counters["malformed"] += 1
            log.warning("%s: dropped a malformed message from %r: %s", self.node_id, sender, error)
            return []
        self.counters[f"received_{message.TAG}"] += 1
        return self._event(now, lambda: self._dispatch(message, now))

    def tick(self, now: float) -> list[Output]:
        """Do the work due by ``now``: retransmissions, inquiries, deadlock probes."""
        self._require_started()
        return self._event(now, lambda: self._tick(now))

    def flush(self, now: float) -> list[Output]:
        """Commit durable changes whose commit was deferred (a new request's record); never needed for safety."""
        self._require_started()

        def run() -> None:
            self._must_commit = bool(self._deferred)
            if self._must_commit:
                self._batch.set_meta("durable_seq", self._next_seq)

        return self._event(now, run)

    def next_deadline(self) -> float | None:
        """When `tick` next has work (``None``: nothing scheduled)."""
        times: list[float] = []
        removed = self._removed()
        holding = self._holding()
        for own in self._own.values():
            if own.state == "pending":
                times.extend(t for p, t in own.due.items() if p not in own.votes)
                if holding and own.blocking_couriers(self.node_id):
                    times.append(own.probe_at)
            elif own.release_out:
                times.extend(t for p, t in own.due.items() if p not in own.acked and p not in removed)
        for force in self._forces.values():
            times.extend(
                t for p, t in force.due.items() if p not in force.acked and (p not in removed or p == force.courier)
            )
        times.extend(b.inquire_at for b in self._grants.values() if b.inquire_at is not None)
        return min(times) if times else None

    def peer_liveliness(self, peer: str, alive: bool, now: float) -> list[Output]:
        """Membership news (telemetry and faster retransmission only; never used for safety)."""
        self._require_started()
        if peer not in self.peers:
            return []
        was = self.alive.get(peer)
        self.alive[peer] = alive
        if alive and was is False:
            for own in self._own.values():
                if peer in own.due:
                    own.due[peer] = now
                    own.backoff[peer] = self._rto()
            for force in self._forces.values():
                if peer in force.due:
                    force.due[peer] = now
        return self.tick(now)

    def force_release(self, courier: str, now: float) -> list[Output]:
        """Operator: drop every grant and request of ``courier`` everywhere (only after removing it physically)."""
        self._require_started()
        if courier not in self.roster:
            raise ProtocolError(f"force-release: courier {courier!r} is not in the roster {list(self.roster)}")

        def run() -> None:
            self._force_count += 1
            op = f"{self.node_id}.{self._incarnation}.{self._force_count}"
            log.warning("%s: operator force-release of courier %r (op %s)", self.node_id, courier, op)
            force = _Force(courier)
            for peer in self.peers:
                force.due[peer] = now + self._rto()
                force.backoff[peer] = self._rto()
            self._forces[op] = force
            self._batch.put_force(op, courier)
            self.counters["force_releases"] += 1
            self._broadcast(ForceRelease(self.node_id, self._clock, courier, op))

        return self._event(now, run)

    def snapshot(self) -> dict[str, Any]:
        """A JSON-able view: what this courier holds and waits for, and what this voter granted."""
        return {
            "node": self.node_id,
            "incarnation": self._incarnation,
            "voters": list(self.voters),
            "quorum": self.quorum,
            "retransmit_timeout_s": self._rto(),
            "held": sorted(self.held),
            "holdings": [
                {"request_id": o.rid, "areas": sorted(o.keep)} for o in self._own.values() if o.state == "held"
            ],
            "waiting": [
                {
                    "request_id": o.rid,
                    "areas": sorted(o.areas),
                    "ts": o.ts,
                    "since": o.created,
                    "votes": sorted(o.votes),
                    "blocked_by": sorted(o.blocking_couriers(self.node_id)),
                }
                for o in self._own.values()
                if o.state == "pending"
            ],
            "releasing": sorted(o.rid for o in self._own.values() if o.release_out),
            "voter_grants": [
                {"request_id": b.rid, "courier": b.requester, "areas": sorted(b.areas), "grant": b.grant}
                for b in sorted(self._grants.values(), key=lambda b: b.priority)
            ],
            "voter_queue": [
                {"request_id": b.rid, "courier": b.requester, "areas": sorted(b.areas)}
                for b in sorted(self._waiting.values(), key=lambda b: b.priority)
            ],
            "peers_alive": dict(sorted(self.alive.items())),
            "counters": dict(sorted(self.counters.items())),
        }

    # ------------------------------------------------------------------------------------------- event plumbing
    def _require_started(self) -> None:
        if self._broken:
            raise ProtocolError(f"node {self.node_id!r} stopped after a store failure: {self._broken}")
        if not self._started:
            raise ProtocolError(f"node {self.node_id!r}: call start() first")

    def _event(self, now: float, body: Any) -> list[Output]:
        self._now = now
        self._out = []
        self._batch = Batch()
        self._must_commit = False
        self._held = None
        body()
        while self._local:
            self._dispatch(self._local.popleft(), now)
        if self._batch and not self._must_commit and self._deferrable(self._out):
            self._deferred.ops.extend(self._batch.ops)  # kept in event order; committed before any later batch
        elif self._batch:
            batch = self._batch
            if self._deferred:
                batch = Batch(self._deferred.ops + batch.ops)
                self._deferred = Batch()
            batch.set_meta("lamport", self._clock)
            batch.set_meta("durable_seq", self._next_seq)  # every issued request's record is in this batch or on disk
            block = max(1, self.config.seq_block)
            if self._seq_reserved - self._next_seq < (block + 1) // 2:  # extend the reservation ahead of need
                self._seq_reserved = self._next_seq + block
                batch.set_meta("next_seq", self._seq_reserved)
            try:
                self.store.apply(batch)
            except Exception as error:  # memory is ahead of disk now: never answer from it again
                self._broken = str(error) or type(error).__name__
                self._out = []
                raise
            for op, args in batch.ops:
                if op == "put_own" and (own := self._own.get(args[0])) is not None:
                    own.durable = True

        out, self._out = self._out, []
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
                own = self._own.get(item.request_id)
                if own is None or not own.lazy or not own.durable:
                    return False
            elif not isinstance(item, Send) or not item.data.startswith(_DEFERRABLE_PREFIXES):
                return False
        return True

    def _send(self, to: str, message: Message) -> None:
        if to == self.node_id:
            self._local.append(message)
            return
        self._out.append(Send(to, encode(message)))
        self.counters["sent"] += 1
        self.counters[f"sent_{message.TAG}"] += 1

    def _broadcast(self, message: Message) -> None:
        self._local.append(message)
        if self.peers:
            self._out.append(Send(None, encode(message)))
            self.counters["sent"] += len(self.peers)
            self.counters[f"sent_{message.TAG}"] += len(self.peers)

    def _to_voters(self, message: Message) -> None:
        """Send to every voter of the committee (this node's own vote is handled locally, in the same event)."""
        if self._whole_roster_votes:
            self._broadcast(message)
            return
        if self.is_voter:
            self._local.append(message)
        for voter in self.voter_peers:
            self._send(voter, message)

    def _ask_voters(self, own: _Own, now: float, targets: list[str] | None = None, sample: bool = True) -> None:
        """Send ``own``'s request to the voters (``targets``: only these other voters for now, see
        `_thrifty_targets`), arm its retransmission timers — for a voter not asked yet, its first transmission —
        and its deadlock probes; ``sample``: time the first answers (RTT)."""
        own.probe_at = now + self.config.deadlock_after
        own.probe_interval = self.config.deadlock_after
        message = self._request_message(own)
        if targets is None:
            self._to_voters(message)
        else:
            if self.is_voter:
                self._local.append(message)
            for voter in targets:
                self._send(voter, message)
        timeout = self._rto()
        for peer in self.voter_peers:
            own.backoff[peer] = timeout
            own.due[peer] = now + timeout
            if sample and (targets is None or peer in targets):
                own.sent_at[peer] = now

    def _thrifty_targets(self, seq: int) -> list[str] | None:
        """With ``NodeConfig.thrifty``: the other voters a new request goes to first — just enough for a quorum
        with this node's own vote, rotating with the request number so that the load spreads (``None``: all).
        Fewer messages, and fewer commits contending for one disk; a slow or lost voter costs one retransmission
        timeout, after which every voter that has not answered is asked."""
        need = self.quorum - (1 if self.is_voter else 0)
        peers = self.voter_peers
        if not self.config.thrifty or need >= len(peers):
            return None
        start = seq % len(peers)
        return [peers[(start + i) % len(peers)] for i in range(need)]

    def _rto(self) -> float:
        """The current retransmission timeout: adaptive (RTT-based) with ``retransmit_after`` as the floor."""
        cfg = self.config
        if not cfg.adaptive_retransmit:
            return cfg.retransmit_after
        return self._rtt.timeout(cfg.retransmit_after, cfg.max_backoff)

    def _rtt_sample(self, own: _Own, peer: str, now: float) -> None:
        sent = own.sent_at.pop(peer, None)
        if sent is not None:
            self._rtt.sample(now - sent)

    def _refresh_local_blockers(self, own: _Own) -> None:
        """This node's own vote is never re-asked by retransmission: read what its request waits for here now."""
        ballot = self._waiting.get(own.rid) if self.is_voter else None
        if ballot is not None and self.node_id not in own.votes:
            own.queued[self.node_id] = self._blockers(ballot)

    def _holding(self) -> bool:
        return any(o.state == "held" and o.keep for o in self._own.values())

    def _removed(self) -> set[str]:
        """Couriers force-released by an operator and not heard of since in a new incarnation."""
        return {c for c, inc in self._forced.items() if self._max_inc.get(c, 0) <= inc}

    def _required_acks(self) -> set[str]:
        """Who must acknowledge a release: every other voter still in service."""
        return set(self.voter_peers) - self._removed()

    def _force_required(self, force: _Force) -> set[str]:
        """Who must acknowledge a force-release: every peer still in service, and the removed courier itself (so
        that it learns, whenever it restarts, that its areas were taken away)."""
        return (set(self.peers) - self._removed()) | ({force.courier} & set(self.peers))

    def _note_incarnation(self, requester: str, inc: int) -> None:
        if inc > self._max_inc.get(requester, 0):
            self._max_inc[requester] = inc

    def _low_water_mark(self) -> int:
        return min((o.seq for o in self._own.values()), default=self._next_seq)

    def _request_message(self, own: _Own) -> Request:
        return Request(self.node_id, self._clock, self._incarnation, own.seq, own.ts, own.areas, self._low_water_mark())

    def _release_message(self, own: _Own) -> Release:
        return Release(self.node_id, self._clock, self._incarnation, own.rid, own.keep, self._low_water_mark())

    def _invalid_request(self, wanted: frozenset[str]) -> str:
        if not wanted:
            return "empty request: name at least one area"
        if len(wanted) > self.config.max_areas:
            return f"request names {len(wanted)} areas, more than the limit {self.config.max_areas}"
        for area in sorted(wanted):
            if not isinstance(area, str) or area not in self.conflicts:
                return f"unknown area {area!r}: not in the conflict relation"
        return ""

    def _dispatch(self, message: Message, now: float) -> None:
        self._clock = max(self._clock, message.lc) + 1
        kind = type(message)
        if kind in _TO_VOTERS and not self.is_voter:
            self._ignore("not_a_voter")  # a misconfigured peer: a non-voter never votes
            return
        if kind in _FROM_VOTERS and message.sender not in self.voters:
            self._ignore("not_a_voter")  # only committee votes count (safety: majorities of one committee)
            return
        handler = _HANDLERS[kind]
        handler(self, message, now)

    def _ignore(self, why: str) -> None:
        self.counters["ignored"] += 1
        self.counters[f"ignored_{why}"] += 1

    # ------------------------------------------------------------------------------------------- requester side
    def _begin_release(self, own: _Own, keep: frozenset[str], now: float) -> None:
        own.keep = keep
        own.state = own.state if keep else "done"
        own.release_out = True
        own.acked = set()
        own.votes.clear()
        own.queued.clear()
        self._batch.put_own(own.rid, own.record())
        timeout = self._rto()
        own.due.clear()
        own.sent_at.clear()
        for peer in self.voter_peers:
            own.backoff[peer] = timeout
            own.due[peer] = now + timeout
            own.sent_at[peer] = now
        self._to_voters(self._release_message(own))
        if not self.voter_peers:
            self._release_acked(own)

    def _release_acked(self, own: _Own) -> None:
        own.release_out = False
        own.due.clear()
        if own.state == "done":
            del self._own[own.rid]
            self._batch.delete_own(own.rid)

    def _own_request(self, rid: str) -> _Own | None:
        if request_owner(rid) != self.node_id:
            self._ignore("not_mine")
            return None
        return self._own.get(rid)

    def _on_grant(self, msg: Grant, now: float) -> None:
        own = self._own_request(msg.rid)
        voter = msg.sender
        if own is None and request_owner(msg.rid) == self.node_id and _seq_of(msg.rid) < self._next_seq:
            # A vote for a request finished long ago (a voter restored it, or a late duplicate): free it.
            self.counters["stale_grants"] += 1
            self._send(voter, Release(self.node_id, self._clock, self._incarnation, msg.rid, frozenset(), 0))
            return
        if own is not None and own.release_out and voter not in own.acked:
            self._send(voter, self._release_message(own))  # the voter missed our release: repeat it now
            return
        if own is None or own.state != "pending":
            return
        if own.recovering and msg.inc < self._incarnation:
            self.counters["ignored_old_answer"] += 1  # sent before the crash: maybe relinquished since
            return
        if msg.grant <= own.relinquished.get(voter, -1):
            self._send(voter, Relinquish(self.node_id, self._clock, self._incarnation, own.rid, msg.grant))
            return
        self._rtt_sample(own, voter, now)
        own.votes[voter] = max(msg.grant, own.votes.get(voter, -1))
        own.queued.pop(voter, None)
        own.denied.discard(voter)
        if len(own.votes) >= self.quorum:
            own.state = "held"
            own.due.clear()
            own.queued.clear()
            if own.recovering:
                own.recovering = False
                self.counters["recovered_held"] += 1
            self._batch.put_own(own.rid, own.record())
            self.counters["granted"] += 1
            self._out.append(Granted(own.rid, own.areas))

    def _on_queued(self, msg: Queued, now: float) -> None:
        own = self._own_request(msg.rid)
        voter = msg.sender
        if own is None or own.state != "pending" or voter in own.votes:
            return
        if own.recovering:
            if msg.inc < self._incarnation:
                self.counters["ignored_old_answer"] += 1
                return
            # Every vote of a request held before the crash is still given (votes last until released): once
            # more than K - quorum voters say "not granted", no quorum can have granted it, so it was never held.
            own.denied.add(voter)
            if len(own.denied) > len(self.voters) - self.quorum:
                own.recovering = False
                self.counters["recovered_refused"] += 1
                self.counters["refused"] += 1
                self._out.append(Refused(own.rid, own.areas, "restarted before the grant; request again"))
                self._begin_release(own, frozenset(), now)
                return
        self._rtt_sample(own, voter, now)
        own.queued[voter] = msg.blockers
        if voter != self.node_id:
            own.due[voter] = max(own.due.get(voter, now), now + self.config.requery_after)

    def _on_inquire(self, msg: Inquire, now: float) -> None:
        own = self._own_request(msg.rid)
        voter = msg.sender
        if own is None:
            return
        if own.state == "held" or own.recovering:  # a recovering request may be held: it never gives a vote back
            self._send(voter, Held(self.node_id, self._clock, own.rid, msg.grant))
        elif own.state == "pending" and msg.grant >= own.votes.get(voter, -1):
            # Yield: never count this vote (or any older one of this voter) again, then give it back.
            own.votes.pop(voter, None)
            own.relinquished[voter] = max(msg.grant, own.relinquished.get(voter, -1))
            self.counters["yielded"] += 1
            self._send(voter, Relinquish(self.node_id, self._clock, self._incarnation, own.rid, msg.grant))
            if voter != self.node_id:
                own.backoff[voter] = self._rto()
                own.due[voter] = now + self.config.requery_after

    def _on_release_ack(self, msg: ReleaseAck, now: float) -> None:
        own = self._own_request(msg.rid)
        if own is None or not own.release_out or msg.keep != own.keep:
            return
        self._rtt_sample(own, msg.sender, now)
        own.acked.add(msg.sender)
        if own.acked.issuperset(self._required_acks()):
            self._release_acked(own)

    def _on_probe(self, msg: Probe, now: float) -> None:
        target = self._own.get(msg.via)
        if target is None or target.state not in ("pending", "held"):
            return  # the edge is stale: that request is finished
        if msg.initiator == self.node_id:
            first = msg.path[0]
            own = self._own.get(first.rid)
            if own is None or own.state != "pending" or (first.rid != msg.via and target.state != "held"):
                return
            if now - own.deadlock_at < self.config.deadlock_after:
                return
            own.deadlock_at = now
            youngest = max(msg.path, key=lambda b: (b.ts, b.courier))
            cycle = tuple(b.courier for b in msg.path)
            self.counters["deadlocks"] += 1
            log.info("%s: deadlock %s, %s should yield %s", self.node_id, cycle, youngest.courier, youngest.rid)
            self._out.append(Deadlock(cycle, youngest.courier, youngest.rid))
            return
        on_path = {b.courier for b in msg.path}
        if self.node_id in on_path or len(msg.path) >= min(len(self.roster), MAX_PATH):
            return
        # A pending target waits itself; a held one is kept until this courier's pending requests are granted (a
        # courier that holds and waits for nothing ends the probe here).
        waiting = [target] if target.state == "pending" else [o for o in self._own.values() if o.state == "pending"]
        for own in waiting:
            self._refresh_local_blockers(own)
            # Edge chasing forwards each round of an initiator's probe once per waiting request of this node (rounds
            # are at least deadlock_after apart): at most one message per wait-for edge and round.
            key = (msg.initiator, msg.path[0].rid, own.rid)
            if now - self._probes_forwarded.get(key, float("-inf")) < self.config.deadlock_after / 2:
                continue
            self._probes_forwarded[key] = now
            path = (*msg.path, Blocker(self.node_id, own.rid, own.ts))
            self._send_probes(own, msg.initiator, path, on_path)
        if len(self._probes_forwarded) > 4 * len(self.roster) ** 2:
            horizon = now - self.config.deadlock_after
            self._probes_forwarded = {k: t for k, t in self._probes_forwarded.items() if t >= horizon}

    def _send_probes(self, own: _Own, initiator: str, path: tuple[Blocker, ...], on_path: set[str]) -> None:
        for blocker in sorted(own.blocking(self.node_id), key=lambda b: (b.courier, b.rid)):
            if blocker.courier == initiator or blocker.courier not in on_path:
                self.counters["probes"] += 1
                self._send(blocker.courier, Probe(self.node_id, self._clock, initiator, path, blocker.rid))

    def _on_force_ack(self, msg: ForceAck, now: float) -> None:
        force = self._forces.get(msg.op)
        if force is None:
            return
        force.acked.add(msg.sender)
        if force.acked.issuperset(self._force_required(force)):
            del self._forces[msg.op]
            self._batch.delete_force(msg.op)

    def _forced_self(self, now: float) -> None:
        """An operator removed this courier: give everything up (properly released, so no vote lingers); later
        requests use a new incarnation, which voters accept again."""
        self._incarnation += 1
        self._batch.set_meta("incarnation", self._incarnation)
        gone = frozenset().union(*(o.keep for o in self._own.values() if o.state == "held"))
        for own in list(self._own.values()):
            if own.state == "pending":
                self.counters["refused"] += 1
                self._out.append(Refused(own.rid, own.areas, "force-released by an operator"))
            if own.state != "done" or own.keep:
                self._begin_release(own, frozenset(), now)
        if gone:
            self._out.append(Released(gone))

    # ----------------------------------------------------------------------------------------------- voter side
    def _grant_message(self, ballot: _Ballot) -> Grant:
        """This voter's vote for ``ballot``, echoing the requester's newest incarnation it has heard of."""
        return Grant(self.node_id, self._clock, ballot.rid, ballot.grant or 0, self._max_inc.get(ballot.requester, 0))

    def _stale(self, requester: str, inc: int, seq: int) -> bool:
        if inc <= self._forced.get(requester, -1):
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

    def _tombstone(self, requester: str, seq: int) -> None:
        if seq in self._tombs.get(requester, ()) or seq < self._low_water.get(requester, 0):
            return
        self._tombs.setdefault(requester, set()).add(seq)
        self._batch.add_tombstone(requester, seq)

    def _voter_tables_changed(self, rid: str, areas: frozenset[str]) -> None:
        """A ballot with ``areas`` entered or left `_grants` or `_waiting` (or its areas changed): the status of
        every waiting request conflicting with them, and its own, must be computed again."""
        self._dirty.add(rid)
        self._dirty.update(self._waiting.conflicting_keys(areas))
        self._view = None

    def voter_view(self) -> tuple[tuple[tuple[str, frozenset[str]], ...], tuple[tuple[str, frozenset[str]], ...]]:
        """This voter's grants and queue as (courier, areas), oldest request first: the ``voter_grants`` and
        ``voter_queue`` of `snapshot` without building the rest of it (the agents layer reads it often). The same
        object is returned until a grant or a waiting request changes."""
        if self._view is None:
            self._view = (
                tuple((b.requester, b.areas) for b in sorted(self._grants.values(), key=lambda b: b.priority)),
                tuple((b.requester, b.areas) for b in sorted(self._waiting.values(), key=lambda b: b.priority)),
            )
        return self._view

    def _on_request(self, msg: Request, now: float) -> None:
        requester = msg.sender
        self._note_incarnation(requester, msg.inc)
        self._advance_low_water(requester, msg.lwm)
        if self._stale(requester, msg.inc, msg.seq) or not msg.areas:
            self._ignore("stale_request")
            return
        rid = msg.rid
        granted = self._grants.get(rid)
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
            ballot = _Ballot(rid, requester, msg.inc, msg.seq, msg.ts, msg.areas)
            self._waiting[rid] = ballot
            self._schedule(now)
            if rid in self._grants:
                return
        echo = self._max_inc.get(requester, 0)
        self._send(requester, Queued(self.node_id, self._clock, rid, self._blockers(ballot), echo))

    def _on_relinquish(self, msg: Relinquish, now: float) -> None:
        self._note_incarnation(msg.sender, msg.inc)
        ballot = self._grants.get(msg.rid)
        if ballot is None or ballot.grant != msg.grant:
            return
        if msg.inc < ballot.inc:  # from before the requester restarted: the recovery may have counted this vote
            self._ignore("old_relinquish")
            return
        del self._grants[msg.rid]
        self._batch.delete_grant(msg.rid)
        ballot.grant = None
        ballot.held = False
        ballot.inquire_at = None
        self._waiting[msg.rid] = ballot
        self.counters["relinquished"] += 1
        self._schedule(now)

    def _on_held(self, msg: Held, now: float) -> None:
        ballot = self._grants.get(msg.rid)
        if ballot is not None and ballot.grant == msg.grant:
            ballot.held = True
            ballot.inquire_at = None

    def _on_release(self, msg: Release, now: float) -> None:
        requester = msg.sender
        self._note_incarnation(requester, msg.inc)
        self._advance_low_water(requester, msg.lwm)
        seq = _seq_of(msg.rid)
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
        self._send(requester, ReleaseAck(self.node_id, self._clock, msg.rid, msg.keep))
        self._schedule(now)

    def _on_force(self, msg: ForceRelease, now: float) -> None:
        courier = msg.courier
        forced = self._max_inc.get(courier, 0)
        for table in (self._grants, self._waiting):
            for rid in [r for r, b in table.items() if b.requester == courier]:
                forced = max(forced, table[rid].inc)
                if table is self._grants:
                    self._batch.delete_grant(rid)
                del table[rid]
        if courier == self.node_id:
            forced = max(forced, self._incarnation)
            self._forced_self(now)
        if forced > self._forced.get(courier, -1):
            self._forced[courier] = forced
            self._batch.set_forced(courier, forced)
        if msg.sender != self.node_id:
            self._send(msg.sender, ForceAck(self.node_id, self._clock, courier, msg.op))
        required = self._required_acks()
        for own in list(self._own.values()):
            if own.release_out and own.acked.issuperset(required):
                self._release_acked(own)
        for op in [op for op, f in self._forces.items() if f.acked.issuperset(self._force_required(f))]:
            del self._forces[op]
            self._batch.delete_force(op)
        self._schedule(now)

    def _conflicting(self, ballot: _Ballot, others: Iterable[_Ballot] | ConflictIndex) -> list[_Ballot]:
        """The ballots of ``others`` (a `ConflictIndex` is searched through its area index, in its order) of other
        couriers whose areas conflict with ``ballot``'s."""
        if isinstance(others, ConflictIndex):
            others = others.conflicting(ballot.areas)
        return [
            o for o in others if o.requester != ballot.requester and self.conflicts.sets_conflict(o.areas, ballot.areas)
        ]

    def _blockers(self, ballot: _Ballot) -> tuple[Blocker, ...]:
        """What ``ballot`` really waits for here: conflicting grants that will not yield to it (older, or known to
        be held) and older conflicting waiting requests. Younger unheld grants yield on inquiry, so they are left
        out (they would only make deadlock probes see cycles that the protocol resolves by itself)."""
        hard = [g for g in self._conflicting(ballot, self._grants) if g.held or g.priority < ballot.priority]
        older = [w for w in self._conflicting(ballot, self._waiting) if w.priority < ballot.priority]
        found = hard + older
        return tuple(Blocker(b.requester, b.rid, b.ts) for b in found[:MAX_PATH])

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
        grantable: list[_Ballot] = []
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
                grant.inquire_backoff = self._rto()
            if grant.inquire_at <= now:
                self.counters["inquiries"] += 1
                self._send(grant.requester, Inquire(self.node_id, self._clock, grant.rid, grant.grant or 0))
                grant.inquire_at = now + grant.inquire_backoff
                grant.inquire_backoff = min(2 * grant.inquire_backoff, self.config.max_backoff)

    # ------------------------------------------------------------------------------------------------------ tick
    def _next_interval(self, backoff: dict[str, float], peer: str) -> float:
        current = backoff.get(peer, self.config.retransmit_after)
        backoff[peer] = min(2 * current, self.config.max_backoff)
        return current

    def _tick(self, now: float) -> None:
        cfg = self.config
        removed = self._removed()
        holding = self._holding()
        for own in list(self._own.values()):
            if own.state == "pending":
                for peer, due in list(own.due.items()):
                    if peer in own.votes or due > now:
                        continue
                    self._send(peer, self._request_message(own))
                    own.sent_at.pop(peer, None)  # Karn: an answer now may be to either copy, no RTT sample
                    self.counters["retransmits"] += 1
                    if peer in removed:  # force-released: it may come back under a new incarnation; ask rarely
                        own.due[peer] = now + cfg.max_backoff
                    elif peer in own.queued:  # it will grant unprompted when it can; re-ask ever more slowly
                        interval = max(own.backoff.get(peer, cfg.requery_after), cfg.requery_after)
                        own.backoff[peer] = min(2 * interval, cfg.max_backoff)
                        own.due[peer] = now + interval
                    else:
                        own.due[peer] = now + self._next_interval(own.backoff, peer)
                # Only a courier that holds areas while it waits can be on a deadlock cycle as the yielder (see
                # docs/protocol.md), so only such a request starts probe rounds, backing off to max_probe_interval.
                if holding and own.probe_at <= now:
                    self._refresh_local_blockers(own)
                if holding and own.probe_at <= now and own.blocking_couriers(self.node_id):
                    own.probe_interval = min(max(own.probe_interval, cfg.deadlock_after), cfg.max_probe_interval)
                    own.probe_at = now + own.probe_interval
                    own.probe_interval *= 2
                    if now - own.created >= cfg.deadlock_after:
                        self.counters["probe_rounds"] += 1
                        path = (Blocker(self.node_id, own.rid, own.ts),)
                        self._send_probes(own, self.node_id, path, {self.node_id})
            elif own.release_out:
                for peer, due in list(own.due.items()):
                    if peer in own.acked or peer in removed or due > now:
                        continue
                    self._send(peer, self._release_message(own))
                    own.sent_at.pop(peer, None)
                    self.counters["retransmits"] += 1
                    own.due[peer] = now + self._next_interval(own.backoff, peer)
        for op, force in self._forces.items():
            for peer, due in list(force.due.items()):
                if peer in force.acked or (peer in removed and peer != force.courier) or due > now:
                    continue
                self._send(peer, ForceRelease(self.node_id, self._clock, force.courier, op))
                self.counters["retransmits"] += 1
                force.due[peer] = now + self._next_interval(force.backoff, peer)
        if any(g.inquire_at is not None and g.inquire_at <= now for g in self._grants.values()):
            self._schedule(now)


_DEFERRABLE_PREFIXES = tuple(f'{{"v":{VERSION},"t":"{tag}"'.encode() for tag in ("req", "queued", "inquire", "probe"))
_TO_VOTERS = frozenset({Request, Relinquish, Held, Release})  # handled by a voter only
_FROM_VOTERS = frozenset({Grant, Queued, Inquire, ReleaseAck})  # counted only from a committee member
_HANDLERS = {
    Request: ReservationNode._on_request,
    Grant: ReservationNode._on_grant,
    Queued: ReservationNode._on_queued,
    Inquire: ReservationNode._on_inquire,
    Relinquish: ReservationNode._on_relinquish,
    Held: ReservationNode._on_held,
    Release: ReservationNode._on_release,
    ReleaseAck: ReservationNode._on_release_ack,
    Probe: ReservationNode._on_probe,
    ForceRelease: ReservationNode._on_force,
    ForceAck: ReservationNode._on_force_ack,
}
