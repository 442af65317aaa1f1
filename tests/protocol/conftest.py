"""A hand-driven cluster for transition tests: outputs are queued, delivered only when the test says so."""

from __future__ import annotations

from dataclasses import dataclass, field

from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.messages import Message, decode
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Output, Send
from minifab.protocol.store import MemoryStore


@dataclass
class Wire:
    sender: str
    to: str
    data: bytes

    @property
    def message(self) -> Message:
        return decode(self.data)


@dataclass
class Manual:
    """Nodes whose `Send`s wait in ``wire`` and whose other outputs collect in ``events[node]``."""

    roster: list[str]
    conflicts: ConflictRelation
    config: NodeConfig = field(default_factory=NodeConfig)
    now: float = 0.0

    def __post_init__(self) -> None:
        self.stores = {n: MemoryStore() for n in self.roster}
        self.nodes: dict[str, ReservationNode] = {}
        self.wire: list[Wire] = []
        self.events: dict[str, list[Output]] = {n: [] for n in self.roster}
        for n in self.roster:
            self.boot(n)

    def boot(self, node: str, check: bool = False) -> None:
        """(Re)start ``node``; ``check``: also let its start check end (`end_check`)."""
        self.nodes[node] = ReservationNode(node, self.roster, self.conflicts, self.stores[node], self.config)
        self.take(node, self.nodes[node].start(self.now))
        if check:
            self.end_check(node)

    def end_check(self, node: str) -> None:
        """Deliver only ``node``'s start-check messages (its `Sync`s, the peers' answers) until the check ends."""
        self.take(node, self.nodes[node].tick(self.now))  # the Sync leaves with the first tick
        for _ in range(100):
            if not self.nodes[node].checking_state:
                return
            ours = [i for i, w in enumerate(self.wire) if (w.sender, w.message.TAG) == (node, "sync")
                    or (w.to, w.message.TAG) == (node, "state")]
            if not ours:
                raise AssertionError(f"{node}'s start check waits for peers that are down")
            self.deliver(ours[0])
        raise AssertionError(f"{node}'s start check does not end")

    def crash(self, node: str) -> None:
        del self.nodes[node]
        self.wire = [w for w in self.wire if w.to != node]

    def take(self, node: str, out: list[Output]) -> list[Output]:
        for item in out:
            if isinstance(item, Send):
                targets = [p for p in self.roster if p != node] if item.to is None else [item.to]
                self.wire.extend(Wire(node, t, item.data) for t in targets)
            else:
                self.events[node].append(item)
        return out

    def request(self, node: str, areas: set[str]) -> str:
        rid, out = self.nodes[node].request(areas, self.now)
        self.take(node, out)
        return rid

    def deliver(self, index: int = 0) -> list[Output]:
        wire = self.wire.pop(index)
        if wire.to not in self.nodes:
            return []
        return self.take(wire.to, self.nodes[wire.to].receive(wire.data, wire.sender, self.now))

    def deliver_all(self, limit: int = 10_000) -> None:
        for _ in range(limit):
            if not self.wire:
                return
            self.deliver()
        raise AssertionError("messages keep flowing")

    def tick_all(self, dt: float) -> None:
        self.now += dt
        for n, node in list(self.nodes.items()):
            self.take(n, node.tick(self.now))

    def settle(self, rounds: int = 200, dt: float = 0.05) -> None:
        for _ in range(rounds):
            self.deliver_all()
            self.tick_all(dt)
        self.deliver_all()

    def drop(self, predicate) -> int:
        before = len(self.wire)
        self.wire = [w for w in self.wire if not predicate(w)]
        return before - len(self.wire)

    def tags(self) -> list[str]:
        return [w.message.TAG for w in self.wire]


import pytest  # noqa: E402


@pytest.fixture
def manual():
    """Factory: ``manual(["x", "y", "z"], relation)`` builds a hand-driven cluster."""
    return Manual
