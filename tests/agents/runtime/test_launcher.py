"""The launcher's start gate fails at once, naming the courier and its error, when an agent dies before it holds its
start area (here: its listening port is taken), instead of waiting out the timeout."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.agents.runtime.supervisor import ChildExited
from minifab.layouts.loader import bundled_layout
from minifab.protocol.zenoh_config import free_ports

pytestmark = pytest.mark.integration


def test_a_courier_that_cannot_listen_fails_the_start_gate_naming_it(tmp_path: Path):
    ports = free_ports(3)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as blocker:
        blocker.bind(("127.0.0.1", ports[1]))
        blocker.listen()
        spec = FleetSpec(layout=bundled_layout("l-corridor"), couriers=2, ids=["C1", "C2"], workdir=tmp_path / "f",
                         seed=None, missions={"C1": [], "C2": []}, starts={"C1": "load", "C2": "unload"},
                         ports=ports, monitor=False)
        expected = r"C2 exited before it held its start area.*Address already in use"
        with Fleet(spec) as fleet, pytest.raises(ChildExited, match=expected):
            fleet.go(timeout=600)  # a TimeoutError (after 600 s) would fail the test
