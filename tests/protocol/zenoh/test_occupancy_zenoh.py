"""Occupancy views over real Zenoh sessions on 127.0.0.1 (free ports, multicast scouting off): a node outside the
committee plans with the view the committee publishes; a forged view is refused; the access rules let a courier
publish a view only under its own name. Every wait is on the runner's step hook (an asyncio condition), never a
sleep."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import pytest
import zenoh

from minifab.protocol.acl import access_control
from minifab.protocol.config import NodeConfig
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.messages import OccupancyView, encode
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Granted
from minifab.protocol.runner import NodeRunner
from minifab.protocol.store import MemoryStore
from minifab.protocol.transport import ZenohTransport
from minifab.protocol.zenoh_config import free_ports, loopback_mesh

pytestmark = pytest.mark.integration

ROSTER = ("a", "b", "c")
CONFIG = NodeConfig(voters=("a", "b"))  # c is outside the committee
CONFLICTS = ConflictRelation(["A", "B"], [("A", "B")])


class Stepped:
    """An asyncio condition notified after every step of a runner: wait for a predicate on its node."""

    def __init__(self) -> None:
        self.changed = asyncio.Condition()

    def notify(self) -> None:
        async def wake() -> None:
            async with self.changed:
                self.changed.notify_all()

        asyncio.get_running_loop().create_task(wake())

    async def until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> None:
        async def wait() -> None:
            async with self.changed:
                await self.changed.wait_for(predicate)

        await asyncio.wait_for(wait(), timeout)


async def start_fleet(factory: str) -> tuple[dict[str, NodeRunner], Stepped]:
    ports = free_ports(len(ROSTER))
    stepped = Stepped()
    runners = {}
    for i, name in enumerate(ROSTER):
        node = ReservationNode(name, ROSTER, CONFLICTS, MemoryStore(), CONFIG)
        transport = ZenohTransport(factory, name, ROSTER, loopback_mesh(ports, i))
        runners[name] = NodeRunner(node, transport, after_step=stepped.notify)
        await runners[name].start()
    return runners, stepped


async def test_a_node_outside_the_committee_receives_the_committee_view_over_zenoh() -> None:
    runners, stepped = await start_fleet("views")
    outside = runners["c"].node
    try:
        # the first views may leave before c subscribed: the 1 s refresh catches it up
        await stepped.until(lambda: outside.occupancy_sources == ("a", "b"))
        assert outside.occupancy_view() == ((), ())
        granted = await runners["a"].acquire(["A"], timeout=10)
        assert isinstance(granted, Granted)
        await stepped.until(lambda: outside.occupancy_view() == ((("a", frozenset({"A"})),), ()))
        waiting = runners["b"].submit(["B"])  # conflicts with a's A: queued at both voters
        await stepped.until(lambda: outside.occupancy_view()[1] == (("b", frozenset({"B"})),))
        runners["a"].release(["A"])
        assert isinstance(await runners["b"].wait_for(waiting, ["B"], timeout=10), Granted)
        await stepped.until(lambda: outside.occupancy_view() == ((("b", frozenset({"B"})),), ()))
        assert outside.counters["received_view"] >= 3 and outside.counters["malformed"] == 0
        assert runners["a"].node.counters["sent_view"] >= 2 and outside.counters["sent_view"] == 0
    finally:
        for runner in runners.values():
            await runner.stop()


async def test_a_forged_view_over_zenoh_is_refused_and_changes_nothing() -> None:
    runners, stepped = await start_fleet("forged")
    outside = runners["c"].node
    keys = FactoryKeys("forged")
    try:
        await stepped.until(lambda: outside.occupancy_sources == ("a", "b"))
        before = outside.occupancy_view()
        lie = encode(OccupancyView("a", 1, 99, 99, (("b#7", 1, frozenset({"A"})),), ()))
        session = runners["b"].transport.session  # b's own session: it publishes on b's key, claiming to be a
        assert session is not None
        session.put(keys.directed("c", "b"), lie)
        await stepped.until(lambda: outside.counters["malformed"] >= 1)
        assert outside.occupancy_view() is before
    finally:
        for runner in runners.values():
            await runner.stop()


def test_the_access_rules_let_a_courier_publish_views_only_under_its_own_name() -> None:
    acl = access_control("f", {}, ROSTER)
    rules = {r["id"]: r for r in acl["rules"]}
    puts = [zenoh.KeyExpr(k) for k in rules["put:a"]["key_exprs"]]
    keys = FactoryKeys("f")
    assert any(k.intersects(zenoh.KeyExpr(keys.directed("c", "a"))) for k in puts)  # a's view to c
    assert not any(k.intersects(zenoh.KeyExpr(keys.directed("c", "b"))) for k in puts)  # as if from b
    assert acl["default_permission"] == "deny"
