"""The outputs of a `ReservationNode`: what every entry point returns, for the transport and the agents layer.

Theory of operation
-------------------
A node call returns a list of outputs in the order they arose. Exactly one kind is for the transport (`Send`); the
others tell the agents layer what the courier may now do. They are values: frozen, compared by content.

====================  ==========================================================================================
output                meaning (and the promise behind it)
====================  ==========================================================================================
``Send(to, data)``    hand ``data`` to the transport (``to=None``: every roster peer but this node)
``Granted``           the courier holds the areas: its record (or, lazily, its pending record) is on disk
``Refused``           the request will never be granted (invalid, withdrawn, restarted, force-released)
``Released``          the courier no longer holds the areas
``Deadlock``          a hold-and-wait cycle was found; the youngest request's courier should yield
====================  ==========================================================================================

Invariant: no output depends on unpersisted state — the node commits an event's durable changes before it returns
the event's outputs (``node.py``, the commit point).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Deadlock", "Granted", "Output", "Refused", "Released", "Send"]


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
"""Anything a node call returns."""
