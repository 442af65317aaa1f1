"""Disk full under a real `minifab agent` (issue 13): a 1 MiB tmpfs holds courier C1's store; once it is full and
C1 must commit a vote, C1 says once what happened and where, exits non-zero holding what it held, and its liveliness
token goes — so `minifab release --force` of C1 is then accepted (it was refused while C1 ran).

Three agents on loopback (ideal plant): C1 and C3 stand still, C2 waits for "go" and then drives a mission whose
areas C1 must vote on. Every wait is for an output line or an exit, with a timeout; nothing sleeps to synchronise.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from minifab.agents.runtime.agent import agent_command
from minifab.protocol.zenoh_config import free_ports, loopback_endpoint

pytestmark = pytest.mark.integration

LAYOUT = Path(__file__).parents[2] / "agents" / "runtime" / "corridor.toml"
ROSTER = ["C1", "C2", "C3"]


def release_force(port: int, courier: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "minifab.agents", "release", "--factory", "full", "--courier", courier, "--force",
            "--connect", loopback_endpoint(port), "--timeout", "5"]
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)


def test_tmpfs_disk_full_agent_stops_once_holding_its_area_and_release_force_then_works(
        tmp_path, small_tmpfs, fill_disk, agent_lines) -> None:
    ports = free_ports(3)
    starts = {"C1": "load", "C2": "unload", "C3": "screw"}
    dbs = {"C1": small_tmpfs / "C1.db", "C2": tmp_path / "C2.db", "C3": tmp_path / "C3.db"}
    agents = {}
    try:
        for i, courier in enumerate(ROSTER):
            cmd = agent_command(
                LAYOUT, courier, ROSTER, starts[courier], factory="full", listen=[loopback_endpoint(ports[i])],
                connect=[loopback_endpoint(p) for p in ports[:i]], db=dbs[courier],
                record=tmp_path / f"{courier}.jsonl", t0=0.0, plant="ideal",
                missions=["inspect"] if courier == "C2" else None, wait_go=courier == "C2",
            )
            agents[courier] = agent_lines(cmd, tmp_path / f"{courier}.stderr")
        full, mover, _ = agents["C1"], agents["C2"], agents["C3"]
        for agent in agents.values():
            agent.wait("placed")
        held = full.wait("started")["held"]
        assert "west" in held
        refused = release_force(ports[1], "C1")  # C1 runs: its token is there, the operator is refused
        assert refused.returncode == 2 and "its agent is live" in refused.stderr, refused.stderr
        fill_disk(small_tmpfs)
        mover.send("go")  # C2's mission needs C1's vote, and C1's vote needs a commit
        assert full.popen.wait(60) == 2
        log = full.stderr()
        error = f"{dbs['C1']}: cannot write the reservation store: database or disk is full"
        assert "Traceback" not in log, log[-3000:]
        # said once by the node's runner (what and where), once as the process's one-line error; no flood
        assert log.count(f"node C1 stopped: {error}; it keeps what it holds") == 1, log[-3000:]
        last = log.strip().splitlines()[-1]
        assert last.startswith("minifab agent: error: courier C1 stops where it is, holding ") and last.endswith(error)
        assert log.count("cannot persist the courier's state") <= 1, log[-3000:]  # the pose file: also said once
        done = release_force(ports[1], "C1")  # the token went with the process: the operator may act now
        assert done.returncode == 0, done.stdout + done.stderr
        assert "force-released courier C1 via agent" in done.stdout
        assert mover.wait("mission", 120)["to"] == "inspect"  # C1's votes are gone everywhere: C2 gets there
    finally:
        for agent in agents.values():
            if agent.popen.poll() is None:
                agent.stop()
