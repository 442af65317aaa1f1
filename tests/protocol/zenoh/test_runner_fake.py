"""NodeRunner over the in-memory transport with a fake node: I/O plumbing, ticks, queries, events."""

from __future__ import annotations

import itertools
import json

from minifab.protocol.outputs import Granted, Refused, Released
from minifab.protocol.runner import AcquireTimedOut, ForceReleased, NodeRunner, PeerChange
from minifab.protocol.transport import InMemoryHub, InMemoryTransport

ROSTER = ("a", "b", "c")


async def start_fleet(fake_node, roster=ROSTER, **kwargs):
    hub = InMemoryHub()
    runners = {}
    for name in roster:
        runner = NodeRunner(fake_node(name, roster, **kwargs), InMemoryTransport(hub, name, roster))
        await runner.start()
        runners[name] = runner
    return hub, runners


async def stop_all(runners):
    for runner in runners.values():
        await runner.stop()


async def test_acquire_is_granted_after_majority_acks(fake_node):
    _hub, runners = await start_fleet(fake_node)
    try:
        result = await runners["a"].acquire(["A1"], timeout=2.0)
        assert isinstance(result, Granted) and result.areas == frozenset({"A1"})
        assert runners["a"].node.held == {"A1"}
        senders = {sender for _, sender in runners["b"].node.received}
        assert senders == {"a"}, "the transport-level sender reaches the node"
        assert runners["a"].transport.stats.sent == 2  # one broadcast to two peers
    finally:
        await stop_all(runners)


async def test_refusal_is_returned_and_timeout_withdraws(fake_node):
    hub, runners = await start_fleet(fake_node)
    try:
        refused = await runners["a"].acquire(["forbidden"], timeout=1.0)
        assert isinstance(refused, Refused) and refused.reason == "forbidden area"
        hub.partition(["a"], ["b", "c"])
        timed_out = await runners["a"].acquire(["A2"], timeout=0.05)
        assert isinstance(timed_out, AcquireTimedOut)
        assert runners["a"].node.pending == {}, "a timed-out request is withdrawn from the node"
    finally:
        await stop_all(runners)


async def test_ticks_follow_next_deadline(fake_node, matching):
    hub = InMemoryHub()
    runner = NodeRunner(fake_node("a", ("a",), tick_every=0.01), InMemoryTransport(hub, "a", ("a",)))
    stream = runner.events()
    await runner.start()
    try:
        times = [(await matching(stream, lambda e: type(e).__name__ == "Ticked")).now for _ in range(3)]
        assert all(later - earlier >= 0.009 for earlier, later in itertools.pairwise(times))
        assert runner.node.next_deadline() is None and runner.stats.ticks == 3
    finally:
        await runner.stop()


async def test_release_and_peer_events_reach_the_stream(fake_node, matching):
    hub = InMemoryHub()
    a = NodeRunner(fake_node("a", ROSTER), InMemoryTransport(hub, "a", ROSTER))
    await a.start()
    stream = a.events()
    b = NodeRunner(fake_node("b", ROSTER), InMemoryTransport(hub, "b", ROSTER))
    await b.start()
    try:
        up = await matching(stream, lambda e: isinstance(e, PeerChange))
        assert up == PeerChange("b", True)
        assert a.node.liveliness == [("b", True)]
        await a.acquire(["A1"], timeout=1.0)
        a.release(["A1"])
        released = await matching(stream, lambda e: isinstance(e, Released))
        assert released.areas == frozenset({"A1"})
        await b.stop()
        down = await matching(stream, lambda e: isinstance(e, PeerChange))
        assert down == PeerChange("b", False)
    finally:
        await a.stop()
        await b.stop()


async def test_node_exceptions_are_counted_not_raised(fake_node):
    _hub, runners = await start_fleet(fake_node)
    try:
        runners["b"].transport.send("a", b"boom")
        result = await runners["a"].acquire(["A1"], timeout=1.0)  # still works afterwards
        assert isinstance(result, Granted)
        assert runners["a"].stats.node_errors == 1
    finally:
        await stop_all(runners)


async def test_reservations_fleet_and_force_release_queries(fake_node, matching):
    _hub, runners = await start_fleet(fake_node)
    try:
        await runners["b"].acquire(["B1"], timeout=1.0)
        direct = [json.loads(r) for r in await runners["c"].transport.query("reservations")]
        assert {s["node"] for s in direct} == set(ROSTER)
        assert next(s for s in direct if s["node"] == "b")["held"] == ["B1"]
        fleet = [json.loads(r) for r in await runners["c"].transport.query("fleet")]
        assert all({s["node"] for s in answer} == set(ROSTER) for answer in fleet)
        stream = runners["a"].events()
        replies = []
        for runner in runners.values():
            responder = _Collect()
            runner._on_query("force-release", runner.node_id, b'{"courier": "b"}', responder)
            replies += responder.replies
        assert {json.loads(r)["node"] for r in replies} == set(ROSTER)
        event = await matching(stream, lambda e: isinstance(e, ForceReleased))
        assert event.courier == "b"
    finally:
        await stop_all(runners)


class _Collect:
    def __init__(self) -> None:
        self.replies: list[bytes] = []
        self.finished = False

    def reply(self, payload: bytes) -> None:
        self.replies.append(payload)

    def finish(self) -> None:
        self.finished = True


async def test_after_step_runs_after_every_node_call_with_its_outputs_applied(fake_node):
    hub = InMemoryHub()
    seen: list[tuple[frozenset, int]] = []
    runners = {}
    for name in ROSTER:
        runner = NodeRunner(fake_node(name, ROSTER), InMemoryTransport(hub, name, ROSTER))
        runners[name] = runner
    a = runners["a"]
    a.after_step = lambda: seen.append((frozenset(a.node.held), a.stats.sent))
    for runner in runners.values():
        await runner.start()
    try:
        result = await a.acquire(["A1"], timeout=2.0)
        assert isinstance(result, Granted)
        assert seen, "called after the node's calls"
        assert seen[-1][0] == {"A1"}, "the last call (the grant) was applied before the hook ran"
        assert any(sent > 0 for _, sent in seen), "sends of a call are out before its hook runs"
        before = len(seen)
        a.submit(["A2"])  # a request, answered later: the hook runs at once (the node's state changed)
        assert len(seen) == before + 1
        a.after_step = lambda: 1 / 0  # a failing hook is logged, never breaks the runner
        a.release(["A1"])
        assert "A1" not in a.node.held
    finally:
        await stop_all(runners)
