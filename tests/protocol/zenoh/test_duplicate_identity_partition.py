"""Two processes with one id that cannot see each other (issue 13, duplicate identities): real protocol-agent
processes on loopback with gossip scouting off, so that only the ``--connect`` links exist. n00 holds A; a second
process with id n00 and a store of its own links to n01 and n02 only — never to n00, so the identity tokens cannot
meet — and its start check is answered by peers that know n00 by another store: it stops before it sends a request
or a vote, and n00 keeps A.

Every wait is for an output line or a snapshot condition, with a timeout; nothing sleeps to synchronise.
"""

from __future__ import annotations

import pytest

from minifab.agents.runtime.protocol_fleet import AgentProcess, Fleet, protocol_agent_command
from minifab.protocol.zenoh_config import free_ports

pytestmark = pytest.mark.integration


def test_a_twin_beyond_a_partition_is_stopped_by_its_start_check_and_the_holder_keeps_its_area(tmp_path) -> None:
    with Fleet(3, areas=["A"], workdir=tmp_path, extra=["--no-gossip"]) as fleet:
        fleet.wait_mesh(30)
        holder, voter, rival = fleet.agents
        assert holder.request("acquire h A", "granted", 10)["areas"] == ["A"]
        (port,) = free_ports(1)
        twin = AgentProcess(fleet.supervisor.add("twin", protocol_agent_command(
            fleet.factory, holder.node_id, fleet.names, port, [fleet.ports[1], fleet.ports[2]],
            fleet.dir / "twin.sqlite", ["A"], ["--no-gossip"]), fleet.dir / "twin.stderr"))
        twin.start()
        failed = twin.wait("store_failed", 60)
        assert f"knows node {holder.node_id} by another store" in failed["error"], failed
        assert f"another process runs with id {holder.node_id!r}" in failed["error"]
        assert twin.proc is not None and twin.proc.wait(30) != 0
        assert "Traceback" not in twin.stderr_tail(20000)
        assert not twin.seen(lambda e: e["event"] == "granted")
        # the peers learned nothing from the twin: n00's grant stands, and n02 waits for A behind it
        snap = voter.poll_snapshot(lambda s: s["counters"].get("foreign_store", 0) >= 1, 10)
        assert any(g["courier"] == holder.node_id for g in snap["voter_grants"]), snap
        mark = rival.mark()
        rival.send("acquire r A")
        rival.poll_snapshot(lambda s: any(holder.node_id in w["blocked_by"] for w in s["waiting"]), 20)
        assert not rival.seen(lambda e: e["event"] == "granted", mark)
        released_at = holder.request("release A", "releasing", 10)["t"]
        answer = rival.wait("granted", 20, mark)
        assert answer["areas"] == ["A"] and answer["t"] > released_at
