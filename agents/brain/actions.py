"""The brain's inputs and outputs as values: protocol actions, the control command, one call's output, missions.

A `CourierBrain` never performs I/O. Every call returns a `BrainOutput`: the command u of the step (if any), the
protocol actions for the runtime to execute on its `ReservationNode`, and the records to write, already stamped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from minifab.agents import recording as rec

__all__ = [
    "HOLD",
    "Action",
    "BrainOutput",
    "Command",
    "MissionSource",
    "ReleaseAreas",
    "RequestAreas",
    "WithdrawRequest",
]


@dataclass(frozen=True)
class RequestAreas:
    """Ask the protocol for ``areas`` (the runtime calls `ReservationNode.request`)."""

    areas: frozenset[str]


@dataclass(frozen=True)
class ReleaseAreas:
    """Give ``areas`` back (`ReservationNode.release`); the release record is already stamped."""

    areas: frozenset[str]


@dataclass(frozen=True)
class WithdrawRequest:
    """Abandon the pending request for ``areas`` (`ReservationNode.withdraw`; ``request_id`` if known, else the
    runtime looks it up in `ReservationNode.pending_requests`)."""

    areas: frozenset[str]
    request_id: str | None = None


Action = RequestAreas | ReleaseAreas | WithdrawRequest


@dataclass(frozen=True)
class Command:
    """The acceleration command u (eq. 1) and the controller's mode code ('j', 'vw', 'v'; 's' at rest, no leg)."""

    u: tuple[float, float, float]
    mode: str


HOLD = Command((0.0, 0.0, 0.0), "s")


@dataclass
class BrainOutput:
    """What one call of the brain produced: the step's command (None: the call gave none), protocol actions in the
    order they must be executed, and records in the order they must be written (a release before its action)."""

    command: Command | None = None
    actions: list[Action] = field(default_factory=list)
    records: list[rec.Record] = field(default_factory=list)

    def extend(self, other: BrainOutput) -> BrainOutput:
        """Append ``other``'s actions and records; its command, if any, replaces this one's."""
        self.actions.extend(other.actions)
        self.records.extend(other.records)
        if other.command is not None:
            self.command = other.command
        return self

    def record_segments(self) -> tuple[list[rec.Record], dict[int, list[rec.Record]]]:
        """The records split at each release that an action carries out: those before the first such release
        (written at once), and for each `ReleaseAreas` (by ``id``) the records from its first release record to the
        next such segment (written, in order, once that release is on disk and before it is sent:
        `Agent.execute`). A release record no action carries out stays where it is."""
        head: list[rec.Record] = []
        later: dict[int, list[rec.Record]] = {}
        current = head
        for record in self.records:
            if getattr(record, "kind", None) == "release":
                action = next((a for a in self.actions if isinstance(a, ReleaseAreas) and record.area in a.areas),
                              None)
                if action is not None and id(action) not in later:
                    current = later.setdefault(id(action), [])
            current.append(record)
        return head, later


class MissionSource(Protocol):
    """Where missions come from (`minifab.agents.planning.missions`): the next station for ``courier`` standing at
    station ``here`` (None: not at a station), or None when it has no mission left."""

    def next(self, courier: str, here: str | None) -> str | None: ...
