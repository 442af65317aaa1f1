"""`PeerWatch`: one warning per spell alone, a recovery line when a peer comes, and none while peers are there."""

from __future__ import annotations

import asyncio

from minifab.agents.runtime.peer_watch import PeerWatch, tried_text
from minifab.protocol.zenoh_config import SessionSettings


def test_it_warns_once_per_lonely_spell_and_says_when_a_peer_comes():
    async def scenario() -> list[str]:
        said: list[str] = []
        alone = {"now": True}
        warned, recovered = asyncio.Event(), asyncio.Event()
        watch = PeerWatch(0.02, lambda: alone["now"], lambda: (said.append("warn"), warned.set()),
                          lambda: (said.append("peer"), recovered.set()))
        task = asyncio.ensure_future(watch.run())
        await asyncio.wait_for(warned.wait(), 10)
        watch.changed()  # a change that leaves it alone: no second warning in this spell
        await asyncio.sleep(0)
        alone["now"] = False
        watch.changed()
        await asyncio.wait_for(recovered.wait(), 10)
        warned.clear()
        alone["now"] = True  # a new spell alone: a new warning
        watch.changed()
        await asyncio.wait_for(warned.wait(), 10)
        task.cancel()
        return said

    assert asyncio.run(scenario()) == ["warn", "peer", "warn"]


def test_it_never_warns_while_a_peer_is_there_or_when_turned_off():
    async def present() -> list[str]:
        said: list[str] = []
        watch = PeerWatch(0.02, lambda: False, lambda: said.append("warn"), lambda: said.append("peer"))
        task = asyncio.ensure_future(watch.run())
        for _ in range(5):  # peers come and go, never all: it only ever waits for the next change
            watch.changed()
            await asyncio.sleep(0)
        assert not task.done()
        task.cancel()
        return said

    async def off() -> list[str]:
        said: list[str] = []
        await PeerWatch(0.0, lambda: True, lambda: said.append("warn"), lambda: said.append("peer")).run()
        return said  # 0: returns at once, never warns

    assert asyncio.run(present()) == []
    assert asyncio.run(off()) == []


def test_what_it_tried_names_the_endpoints_and_the_file():
    connect, how = tried_text(SessionSettings(listen=("tcp/10.0.0.1:7600",), connect=("tcp/10.0.0.9:7447",)))
    assert connect == ["tcp/10.0.0.9:7447"]
    assert how == "connecting to tcp/10.0.0.9:7447; listening on tcp/10.0.0.1:7600"
    assert "no endpoint at all" in tried_text(SessionSettings())[1]
