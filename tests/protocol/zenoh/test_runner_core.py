"""NodeRunner driving the real ReservationNode (MemoryStore) over the in-memory transport."""

from __future__ import annotations

import asyncio

from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Deadlock, Granted
from minifab.protocol.runner import AcquireTimedOut, NodeRunner
from minifab.protocol.store import MemoryStore
from minifab.protocol.transport import InMemoryHub, InMemoryTransport

ROSTER = ("a", "b", "c")
CONFLICTS = ConflictRelation(areas=["A", "B", "C"], pairs=[("A", "C")])


async def fleet(hub):
    runners = {}
    for name in ROSTER:
        node = ReservationNode(name, ROSTER, CONFLICTS, MemoryStore())
        runners[name] = NodeRunner(node, InMemoryTransport(hub, name, ROSTER))
        await runners[name].start()
    return runners


async def stop(runners):
    for runner in runners.values():
        await runner.stop()


async def test_conflicting_requests_are_granted_one_after_the_other():
    runners = await fleet(InMemoryHub())
    try:
        first = await runners["a"].acquire(["A"], timeout=5)
        assert isinstance(first, Granted)
        rid = runners["b"].submit(["C"])  # conflicts with A
        waiting = asyncio.ensure_future(runners["b"].wait_for(rid, ["C"], timeout=5))
        await asyncio.sleep(0)  # let messages flow one loop turn; the waiter cannot be granted yet
        assert not waiting.done()
        runners["a"].release(["A"])
        second = await waiting
        assert isinstance(second, Granted) and set(second.areas) == {"C"}
        assert runners["b"].node.held == {"C"} and runners["a"].node.held == frozenset()
    finally:
        await stop(runners)


async def test_minority_side_of_a_partition_times_out_and_withdraws():
    hub = InMemoryHub()
    runners = await fleet(hub)
    try:
        hub.partition(["a"], ["b", "c"])
        lonely = await runners["a"].acquire(["B"], timeout=0.3)
        assert isinstance(lonely, AcquireTimedOut)
        majority = await runners["b"].acquire(["B"], timeout=5)
        assert isinstance(majority, Granted)
        assert runners["a"].node.held == frozenset()
    finally:
        await stop(runners)


async def test_deadlock_is_reported_on_the_event_stream(matching):
    runners = await fleet(InMemoryHub())
    try:
        assert isinstance(await runners["a"].acquire(["A"], timeout=5), Granted)
        assert isinstance(await runners["b"].acquire(["B"], timeout=5), Granted)
        streams = [runners["a"].events(), runners["b"].events()]
        runners["a"].submit(["B"])
        runners["b"].submit(["A"])
        found = await asyncio.wait_for(
            asyncio.wait(
                [asyncio.ensure_future(matching(s, lambda e: isinstance(e, Deadlock), 10)) for s in streams],
                return_when=asyncio.FIRST_COMPLETED,
            ),
            15,
        )
        event = next(iter(found[0])).result()
        assert set(event.cycle) == {"a", "b"} and event.yielder in {"a", "b"}
    finally:
        await stop(runners)
