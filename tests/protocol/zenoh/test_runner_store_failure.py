"""NodeRunner and a store that cannot be written (an injected `StoreFailure` in an in-memory store): said once, the
node never called again, the liveliness token withdrawn, `StoreFailed` for the agents layer, holdings kept."""

from __future__ import annotations

import asyncio
import logging

import pytest

from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.messages import Request, encode
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Granted
from minifab.protocol.runner import NodeRunner, PeerChange, StoreFailed
from minifab.protocol.store import Batch, MemoryStore, StoreFailure
from minifab.protocol.transport import InMemoryHub, InMemoryTransport

ROSTER = ("a", "b")
RELATION = ConflictRelation(["A", "B"])
FULL = "/srv/a.sqlite: cannot write the reservation store: database or disk is full (injected)"


class FillingStore(MemoryStore):
    """A memory store whose writes fail once ``full`` is set, like a disk that filled up."""

    def __init__(self) -> None:
        super().__init__()
        self.full = False
        self.attempts = 0

    def apply(self, batch: Batch) -> None:
        if self.full and batch:
            self.attempts += 1
            raise StoreFailure(FULL)
        super().apply(batch)


async def next_event(stream, kind, timeout: float = 5.0, where=lambda event: True):
    async def scan():
        async for event in stream:
            if isinstance(event, kind) and where(event):
                return event
        raise AssertionError("stream ended")

    return await asyncio.wait_for(scan(), timeout)


async def test_injected_store_failure_stops_the_node_once_and_withdraws_its_liveliness(caplog) -> None:
    hub = InMemoryHub()
    store = FillingStore()
    runners = {
        name: NodeRunner(
            ReservationNode(name, ROSTER, RELATION, store if name == "a" else MemoryStore()),
            InMemoryTransport(hub, name, ROSTER),
        )
        for name in ROSTER
    }
    a, b = runners["a"], runners["b"]
    failed, gone = a.events(), b.events()
    for runner in runners.values():
        await runner.start()
    try:
        assert isinstance(await a.acquire(["A"], timeout=5.0), Granted)
        store.full = True
        with caplog.at_level(logging.ERROR, logger="minifab.protocol.runner"):
            a.release(["A"])  # its commit fails
            assert (await next_event(failed, StoreFailed)).message == FULL
            # the liveliness token is gone: an operator may act
            await next_event(gone, PeerChange, where=lambda change: change.peer == "a" and not change.alive)
            request = encode(Request("b", 99, 1, 7, 98, frozenset({"B"}), 0))
            for _ in range(20):  # messages keep coming: the node is never called again, nothing more is logged
                a._on_message(request, "b")
                a._on_timer()
        assert store.attempts == 1
        errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
        assert len(errors) == 1 and FULL in errors[0].getMessage() and errors[0].exc_info is None
        assert "withdraws its liveliness token" in errors[0].getMessage()
        assert a.failed == FULL and a.closed
        assert store.load().own  # what it held is still on its store (the failed transaction never happened)
        assert b.node.voter_grants()  # and at the other voter
        with pytest.raises(StoreFailure):
            a.submit(["B"])
    finally:
        for runner in runners.values():
            await runner.stop()


async def test_a_store_that_cannot_start_ends_the_runner_start() -> None:
    store = FillingStore()
    store.full = True
    runner = NodeRunner(ReservationNode("a", ROSTER, RELATION, store), InMemoryTransport(InMemoryHub(), "a", ROSTER))
    with pytest.raises(StoreFailure, match="disk is full"):
        await runner.start()
    assert runner.closed and runner.failed == FULL
