"""Fixtures of the Zenoh transport tests: a fake sans-I/O node and async waiting helpers.

The fake node returns the real output classes of `minifab.protocol.outputs` (the runner dispatches on them), plus
`Ticked`, an output kind the runner does not know and only publishes."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import pytest

from minifab.protocol.outputs import Granted, Refused, Released, Send


@dataclass(frozen=True)
class Ticked:
    """An output only the fake node has: the runner publishes it like any unknown output."""

    now: float


@dataclass
class FakeNode:
    """Grants a request once a majority (counting itself) acked it; no conflicts. Enough to test the runner."""

    node_id: str
    roster: Sequence[str]
    tick_every: float | None = None
    held: set[str] = field(default_factory=set)
    pending: dict[str, tuple[tuple[str, ...], set[str]]] = field(default_factory=dict)
    received: list[tuple[bytes, str]] = field(default_factory=list)
    liveliness: list[tuple[str, bool]] = field(default_factory=list)
    ticks: list[float] = field(default_factory=list)
    counter: int = 0
    deadline: float | None = None

    def start(self, now: float) -> list[object]:
        if self.tick_every is not None:
            self.deadline = now + self.tick_every
        return []

    def request(self, areas: Sequence[str], now: float) -> tuple[str, list[object]]:
        self.counter += 1
        rid = f"{self.node_id}-{self.counter}"
        if "forbidden" in areas:
            return rid, [Refused(rid, frozenset(areas), "forbidden area")]
        self.pending[rid] = (tuple(areas), {self.node_id})
        return rid, [Send(None, f"req:{rid}".encode()), *self._maybe_grant(rid)]

    def _maybe_grant(self, rid: str) -> list[object]:
        areas, acks = self.pending[rid]
        if len(acks) * 2 > len(self.roster):
            del self.pending[rid]
            self.held |= set(areas)
            return [Granted(rid, frozenset(areas))]
        return []

    def release(self, areas: Sequence[str], now: float) -> list[object]:
        self.held -= set(areas)
        return [Send(None, b"rel:" + ",".join(areas).encode()), Released(frozenset(areas))]

    def withdraw(self, request_id: str, now: float) -> list[object]:
        self.pending.pop(request_id, None)
        return []

    def receive(self, data: bytes, sender: str, now: float) -> list[object]:
        self.received.append((data, sender))
        text = data.decode(errors="replace")
        if text.startswith("req:") and not text.endswith("-mute"):
            return [Send(sender, b"ack:" + data[4:])]
        if text.startswith("ack:") and text[4:] in self.pending:
            self.pending[text[4:]][1].add(sender)
            return self._maybe_grant(text[4:])
        if text == "boom":
            raise RuntimeError("malformed")
        return []

    def tick(self, now: float) -> list[object]:
        self.ticks.append(now)
        self.deadline = None if self.tick_every is None or len(self.ticks) >= 3 else now + self.tick_every
        return [Ticked(now)]

    def next_deadline(self) -> float | None:
        return self.deadline

    def peer_liveliness(self, peer: str, alive: bool, now: float) -> list[object]:
        self.liveliness.append((peer, alive))
        return []

    def force_release(self, courier: str, now: float) -> list[object]:
        return [Released(frozenset({f"held-by-{courier}"}))]

    def snapshot(self) -> dict[str, object]:
        return {"node": self.node_id, "held": set(self.held), "waiting": sorted(self.pending)}


@pytest.fixture
def fake_node() -> Callable[..., FakeNode]:
    return FakeNode


async def next_matching(stream, predicate: Callable[[object], bool], timeout: float = 5.0) -> object:
    """The first item of an async iterator matching ``predicate``, within ``timeout`` seconds."""

    async def scan() -> object:
        async for item in stream:
            if predicate(item):
                return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(scan(), timeout)


@pytest.fixture
def matching() -> Callable[..., object]:
    return next_matching
