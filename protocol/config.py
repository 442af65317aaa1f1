"""`NodeConfig`: the timing, limits and voter committee of a `ReservationNode` (a value, fixed for a node's life).

Every node of a cluster must be given the same committee (``voters``), like the same roster: the safety argument
takes its majorities from one committee (docs/protocol.md, "Safety argument"). The timings only decide *when*
idempotent messages are repeated, when deadlock probes start and when occupancy views are published; they never
enter the safety argument. `default_committee` draws the suggested committee from a roster, the same on every node.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import MAX_AREAS

__all__ = ["DEFAULT_COMMITTEE_SIZE", "NodeConfig", "default_committee"]

DEFAULT_COMMITTEE_SIZE = 5
"""The voter committee `default_committee` draws: tolerates 2 voter failures (docs/protocol.md, the committee)."""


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
    view_interval: float = 0.1  # a voter publishes a changed occupancy view at most this often (per voter)
    view_refresh: float = 1.0  # and its view to every node outside the committee at least this often
    view_stale_after: float = 3.0  # a node outside the committee plans without a voter's view older than this


def default_committee(roster: Iterable[str], size: int = DEFAULT_COMMITTEE_SIZE) -> tuple[str, ...] | None:
    """The voter committee of ``roster``: ``size`` nodes spread evenly over the sorted roster (so the same on every
    node, whatever order the roster is given in), sorted; ``None`` (every node votes) when the roster has at most
    ``size`` nodes. Raises `ProtocolError` for a size below 1 or a roster naming a node twice."""
    ordered = sorted(roster)
    if type(size) is not int or size < 1:
        raise ProtocolError(f"committee size {size!r}: expected an integer of at least 1")
    if len(set(ordered)) != len(ordered):
        raise ProtocolError(f"roster {ordered!r}: a node id appears twice")
    if len(ordered) <= size:
        return None
    return tuple(sorted(ordered[(i * len(ordered)) // size] for i in range(size)))
