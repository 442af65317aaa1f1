"""`NodeConfig`: the timing, limits and voter committee of a `ReservationNode` (a value, fixed for a node's life).

Every node of a cluster must be given the same committee (``voters``), like the same roster: the safety argument
takes its majorities from one committee (docs/protocol.md, "Safety argument"). The timings only decide *when*
idempotent messages are repeated and when deadlock probes start; they never enter the safety argument.
"""

from __future__ import annotations

from dataclasses import dataclass

from minifab.protocol.messages import MAX_AREAS

__all__ = ["NodeConfig"]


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
