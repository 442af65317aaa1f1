"""`minifab reservations` and `minifab release --force` against agents in separate processes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from minifab.agents.runtime.protocol_fleet import Fleet
from minifab.protocol.zenoh_config import loopback_endpoint

pytestmark = pytest.mark.integration


def minifab(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "minifab.agents", *args], capture_output=True, text=True, timeout=60, check=False
    )


def test_reservations_lists_holders_and_force_release_frees_a_removed_courier(tmp_path):
    with Fleet(3, areas=["A", "B"], workdir=tmp_path, factory="opfab") as fleet:
        fleet.wait_mesh(30)
        holder, waiter, other = fleet.agents
        holder.request("acquire h A", "granted", 10)
        connect = ["--connect", loopback_endpoint(fleet.ports[2])]  # ask one peer only

        listed = minifab("reservations", "--factory", "opfab", *connect, "--json")
        assert listed.returncode == 0, listed.stderr
        report = json.loads(listed.stdout)
        assert report["alive"] == ["n00", "n01", "n02"]
        assert set(report["agents"]) == {"n00", "n01", "n02"}, "every live agent answers through any peer"
        assert report["agents"]["n00"]["held"] == ["A"]
        table = minifab("reservations", "--factory", "opfab", *connect)
        assert "n00" in table.stdout and " A " in table.stdout

        refused = minifab("release", "--factory", "opfab", "--courier", "n00", *connect)
        assert refused.returncode == 2 and "--force" in refused.stderr
        live = minifab("release", "--factory", "opfab", "--courier", "n00", "--force", *connect)
        assert live.returncode == 2 and "is live" in live.stderr

        holder.kill()
        other.wait(lambda e: e["event"] == "peer" and e["peer"] == "n00" and not e["alive"], 10)
        mark = waiter.mark()
        waiter.send("acquire w A")
        waiter.poll_snapshot(lambda s: any("n00" in w["blocked_by"] for w in s["waiting"]), 10)
        released = minifab("release", "--factory", "opfab", "--courier", "n00", "--force", *connect)
        assert released.returncode == 0, released.stderr
        assert "force-released courier n00" in released.stdout
        assert "force-released courier n00" in released.stderr  # the log line
        assert waiter.wait("granted", 20, mark)["areas"] == ["A"]


def test_protocol_agent_rejects_bad_input_in_one_line(tmp_path):
    not_in_roster = minifab(
        "protocol-agent", "--factory", "f", "--id", "z", "--roster", "a,b", "--db", str(tmp_path / "z.sqlite")
    )
    assert not_in_roster.returncode == 2 and "--roster" in not_in_roster.stderr and "'z'" in not_in_roster.stderr
    bad_conflicts = tmp_path / "c.json"
    bad_conflicts.write_text('{"pairs": [["A"]]}')
    broken = minifab(
        "protocol-agent", "--factory", "f", "--id", "a", "--roster", "a,b", "--conflicts", str(bad_conflicts),
        "--db", str(tmp_path / "a.sqlite"),
    )  # fmt: skip
    assert broken.returncode == 2 and "pairs[0]" in broken.stderr and str(bad_conflicts) in broken.stderr
    bad_endpoint = minifab("reservations", "--factory", "f", "--connect", "127.0.0.1:7447")
    assert bad_endpoint.returncode == 2 and "PROTOCOL/ADDRESS" in bad_endpoint.stderr
