"""ZenohTransport with real sessions on 127.0.0.1 (free ports, multicast scouting off)."""

from __future__ import annotations

import asyncio
import json

import pytest

from minifab.protocol.outputs import Granted
from minifab.protocol.runner import NodeRunner, PeerChange
from minifab.protocol.transport import Handlers, ZenohTransport
from minifab.protocol.zenoh_config import free_ports, loopback_mesh

pytestmark = pytest.mark.integration
ROSTER = ("a", "b", "c")


class Inbox:
    """Collects what a transport delivers, as asyncio queues."""

    def __init__(self) -> None:
        self.messages: asyncio.Queue[tuple[bytes, str]] = asyncio.Queue()
        self.peers: asyncio.Queue[tuple[str, bool]] = asyncio.Queue()

    def handlers(self) -> Handlers:
        return Handlers(
            on_message=lambda d, s: self.messages.put_nowait((d, s)),
            on_peer=lambda p, alive: self.peers.put_nowait((p, alive)),
        )

    async def peer_events(self, count: int, timeout: float = 5.0) -> set[tuple[str, bool]]:
        return {await asyncio.wait_for(self.peers.get(), timeout) for _ in range(count)}


async def open_mesh(roster=ROSTER, factory="t"):
    loop = asyncio.get_running_loop()
    ports = free_ports(len(roster))
    transports, inboxes = {}, {}
    for i, name in enumerate(roster):
        transports[name] = ZenohTransport(factory, name, roster, loopback_mesh(ports, i))
        inboxes[name] = Inbox()
        transports[name].open(loop, inboxes[name].handlers())
    # Every node sees every other's liveliness token: the mesh is up and the inboxes are declared.
    for name in roster:
        expected = {(p, True) for p in roster if p != name}
        assert await inboxes[name].peer_events(len(expected)) == expected
    return transports, inboxes


def close_all(transports):
    for transport in transports.values():
        transport.close()


async def test_directed_and_broadcast_messages_carry_the_sender():
    transports, inboxes = await open_mesh()
    try:
        transports["a"].send("b", b"to-b")
        assert await asyncio.wait_for(inboxes["b"].messages.get(), 5) == (b"to-b", "a")
        transports["c"].send(None, b"to-all")
        for name in ("a", "b"):
            assert await asyncio.wait_for(inboxes[name].messages.get(), 5) == (b"to-all", "c")
        transports["a"].send("c", b"last")
        assert await asyncio.wait_for(inboxes["c"].messages.get(), 5) == (b"last", "a")
        assert inboxes["c"].messages.empty(), "a broadcast is not delivered back to its sender"
        assert inboxes["a"].messages.empty(), "a directed message reaches only its destination"
        assert transports["c"].stats.sent == 2, "a broadcast counts once per other roster peer"
    finally:
        close_all(transports)


async def test_messages_keep_their_order_between_two_peers():
    transports, inboxes = await open_mesh(("a", "b"))
    try:
        for i in range(200):
            transports["a"].send("b", str(i).encode())
        got = [(await asyncio.wait_for(inboxes["b"].messages.get(), 5))[0] for _ in range(200)]
        assert got == [str(i).encode() for i in range(200)]
    finally:
        close_all(transports)


async def test_liveliness_reports_a_closed_peer_down():
    transports, inboxes = await open_mesh()
    try:
        transports["b"].close()
        for name in ("a", "c"):
            assert await asyncio.wait_for(inboxes[name].peers.get(), 5) == ("b", False)
    finally:
        close_all(transports)


async def test_factories_are_isolated():
    loop = asyncio.get_running_loop()
    ports = free_ports(2)
    one = ZenohTransport("f1", "a", ("a", "b"), loopback_mesh(ports, 0))
    two = ZenohTransport("f2", "b", ("a", "b"), loopback_mesh(ports, 1))
    probe = ZenohTransport("f1", "b", ("a", "b"), loopback_mesh([*ports, free_ports(1)[0]], 2))
    inbox_one, inbox_two, inbox_probe = Inbox(), Inbox(), Inbox()
    one.open(loop, inbox_one.handlers())
    two.open(loop, inbox_two.handlers())
    probe.open(loop, inbox_probe.handlers())
    try:
        assert await inbox_one.peer_events(1) == {("b", True)}  # only the f1 peer
        two.send("a", b"wrong factory")
        probe.send("a", b"right factory")
        assert await asyncio.wait_for(inbox_one.messages.get(), 5) == (b"right factory", "b")
        assert inbox_one.messages.empty()
    finally:
        for t in (one, two, probe):
            t.close()


async def test_runner_over_zenoh_answers_reservations_and_fleet_queries(fake_node):
    loop = asyncio.get_running_loop()
    ports = free_ports(3)
    runners = {
        name: NodeRunner(fake_node(name, ROSTER), ZenohTransport("q", name, ROSTER, loopback_mesh(ports, i)))
        for i, name in enumerate(ROSTER)
    }
    streams = {name: r.events() for name, r in runners.items()}
    for runner in runners.values():
        await runner.start()
    try:
        for name, stream in streams.items():
            seen: set[str] = set()
            while len(seen) < 2:
                event = await asyncio.wait_for(anext(stream), 5)
                if isinstance(event, PeerChange) and event.alive:
                    seen.add(event.peer)
            assert seen == set(ROSTER) - {name}
        granted = await runners["a"].acquire(["A1"], timeout=5)
        assert isinstance(granted, Granted)
        snapshots = [json.loads(r) for r in await runners["c"].transport.query("reservations")]
        assert {s["node"] for s in snapshots} == set(ROSTER)
        assert next(s for s in snapshots if s["node"] == "a")["held"] == ["A1"]
        fleet = [json.loads(r) for r in await runners["b"].transport.query("fleet")]
        assert len(fleet) == 3 and all({s["node"] for s in answer} == set(ROSTER) for answer in fleet)
        assert loop.is_running()
    finally:
        for runner in runners.values():
            await runner.stop()
