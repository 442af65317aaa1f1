"""Deterministic, seeded simulation of a reservation cluster in virtual time (library code, no real I/O).

* :class:`EventLoop` — virtual clock and a heap of timed callbacks.
* :class:`SimNetwork` — delivers `Send` outputs after a random delay; drops, duplicates (and so reorders) messages
  and honours partitions, all from one seeded `random.Random`.
* :class:`Cluster` — many `ReservationNode`s with `MemoryStore`s: crash (drop the node, keep its store), restart,
  partition, heal, operator force-release. It checks the **safety invariant after every event**: no two distinct
  couriers hold conflicting areas (a crashed courier keeps what it held), and no voter holds conflicting grants.

The seeded soak workload that runs on it (`RandomCourier`, `run_seed`, the scenario families) is in ``soak.py``.
"""

from __future__ import annotations

import heapq
import itertools
import random
import zlib
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.errors import ProtocolError
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Granted, Output, Refused, Released, Send
from minifab.protocol.store import MemoryStore, Store, StoreState

__all__ = ["Cluster", "EventLoop", "NetConfig", "OutputListener", "SimNetwork", "SimulationError"]

class SimulationError(ProtocolError):
    """The simulation itself misbehaved (e.g. a node's timer never advances)."""


# -------------------------------------------------------------------------------------------------- event loop
class EventLoop:
    """Virtual time: callbacks run in (time, insertion) order."""

    def __init__(self) -> None:
        self.now = 0.0
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._counter = itertools.count()
        self.events = 0

    def at(self, when: float, callback: Callable[[], None]) -> None:
        """Run ``callback`` at virtual time ``when`` (not before now)."""
        heapq.heappush(self._heap, (max(when, self.now), next(self._counter), callback))

    def after(self, delay: float, callback: Callable[[], None]) -> None:
        """Run ``callback`` ``delay`` seconds from now."""
        self.at(self.now + delay, callback)

    def run_until(self, end: float, after_event: Callable[[], None] | None = None) -> None:
        """Run every callback due by ``end`` in order (``after_event`` after each), then advance the clock to it."""
        while self._heap and self._heap[0][0] <= end:
            when, _, callback = heapq.heappop(self._heap)
            self.now = when
            callback()
            self.events += 1
            if after_event is not None:
                after_event()
        self.now = max(self.now, end)


# ------------------------------------------------------------------------------------------------------ network
@dataclass(frozen=True)
class NetConfig:
    """Fault rates of the simulated network (per message copy) and its delay range (seconds)."""

    drop: float = 0.1
    duplicate: float = 0.05
    delay_min: float = 0.0005
    delay_max: float = 0.02


class SimNetwork:
    """Seeded unreliable network between named endpoints, with partitions."""

    def __init__(self, loop: EventLoop, rng: random.Random, config: NetConfig = NetConfig()) -> None:
        self.loop = loop
        self.rng = rng
        self.config = config
        self.group: dict[str, int] = {}  # node -> partition side; absent: side 0
        self.delivered = 0
        self.dropped = 0

    def connected(self, a: str, b: str) -> bool:
        """Whether ``a`` and ``b`` are on the same side of the current partition."""
        return self.group.get(a, 0) == self.group.get(b, 0)

    def partition(self, sides: list[set[str]]) -> None:
        """Cut the network into ``sides`` (nodes on no side are on side 0 with the first)."""
        self.group = {node: index for index, side in enumerate(sides) for node in side}

    def heal(self) -> None:
        """End every partition."""
        self.group = {}

    def send(self, sender: str, to: str, data: bytes, deliver: Callable[[str, str, bytes], None]) -> None:
        """Maybe drop, maybe duplicate, delay; ``deliver(sender, to, data)`` each copy that arrives connected."""
        cfg = self.config
        rng = self.rng
        if rng.random() < cfg.drop or not self.connected(sender, to):
            self.dropped += 1
            return
        copies = 2 if rng.random() < cfg.duplicate else 1
        for _ in range(copies):
            delay = rng.uniform(cfg.delay_min, cfg.delay_max)

            def arrive(sender: str = sender, to: str = to, data: bytes = data) -> None:
                if self.connected(sender, to):
                    self.delivered += 1
                    deliver(sender, to, data)
                else:
                    self.dropped += 1

            self.loop.after(delay, arrive)


# ------------------------------------------------------------------------------------------------------ cluster
OutputListener = Callable[[str, Output], None]


class Cluster:
    """Nodes on a `SimNetwork`; checks safety after every event (violations collected in ``violations``)."""

    def __init__(
        self,
        roster: list[str],
        conflicts: ConflictRelation,
        rng: random.Random,
        net: NetConfig = NetConfig(),
        node_config: NodeConfig | None = None,
        store_factory: Callable[[str], Store] = lambda _: MemoryStore(),
        voters: Sequence[str] | None = None,
    ) -> None:
        self.roster = list(roster)
        self.voters = None if voters is None else list(voters)  # the committee (None: every node votes)
        self.conflicts = conflicts
        self.loop = EventLoop()
        self.network = SimNetwork(self.loop, rng, net)
        self.node_config = node_config if node_config is not None else NodeConfig()
        self.stores: dict[str, Store] = {n: store_factory(n) for n in roster}
        self.nodes: dict[str, ReservationNode] = {}
        self.crashed_holdings: dict[str, frozenset[str]] = {}  # crashed courier -> areas it physically occupies
        # restarted courier -> areas it physically occupies that its node is still recovering (not yet held again)
        self.unrecovered: dict[str, frozenset[str]] = {}
        self._recovering: dict[str, dict[str, frozenset[str]]] = {}  # restarted courier -> requests it recovers
        self.lost: set[str] = set()  # nodes whose store lost its state: wiped (down) or recovering from the peers
        self.rolled_back: set[str] = set()  # of those, the nodes whose store was restored to an older snapshot
        self._fresh: dict[str, frozenset[str]] = {}  # rolled-back node -> areas granted since its restart
        self.removed: set[str] = set()
        self.listeners: list[OutputListener] = []
        self.violations: list[str] = []
        self.counters: Counter[str] = Counter()  # summed over every incarnation
        self._timer_token: dict[str, int] = {}
        self._timer_at: dict[str, float] = {}
        self._touched: set[str] = set()
        self._same_time_ticks = 0
        self._last_tick_time = -1.0

    # -------------------------------------------------------------------------------------------- membership
    def alive(self, node: str) -> bool:
        """Whether ``node`` runs now."""
        return node in self.nodes

    def start(self, node: str) -> None:
        """(Re)start ``node`` on its store; check that it holds no more than it physically occupies."""
        if node in self.nodes or node in self.removed:
            raise SimulationError(f"node {node!r} cannot start: running or removed")
        physically_held = self.crashed_holdings.pop(node, frozenset())
        instance = ReservationNode(
            node, self.roster, self.conflicts, self.stores[node], self.node_config, voters=self.voters
        )
        self.nodes[node] = instance
        outputs = instance.start(self.loop.now)
        if instance.lost_state or node in self.rolled_back:
            # It knows nothing yet, or its records may be stale (a rollback: until its start check or recovery
            # ends, only what it physically occupies and what it is granted now count as its holdings); what it
            # occupies must come back when the check or the recovery ends.
            self._fresh[node] = frozenset()
            self.lost.add(node)
            self._recovering[node] = {}
            self.unrecovered[node] = physically_held
            self._handle(node, outputs)
            self._touched.add(node)
            return
        recovering = instance.recovering
        self._recovering[node] = dict(recovering)
        self.unrecovered[node] = physically_held - instance.held
        maybe = frozenset().union(*recovering.values())
        regranted = frozenset().union(*(item.areas for item in outputs if isinstance(item, Granted)))  # recovered
        if not instance.held <= physically_held | regranted or not self.unrecovered[node] <= maybe:
            self.violations.append(
                f"t={self.loop.now:.6f}: {node} restarted holding {sorted(instance.held)}, recovering"
                f" {sorted(maybe)}, but physically occupies {sorted(physically_held)}"
            )
        self._handle(node, outputs)
        self._touched.add(node)

    def crash(self, node: str) -> None:
        """Drop the node object (and its deferred changes), keep its store; it keeps occupying what it held."""
        instance = self.nodes.pop(node, None)
        if instance is None:
            return
        self._absorb_counters(instance)
        held = instance.held if node not in self._fresh else instance.held & self._fresh.pop(node)
        self.crashed_holdings[node] = held | self.unrecovered.pop(node, frozenset())
        self._recovering.pop(node, None)
        self._timer_token[node] = self._timer_token.get(node, 0) + 1
        self._timer_at.pop(node, None)

    def wipe(self, node: str) -> None:
        """Amnesia: the crashed ``node``'s store loses every record (the store itself remains, like a deleted WAL)."""
        if node in self.nodes:
            raise SimulationError(f"node {node!r} must be down to lose its store")
        store = self.stores[node]
        if not isinstance(store, MemoryStore):
            raise SimulationError("only a MemoryStore can be wiped")
        store.wipe()
        self.lost.add(node)

    def rollback(self, node: str, snapshot: StoreState) -> None:
        """Rollback: the crashed ``node``'s store is restored to an older ``snapshot`` (a backup, a VM snapshot)."""
        if node in self.nodes:
            raise SimulationError(f"node {node!r} must be down to be rolled back")
        store = self.stores[node]
        if not isinstance(store, MemoryStore):
            raise SimulationError("only a MemoryStore can be rolled back")
        store.restore(snapshot)
        self.lost.add(node)
        self.rolled_back.add(node)

    def remove(self, node: str) -> None:
        """The courier is physically taken off the platen (crashes it if running); it never restarts."""
        self.crash(node)
        self.removed.add(node)
        self.crashed_holdings.pop(node, None)

    def _absorb_counters(self, instance: ReservationNode) -> None:
        self.counters.update(instance.counters)
        instance.counters.clear()

    # --------------------------------------------------------------------------------------------- operations
    def request(self, node: str, areas: frozenset[str]) -> str:
        """Request. With ``lazy_held``, half of the requests (by id) are flushed at once, as `NodeRunner` does after
        sending, so that their grant is reported without a commit and a crash can find them "pending" on disk while
        held; the other half reach the disk with their grant."""
        rid, out = self.nodes[node].request(areas, self.loop.now)
        self._after(node, out)
        instance = self.nodes.get(node)
        if instance is not None and instance.flush_after_request and zlib.crc32(rid.encode()) % 2:
            self._after(node, instance.flush(self.loop.now))
        return rid

    def release(self, node: str, areas: frozenset[str]) -> None:
        """``node`` releases ``areas``."""
        self._after(node, self.nodes[node].release(areas, self.loop.now))

    def withdraw(self, node: str, rid: str) -> None:
        """``node`` withdraws its pending request ``rid``."""
        self._after(node, self.nodes[node].withdraw(rid, self.loop.now))

    def abandon(self, node: str, rid: str) -> None:
        """``node``'s courier is not in recovering request ``rid``'s areas: it gives the request up."""
        self._after(node, self.nodes[node].abandon_recovering(rid, self.loop.now))

    def force_release(self, operator_node: str, courier: str) -> None:
        """An operator at ``operator_node`` force-releases ``courier``."""
        self._after(operator_node, self.nodes[operator_node].force_release(courier, self.loop.now))

    def _after(self, node: str, out: list[Output]) -> None:
        self._handle(node, out)
        self._touched.add(node)
        if node in self.lost:
            self._check_recovered(node)

    def _check_recovered(self, node: str) -> None:
        """A node that lost its state finished recovering it: it must hold again everything it physically
        occupies (its adopted requests)."""
        instance = self.nodes.get(node)
        if instance is None or instance.lost_state or instance.checking_state:
            return
        self.lost.discard(node)
        self.rolled_back.discard(node)
        self._fresh.pop(node, None)
        recovering = instance.recovering
        maybe = frozenset().union(*recovering.values())
        missing = self.unrecovered.get(node, frozenset()) - instance.held - maybe
        if missing:
            self.violations.append(
                f"t={self.loop.now:.6f}: {node} recovered its lost state without {sorted(missing)}, which it"
                " physically occupies"
            )
        self._recovering[node] = dict(recovering)
        self.unrecovered[node] = (self.unrecovered.get(node, frozenset()) & maybe) - instance.held  # held: covered

    def _deliver(self, sender: str, to: str, data: bytes) -> None:
        instance = self.nodes.get(to)
        if instance is None:
            return
        self._after(to, instance.receive(data, sender, self.loop.now))

    def _handle(self, node: str, out: list[Output]) -> None:
        for item in out:
            if isinstance(item, Send):
                targets = [p for p in self.roster if p != node] if item.to is None else [item.to]
                for target in targets:
                    self.network.send(node, target, item.data, self._deliver)
            else:
                self._note_recovery(node, item)
                for listener in self.listeners:
                    listener(node, item)
        self._arm(node)

    def _note_recovery(self, node: str, item: Output) -> None:
        """A restarted courier's occupied areas stay in `holdings` until held again; withdrawing one is a violation."""
        if node in self._fresh:  # a rolled-back node: what it holds for sure
            fresh = self._fresh[node]
            if isinstance(item, Granted):
                self._fresh[node] = fresh | item.areas
            elif isinstance(item, Released):  # the courier is out of them
                self._fresh[node] = fresh - item.areas
                self.unrecovered[node] = self.unrecovered.get(node, frozenset()) - item.areas
        if node in self.lost and isinstance(item, Granted):  # a request adopted by the recovery of lost state
            self.unrecovered[node] = self.unrecovered.get(node, frozenset()) - item.areas
            return
        rids = self._recovering.get(node)
        if not rids or getattr(item, "request_id", None) not in rids:
            return
        del rids[item.request_id]
        left = self.unrecovered.get(node, frozenset())
        if isinstance(item, Granted):
            self.unrecovered[node] = left - item.areas
        elif isinstance(item, Refused):
            lost = (item.areas & left) - frozenset().union(*rids.values())  # no other recovering request covers
            if lost:
                self.violations.append(
                    f"t={self.loop.now:.6f}: {node} withdrew {item.request_id} at recovery, but physically occupies"
                    f" {sorted(lost)}"
                )

    def _arm(self, node: str) -> None:
        instance = self.nodes.get(node)
        if instance is None:
            return
        deadline = instance.next_deadline()
        if deadline is None or self._timer_at.get(node) == deadline:
            return
        token = self._timer_token.get(node, 0) + 1
        self._timer_token[node] = token
        self._timer_at[node] = deadline

        def fire() -> None:
            if self._timer_token.get(node) != token or node not in self.nodes:
                return
            self._timer_at.pop(node, None)
            if self.loop.now == self._last_tick_time:
                self._same_time_ticks += 1
                if self._same_time_ticks > 10_000:
                    raise SimulationError(f"node {node!r}: tick makes no progress at t={self.loop.now}")
            else:
                self._last_tick_time, self._same_time_ticks = self.loop.now, 0
            self._after(node, self.nodes[node].tick(self.loop.now))

        self.loop.at(deadline, fire)

    # ------------------------------------------------------------------------------------------------ checks
    def holdings(self) -> dict[str, frozenset[str]]:
        """Areas each courier physically may occupy now: live nodes' holdings and crashed couriers' last ones."""
        fresh, unrecovered = self._fresh, self.unrecovered
        out = {
            n: (inst.held if n not in fresh else inst.held & fresh[n]) | unrecovered.get(n, frozenset())
            for n, inst in self.nodes.items()
        }
        out.update(self.crashed_holdings)
        return out

    def check_safety(self) -> None:
        """The invariant, for every node touched by the last event (cheap enough to run after every event)."""
        touched, self._touched = self._touched, set()
        if not touched:
            return
        holdings = self.holdings()
        for node in touched:
            mine = holdings.get(node)
            if mine:
                for other, theirs in holdings.items():
                    if other != node and theirs and self.conflicts.sets_conflict(mine, theirs):
                        self.violations.append(
                            f"t={self.loop.now:.6f}: {node} holds {sorted(mine)} while {other} holds {sorted(theirs)}"
                        )
            instance = self.nodes.get(node)
            if instance is None:
                continue
            grants = list(instance.voter_grants().items())
            for i, (rid_a, (courier_a, areas_a)) in enumerate(grants):
                for rid_b, (courier_b, areas_b) in grants[i + 1 :]:
                    if courier_a != courier_b and self.conflicts.sets_conflict(areas_a, areas_b):
                        self.violations.append(
                            f"t={self.loop.now:.6f}: voter {node} grants conflicting {rid_a} and {rid_b}"
                        )

    def run_until(self, end: float) -> None:
        """Run the simulation to virtual time ``end``, checking safety after every event."""
        self.loop.run_until(end, self.check_safety)

    def total_counters(self) -> Counter[str]:
        """Every node's counters summed, over every incarnation."""
        total = Counter(self.counters)
        for instance in self.nodes.values():
            total.update(instance.counters)
        return total
