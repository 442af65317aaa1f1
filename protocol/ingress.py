"""Ingress checks of decoded protocol messages: ids, areas and numeric bounds, and rate-limited drop warnings.

`IngressGuard.check` runs on every decoded message before the node handles it (so before anything is persisted);
it returns why the message is out of bounds, or ``None``. The bounds (docs/protocol.md "Hostile input"):

* every courier a message names (request-id owners, blockers, probe paths, force-release targets, the holdings,
  waits and forced incarnations of a ``state``, the grants and queue of a ``view``) is in the roster, every area it
  names (``areas``, ``keep``, the areas of a ``state``'s holdings and of a ``view``'s entries) is in the conflict
  relation;
* Lamport values (``c``, ``ts``, blocker ``ts``) are at most ``max(own clock, sender's last accepted c) +
  clock_window``, and each sender has a *clock budget*: the amount by which its accepted messages raised the
  receiver's clock, refilled at ``clock_rate`` per second up to ``clock_window`` — so one peer can raise the
  receiver's clock by one burst of at most ``clock_window`` and then by at most ``clock_rate`` per second of the
  receiver's time (the creep towards the 2^53 cap takes centuries, not 2^13 messages);
* sequence numbers (``seq``, ``lwm``, the seq of every request id) are at most ``seq_window`` above the highest seq
  of that courier accepted so far, vote numbers (``grant``) at most ``vote_window`` above the sender's last accepted
  one, incarnations (``inc``) at most ``inc_window`` above the sender's last accepted one; what a ``state`` says
  the peer knows of the receiver (``vseq``, ``vgrant``, ``vinc``) at most the same windows.

Everything is relative, and an unknown past counts as 0: a voter rejoining with a new disk (clock 0, nothing
known) still accepts a peer whose clock is below ``clock_window`` and whose numbers are below their windows.
`DropLog` turns drops into at most one warning line per kind and interval, with the count of the drops it
summarises.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

from minifab.protocol.messages import Blocker, Message, request_owner, request_seq

__all__ = ["DropLog", "IngressBounds", "IngressGuard"]


@dataclass(frozen=True)
class IngressBounds:
    """The windows of `IngressGuard` (docs/protocol.md "Hostile input")."""

    clock_window: int = 2**40  # ~3.5 years of 10,000 causally chained messages per second
    seq_window: int = 2**32  # requests of one courier
    vote_window: int = 2**32  # votes of one voter
    inc_window: int = 2**20  # restarts of one courier
    clock_rate: float = 2.0**20  # per s: the refill of a sender's clock budget (capacity clock_window)
    warn_interval: float = 10.0  # s between two warning lines of one kind


@dataclass
class _Seen:
    """The highest values accepted from one sender (or about one courier's request ids)."""

    lc: int = 0
    seq: int = 0
    grant: int = 0
    inc: int = 0
    budget: float = -1.0  # clock budget left at ``at`` (negative: never charged, full)
    at: float = 0.0


class IngressGuard:
    """Checks decoded messages against the roster, the areas and the numeric windows; remembers what it accepted."""

    def __init__(self, roster: Iterable[str], areas: Iterable[str], bounds: IngressBounds | None = None) -> None:
        self.roster = frozenset(roster)
        self.areas = frozenset(areas)
        self.bounds = bounds or IngressBounds()
        self._seen: dict[str, _Seen] = {}

    def _of(self, courier: str) -> _Seen:
        seen = self._seen.get(courier)
        if seen is None:
            seen = self._seen[courier] = _Seen()
        return seen

    def _budget(self, seen: _Seen, now: float) -> float:
        window = float(self.bounds.clock_window)
        if seen.budget < 0:
            return window
        return min(window, seen.budget + self.bounds.clock_rate * max(0.0, now - seen.at))

    def check(self, message: Message, own_clock: int, now: float = 0.0) -> tuple[str, str] | None:
        """``(kind, detail)`` of the first bound ``message`` breaks (kind: ``courier``, ``area``, ``clock``,
        ``seq``, ``vote``, ``inc``), or ``None`` if it is within every bound; ``now``: the receiver's time (s)."""
        bounds = self.bounds
        sender = message.sender
        seen = self._seen.get(sender) or _Seen()
        base = max(own_clock, seen.lc)
        clock_limit = base + bounds.clock_window
        if message.lc > clock_limit:
            return "clock", f"clock {message.lc} > {clock_limit} (own clock or last accepted + {bounds.clock_window})"
        budget = self._budget(seen, now)
        if message.lc - base > budget:
            return "clock", (
                f"clock {message.lc} raises the clock by {message.lc - base}, above the sender's clock budget"
                f" {int(budget)} (refilled at {bounds.clock_rate:g}/s up to {bounds.clock_window})"
            )
        values = message.__dict__
        for name in ("rid", "via"):
            rid = values.get(name)
            if rid is not None and (bad := self._check_rid(rid, name)) is not None:
                return bad
        for name in ("blockers", "path"):
            for blocker in values.get(name, ()):
                if (bad := self._check_blocker(blocker, clock_limit, name)) is not None:
                    return bad
        for name in ("initiator", "courier"):
            courier = values.get(name)
            if courier is not None and courier not in self.roster:
                return "courier", f"{name} {courier!r} is not in the roster"
        for name in ("areas", "keep"):
            areas = values.get(name)
            if areas is not None and not areas <= self.areas:
                unknown = sorted(areas - self.areas)[:3]
                return "area", f"{name}: {unknown} not in the conflict relation"
        known = self.areas
        for name in ("held", "maybe", "mine", "waits", "grants", "queue"):  # [rid, ts, areas]: `state`, `view`
            table = values.get(name, ())
            if not table:
                continue
            if (bad := self._check_rids(_highest_seqs(table, 0), name)) is not None:
                return bad
            for _, ts, areas in table:
                if ts > clock_limit:
                    return "clock", f"{name}: ts {ts} > {clock_limit}"
                if not areas <= known:
                    return "area", f"{name}: {sorted(areas - known)[:3]} not in the conflict relation"
        for rid, _ in values.get("votes", ()):  # the receiver's votes a `state` says the peer counts
            if (bad := self._check_rid(rid, "votes")) is not None:
                return bad
        done = values.get("done", ())  # the requests a `view` says finished
        if done and (bad := self._check_rids(_highest_seqs(done, None), "done")) is not None:
            return bad
        for courier, inc in values.get("forced", ()):
            if courier not in self.roster:
                return "courier", f"forced: courier {courier!r} is not in the roster"
            if inc > self._of_inc(courier) + bounds.inc_window:
                return "inc", f"forced: incarnation {inc} of {courier!r} above the window"
        for name, window in (("vseq", bounds.seq_window), ("vgrant", bounds.vote_window), ("vinc", bounds.inc_window)):
            value = values.get(name)
            if value is not None and value > window:  # what a peer knows of this node: an unknown past counts as 0
                return name[1:] if name != "vgrant" else "vote", f"{name} {value} > {window}"
        ts = values.get("ts")
        if ts is not None and ts > clock_limit:
            return "clock", f"ts {ts} > {clock_limit}"
        seq_limit = seen.seq + bounds.seq_window
        for name in ("seq", "lwm"):
            value = values.get(name)
            if value is not None and value > seq_limit:
                return "seq", f"{name} {value} > {seq_limit} (last accepted seq + {bounds.seq_window})"
        grant = values.get("grant")
        if grant is not None and grant > seen.grant + bounds.vote_window:
            return "vote", f"vote number {grant} > {seen.grant + bounds.vote_window}"
        inc = values.get("inc")
        if inc is not None and inc > seen.inc + bounds.inc_window:
            return "inc", f"incarnation {inc} > {seen.inc + bounds.inc_window}"
        return None

    def _of_inc(self, courier: str) -> int:
        seen = self._seen.get(courier)
        return seen.inc if seen is not None else 0

    def _check_rid(self, rid: str, name: str) -> tuple[str, str] | None:
        owner = request_owner(rid)
        if owner not in self.roster:
            return "courier", f"{name} {rid!r}: courier {owner!r} is not in the roster"
        limit = (self._seen[owner].seq if owner in self._seen else 0) + self.bounds.seq_window
        if request_seq(rid) > limit:
            return "seq", f"{name} {rid!r}: seq above {limit}"
        return None

    def _check_rids(self, highest: tuple[tuple[str, int], ...], name: str) -> tuple[str, str] | None:
        """`_check_rid` of the highest request of each owner in a table (`_highest_seqs`): a view lists many requests
        of a few couriers, and the same table reaches every node outside the committee."""
        roster, seen, window = self.roster, self._seen, self.bounds.seq_window
        for owner, value in highest:
            known = seen.get(owner)
            if owner not in roster or value > (known.seq if known is not None else 0) + window:
                return self._check_rid(f"{owner}#{value}", name)  # (its message)
        return None

    def _check_blocker(self, blocker: Blocker, clock_limit: int, name: str) -> tuple[str, str] | None:
        if blocker.courier not in self.roster:
            return "courier", f"{name}: courier {blocker.courier!r} is not in the roster"
        if blocker.ts > clock_limit:
            return "clock", f"{name}: ts {blocker.ts} > {clock_limit}"
        return self._check_rid(blocker.rid, name)

    def accept(self, message: Message, own_clock: int | None = None, now: float = 0.0) -> None:
        """Remember the values of ``message`` (it passed `check` and is handled now); with ``own_clock``, charge
        what it raises the receiver's clock by to the sender's clock budget."""
        values = message.__dict__
        seen = self._of(message.sender)
        if own_clock is not None:
            raise_by = message.lc - max(own_clock, seen.lc)
            if raise_by > 0:
                seen.budget, seen.at = self._budget(seen, now) - raise_by, now
        seen.lc = max(seen.lc, message.lc)
        seen.seq = max(seen.seq, values.get("seq", 0), values.get("lwm", 0))
        seen.grant = max(seen.grant, values.get("grant", 0))
        seen.inc = max(seen.inc, values.get("inc", 0))
        for name in ("rid", "via"):
            rid = values.get(name)
            if rid is not None:
                owner = self._of(request_owner(rid))
                owner.seq = max(owner.seq, request_seq(rid))


@dataclass
class DropLog:
    """Rate-limited warnings about dropped input: the first drop of a kind is logged at once, later ones at most
    once per ``interval`` s per kind, as one line with the count of the drops since the last line."""

    logger: logging.Logger
    node_id: str
    interval: float = 10.0
    _last: dict[str, float] = field(default_factory=dict)  # kind → when its last line was written
    _unlogged: dict[str, int] = field(default_factory=dict)  # kind → drops since that line
    _once: set[tuple[str, str]] = field(default_factory=set)

    def drop(self, kind: str, sender: str, detail: str, now: float) -> None:
        """Count one drop of ``kind``; write a line if none of that kind was written in the last ``interval``."""
        last = self._last.get(kind)
        if last is not None and now - last < self.interval:
            self._unlogged[kind] = self._unlogged.get(kind, 0) + 1
            return
        more = self._unlogged.pop(kind, 0)
        self._last[kind] = now
        summary = f" ({more} more {kind} messages dropped since the last such line)" if more else ""
        self.logger.warning(
            "%s: dropped a message from %r (%s): %s%s; further %s drops are summarised every %g s",
            self.node_id, sender, kind, detail, summary, kind, self.interval,
        )  # fmt: skip

    def once(self, key: str, sender: str, text: str) -> bool:
        """Log ``text`` (an error) the first time ``(key, sender)`` happens; whether it was logged now."""
        if (key, sender) in self._once:
            return False
        self._once.add((key, sender))
        self.logger.error("%s: %s", self.node_id, text)
        return True


@functools.lru_cache(maxsize=256)
def _highest_seqs(table: tuple, column: int | None) -> tuple[tuple[str, int], ...]:
    """(owner, highest seq) of the request ids of ``table`` (``column``: the id's index in each row; None: the rows
    are ids); remembered by table, as one decoded message's tables are checked by every node that receives it."""
    highest: dict[str, int] = {}
    for row in table:
        owner, _, seq = (row if column is None else row[column]).rpartition("#")
        value = int(seq)
        if value > highest.get(owner, -1):
            highest[owner] = value
    return tuple(highest.items())
