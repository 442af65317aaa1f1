"""What the role objects of one node share: who is in the cluster, what it knows of other couriers' incarnations,
and the effects of the event being handled.

Theory of operation
-------------------
A `ReservationNode` (``node.py``) is composed of role objects — `Requester`, `Voter`, `Prober`,
`ForceReleaser` — each with its own state. They never reach into each other's state; what they all need lives
here, in three objects the node creates once and hands to each role:

* `Membership` (a value): the roster, the voter committee and the quorum. Fixed for the life of the node; every
  node of a cluster must have the same one.
* `Incarnations`: per courier, the newest incarnation this node heard of and the highest one an operator removed.
  It decides who is *removed* (force-released and not heard of since in a new incarnation): such a courier owes no
  acknowledgement and is re-asked only rarely.
* `NodeContext`: the node's Lamport clock, incarnation and counters, and **the current event**: its outputs, its
  durable changes (a `Batch`), and the messages addressed to this node itself (delivered locally, in order, before
  the event ends).

Rule 1: a role produces effects only through the `NodeContext` — outputs with `emit` / `send` / `broadcast` /
`to_voters`, durable changes into ``batch``. The node commits ``batch`` before it returns ``out`` (the single commit
point, ``node.py``), so no output ever depends on unpersisted state.

Rule 2: a message to this node itself is never sent: it is queued (``local``) and handled within the same event,
after the entry point's own work, in the order it was queued — exactly like a message from a peer.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import Message, encode
from minifab.protocol.outputs import Output, Send
from minifab.protocol.store import Batch

__all__ = ["Incarnations", "Membership", "NodeContext"]


@dataclass(frozen=True)
class Membership:
    """The roster and the voter committee as node ``node_id`` sees them (build with `Membership.of`).

    Invariants: ``roster`` and ``voters`` are sorted, without repeats; ``voters`` ⊆ ``roster`` and non-empty;
    ``node_id`` ∈ ``roster``; ``peers`` / ``voter_peers`` are the same without ``node_id``.
    """

    node_id: str
    roster: tuple[str, ...]
    voters: tuple[str, ...]
    peers: tuple[str, ...] = field(init=False)
    voter_peers: tuple[str, ...] = field(init=False)
    is_voter: bool = field(init=False)
    whole_roster_votes: bool = field(init=False)  # the committee is the roster: requests go as one broadcast

    def __post_init__(self) -> None:
        object.__setattr__(self, "peers", tuple(p for p in self.roster if p != self.node_id))
        object.__setattr__(self, "voter_peers", tuple(v for v in self.voters if v != self.node_id))
        object.__setattr__(self, "is_voter", self.node_id in self.voters)
        object.__setattr__(self, "whole_roster_votes", self.voters == self.roster)

    @property
    def quorum(self) -> int:
        """Votes a request needs: a strict majority of the committee."""
        return len(self.voters) // 2 + 1

    @classmethod
    def of(cls, node_id: str, roster: Sequence[str], committee: Iterable[str] | None) -> Membership:
        """Check and build: ``committee`` ``None`` means the whole roster votes."""
        roster_list = list(roster)
        if len(set(roster_list)) != len(roster_list):
            raise ProtocolError(f"roster {roster_list!r}: a node id appears twice")
        if node_id not in roster_list:
            raise ProtocolError(f"node {node_id!r} is not in the roster {roster_list!r}")
        for peer in roster_list:
            if not isinstance(peer, str) or not peer or "#" in peer or len(peer) > 64 or not peer.isprintable():
                raise ProtocolError(f"roster id {peer!r}: a node id is 1..64 printable characters without '#'")
        committee_list = list(roster_list if committee is None else committee)
        if isinstance(committee, str):
            raise ProtocolError(f"voters {committee!r}: expected a list of node ids, not one string")
        if not committee_list or len(set(committee_list)) != len(committee_list):
            raise ProtocolError(f"voters {committee_list!r}: the committee needs at least one node, none twice")
        strangers = sorted(set(committee_list) - set(roster_list))
        if strangers:
            raise ProtocolError(f"voters {committee_list!r}: {strangers} are not in the roster {roster_list!r}")
        return cls(node_id, tuple(sorted(roster_list)), tuple(sorted(committee_list)))


class Incarnations:
    """What this node knows of other couriers' incarnations (a courier's incarnation grows with every restart).

    ``newest[c]``: the newest incarnation of ``c`` this voter heard of (from its requests, releases,
    relinquishments and restored grants); voters echo it in ``Grant``/``Queued`` so that a recovering requester
    counts only answers to its current incarnation. ``forced[c]``: the highest incarnation of ``c`` an operator
    force-released (persisted: table ``forced``); a voter ignores requests of those incarnations forever.
    Both only grow.
    """

    def __init__(self) -> None:
        self.newest: dict[str, int] = {}
        self.forced: dict[str, int] = {}

    def note(self, courier: str, inc: int) -> None:
        """``courier`` spoke in incarnation ``inc``."""
        if inc > self.newest.get(courier, 0):
            self.newest[courier] = inc

    def is_forced(self, courier: str, inc: int) -> bool:
        """Whether incarnation ``inc`` of ``courier`` was force-released (its requests are never granted)."""
        return inc <= self.forced.get(courier, -1)

    def removed(self) -> set[str]:
        """Couriers force-released by an operator and not heard of since in a new incarnation."""
        return {c for c, inc in self.forced.items() if self.newest.get(c, 0) <= inc}


class NodeContext:
    """The node's identity, Lamport clock, incarnation and counters, and the effects of the event being handled.

    ``clock`` and ``incarnation`` are durable (meta ``lamport``, written with every commit, and ``incarnation``,
    written whenever it grows). ``out``, ``batch``, ``local`` and ``must_commit`` belong to the current event and are
    reset by `begin`.
    """

    def __init__(self, membership: Membership) -> None:
        self.membership = membership
        self.node_id = membership.node_id
        self.counters: Counter[str] = Counter()
        self.incarnation = 0  # grows at every start and when an operator force-released this courier
        self.clock = 0  # Lamport clock: > every clock this node sent or received
        self.boot = 0  # random at every start: stamped on this voter's grants (recovery.py, rollback)
        # the current event
        self.out: list[Output] = []
        self.batch = Batch()  # its durable changes, committed before `out` is returned
        self.local: deque[Message] = deque()  # messages to this node itself, handled before the event ends
        self.must_commit = False  # commit even if the outputs would allow deferring (see `node.py`)

    def begin(self) -> None:
        """Start a new event: no outputs, no durable changes yet."""
        self.out = []
        self.batch = Batch()
        self.must_commit = False

    def emit(self, output: Output) -> None:
        """An output for the agents layer (`Granted`, `Refused`, `Released`, `Deadlock`)."""
        self.out.append(output)

    def to_self(self, message: Message) -> None:
        """Queue ``message`` for this node itself: handled after the entry point's own work, within this event."""
        self.local.append(message)

    def send(self, to: str, message: Message) -> None:
        """Send ``message`` to ``to`` (to this node itself: handled locally, within this event)."""
        if to == self.node_id:
            self.local.append(message)
            return
        self.out.append(Send(to, encode(message)))
        self.counters["sent"] += 1
        self.counters[f"sent_{message.TAG}"] += 1

    def send_each(self, targets: Iterable[str], message: Message, data: bytes | None = None) -> None:
        """Send ``message`` (its wire form ``data``, if already encoded) to each of ``targets`` (peers), encoding it
        once."""
        data = encode(message) if data is None else data
        for to in targets:
            if to == self.node_id:
                self.local.append(message)
                continue
            self.out.append(Send(to, data))
            self.counters["sent"] += 1
            self.counters[f"sent_{message.TAG}"] += 1

    def broadcast(self, message: Message) -> None:
        """Send ``message`` to every roster node, this one included (locally)."""
        self.local.append(message)
        peers = self.membership.peers
        if peers:
            self.out.append(Send(None, encode(message)))
            self.counters["sent"] += len(peers)
            self.counters[f"sent_{message.TAG}"] += len(peers)

    def to_voters(self, message: Message) -> None:
        """Send to every voter of the committee (this node's own vote is handled locally, in the same event)."""
        membership = self.membership
        if membership.whole_roster_votes:
            self.broadcast(message)
            return
        if membership.is_voter:
            self.local.append(message)
        for voter in membership.voter_peers:
            self.send(voter, message)

    def ignore(self, why: str) -> None:
        """Count a message dropped as ``ignored_<why>``."""
        self.counters["ignored"] += 1
        self.counters[f"ignored_{why}"] += 1
