"""Operator force-release: taking a removed courier's votes and requests away everywhere, without its consent.

Theory of operation
-------------------
Rule 1: everything about force-releases lives here — the operations this node issued and retransmits until
acknowledged (`ForceOp`, persisted in table ``forces``), and every node's handling of a ``ForceRelease``. It is the
protocol's one deliberate exception to "a vote is revoked only by its requester": safe only because the operator
removed the courier physically first and waited for its last messages to drain (docs/protocol.md).

Two sub-machines:

* **Operator side** (per operation ``op = "<node>.<incarnation>.<n>"``)::

      force_release(c) ──► OUT: ForceRelease(c, op) broadcast, persisted ──(ForceAck from every peer in service
                                 and from c itself)──► acknowledged: forgotten (deleted from the store)

  A peer in service owes an acknowledgement; so does the removed courier itself (so that it learns, whenever it
  restarts, that its areas were taken away): to a courier that never comes back, the message is repeated once per
  ``max_backoff``, forever.
* **Every node's handling** of ``ForceRelease(c, op)``: its voter drops every ballot of ``c``; ``forced[c]`` becomes
  the highest incarnation of ``c`` heard of (persisted; requests of those incarnations are stale forever); if
  ``c`` is this courier, it moves to a new incarnation and gives up everything (`Requester.forced_out`); it
  acknowledges to the issuer; releases and force-releases that only waited for ``c`` are finished; the voter
  schedules again (the freed areas may go to waiting requests).

**Operator authorization.** With an ``authority`` (`minifab.protocol.operator_auth.ForceAuthority`, given when the
factory runs with TLS), every node applies a ``ForceRelease`` only if its ``auth`` token is an operator's signed
authorization of exactly this courier and factory; otherwise it is dropped and counted (``refused_force``): nothing
is persisted, nothing acknowledged. The token also signs the courier's newest incarnation ``B`` that the operator's
command saw reported, and bounds what it does: a voter drops only the courier's ballots of incarnations up to
``B`` and records ``forced`` at most ``B``; the courier itself gives everything up only if it has not applied a
force-release of at least ``B`` already (its ``forced`` record then becomes ``B``). Where the
courier is back in a newer incarnation, the message drops nothing newer and is counted (``stale_force``): a
recorded token replayed later cannot take a returned courier's new grants away (unless the courier never applied
the original: then the replay does what the issuer's own repetition would). With every ballot at most ``B``
(the case the operator's command checks for), a voter's handling is exactly the unbounded one above. The issuing
node checks the token before it issues anything (`ForceReleaser.check`). Without an authority (plain loopback
development) any node's ``ForceRelease`` is believed, as before: insecure, documented in docs/deployment.md.

Invariants: ``forced`` only grows; an operation stays in ``_ops`` (and on disk) until every peer that must
acknowledge it did; a removed courier (`Incarnations.removed`) owes no release acknowledgement.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from minifab.protocol.config import NodeConfig
from minifab.protocol.context import Incarnations, NodeContext
from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import ForceAck, ForceRelease
from minifab.protocol.requester import Requester, RetransmitTimeout
from minifab.protocol.voter import Voter

__all__ = ["ForceAuthorizer", "ForceOp", "ForceReleaser"]

ForceAuthorizer = Callable[[str, str], tuple[str, int]]
"""``(auth token, courier) -> (operator name, signed incarnation)``; raises `ProtocolError` when the token does not
authorize it."""

_log = logging.getLogger("minifab.protocol.node")  # the node's log, wherever in it a record arises


@dataclass
class ForceOp:
    """A force-release this node issued: who was removed, who acknowledged, when each peer is due again."""

    courier: str
    auth: str = ""  # the operator's authorization, repeated with every retransmission (not persisted)
    acked: set[str] = field(default_factory=set)
    due: dict[str, float] = field(default_factory=dict)  # peer -> next (re)transmission
    backoff: dict[str, float] = field(default_factory=dict)


class ForceReleaser:
    """The operator side of force-releases and every node's handling of them (see the module docstring)."""

    def __init__(
        self,
        ctx: NodeContext,
        config: NodeConfig,
        rto: RetransmitTimeout,
        incarnations: Incarnations,
        requester: Requester,
        voter: Voter,
        authority: ForceAuthorizer | None = None,
    ) -> None:
        self._ctx = ctx
        self._authority = authority
        self._me = ctx.node_id
        self._peers = ctx.membership.peers
        self._config = config
        self._rto = rto
        self._incarnations = incarnations
        self._requester = requester
        self._voter = voter
        self._ops: dict[str, ForceOp] = {}  # op -> operation not yet acknowledged by all that must (persisted)
        self._count = 0  # operations issued in this incarnation (the op id's last part)

    def restore(self, forces: Mapping[str, str], now: float) -> None:
        """At start: resume the unacknowledged operations (due at once)."""
        for op, courier in forces.items():
            force = ForceOp(courier)
            for peer in self._peers:
                force.due[peer] = now
                force.backoff[peer] = self._config.retransmit_after
            self._ops[op] = force

    # ----------------------------------------------------------------------------------------- operator
    def check(self, courier: str, auth: str) -> tuple[str, int] | None:
        """(operator, incarnation) that ``auth`` authorizes force-releasing ``courier`` with (None: no authority
        configured); `ProtocolError` if ``auth`` does not authorize it."""
        return None if self._authority is None else self._authority(auth, courier)

    def force_release(self, courier: str, now: float, auth: str = "") -> None:
        """Issue a force-release of ``courier`` (persisted, broadcast, retransmitted until acknowledged); ``auth``
        (checked by the caller with `check`) travels with it."""
        ctx = self._ctx
        self._count += 1
        op = f"{self._me}.{ctx.incarnation}.{self._count}"
        _log.warning("%s: operator force-release of courier %r (op %s)", self._me, courier, op)
        force = ForceOp(courier, auth)
        for peer in self._peers:
            force.due[peer] = now + self._rto.current()
            force.backoff[peer] = self._rto.current()
        self._ops[op] = force
        ctx.batch.put_force(op, courier)
        ctx.counters["force_releases"] += 1
        ctx.broadcast(ForceRelease(self._me, ctx.clock, courier, op, auth))

    def on_force_ack(self, msg: ForceAck, now: float) -> None:
        """A peer applied operation ``msg.op``; once all that must have, it is forgotten."""
        force = self._ops.get(msg.op)
        if force is None:
            return
        force.acked.add(msg.sender)
        if force.acked.issuperset(self._required(force)):
            del self._ops[msg.op]
            self._ctx.batch.delete_force(msg.op)

    # -------------------------------------------------------------------------------------- every node
    def on_force(self, msg: ForceRelease, now: float) -> None:
        """Apply a force-release of ``msg.courier`` (also this node's own, delivered locally)."""
        ctx = self._ctx
        courier = msg.courier
        bound: int | None = None  # without an authority: every incarnation (the plain, insecure set-up)
        if self._authority is not None:
            try:
                operator, bound = self._authority(msg.auth, courier)
            except ProtocolError as error:
                ctx.counters["refused_force"] += 1
                _log.warning("%s: refused force-release of %r from %s: %s", self._me, courier, msg.sender, error)
                return
            _log.warning("%s: force-release of %r up to incarnation %d by operator %r (via %s)", self._me, courier,
                         bound, operator, msg.sender)
        forced = self._incarnations.newest.get(courier, 0)
        dropped = self._voter.drop_courier(courier, bound)
        if dropped is not None:
            forced = max(forced, dropped)
        stale = bound is not None and courier != self._me and self._incarnations.newest.get(courier, 0) > bound
        if courier == self._me:
            if bound is None or self._removes_me(bound):
                forced = max(forced, ctx.incarnation) if bound is None else bound
                # Later requests use a new incarnation, which voters accept again.
                ctx.incarnation += 1
                ctx.batch.set_meta("incarnation", ctx.incarnation)
                self._requester.forced_out(now)
            else:
                stale = True
        if bound is not None:
            forced = min(forced, bound)  # a signed bound never reaches a newer incarnation
        if stale:
            ctx.counters["stale_force"] += 1
            _log.warning("%s: the force-release of %r up to incarnation %d is stale (the courier is back since): "
                         "nothing newer dropped", self._me, courier, bound)
        if forced > self._incarnations.forced.get(courier, -1):
            self._incarnations.forced[courier] = forced
            ctx.batch.set_forced(courier, forced)
        if msg.sender != self._me:
            ctx.send(msg.sender, ForceAck(self._me, ctx.clock, courier, msg.op))
        self._requester.complete_releases()
        for op in [op for op, f in self._ops.items() if f.acked.issuperset(self._required(f))]:
            del self._ops[op]
            ctx.batch.delete_force(op)
        self._voter.schedule(now)

    # ------------------------------------------------------------------------------------------- timers
    def tick(self, now: float, removed: set[str]) -> None:
        """Repeat every operation to each peer that owes an acknowledgement and is due."""
        ctx = self._ctx
        for op, force in self._ops.items():
            for peer, due in list(force.due.items()):
                if peer in force.acked or (peer in removed and peer != force.courier) or due > now:
                    continue
                ctx.send(peer, ForceRelease(self._me, ctx.clock, force.courier, op, force.auth))
                ctx.counters["retransmits"] += 1
                force.due[peer] = now + self._rto.next_interval(force.backoff, peer)

    def next_deadline(self, removed: set[str]) -> float | None:
        """When the next repetition is due."""
        times = [
            t
            for force in self._ops.values()
            for p, t in force.due.items()
            if p not in force.acked and (p not in removed or p == force.courier)
        ]
        return min(times) if times else None

    def peer_back(self, peer: str, now: float) -> None:
        """``peer`` came back: repeat to it at once."""
        for force in self._ops.values():
            if peer in force.due:
                force.due[peer] = now

    def _removes_me(self, bound: int) -> bool:
        """Whether a signed force-release of this courier up to incarnation ``bound`` removes it now: no
        force-release of at least ``bound`` was applied here yet (a replay, or a late repetition, does nothing)."""
        return self._incarnations.forced.get(self._me, -1) < bound

    def _required(self, force: ForceOp) -> set[str]:
        """Who must acknowledge a force-release: every peer still in service, and the removed courier itself (so
        that it learns, whenever it restarts, that its areas were taken away)."""
        return (set(self._peers) - self._incarnations.removed()) | ({force.courier} & set(self._peers))
