"""The hosts file of `minifab up/run --hosts`, `minifab router` on loopback, and the agent's no-peer warning."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
import tomllib

import pytest
import zenoh

from minifab.agents.errors import InputError
from minifab.agents.runtime.agent import agent_command
from minifab.agents.runtime.hosts import MONITOR, parse_hosts
from minifab.agents.runtime.router import RouterSettings, run_router
from minifab.agents.runtime.supervisor import Supervisor
from minifab.layouts.loader import bundled_layout
from minifab.protocol.zenoh_config import SessionSettings, build_config, free_ports

COURIERS = ["C1", "C2", "C3", "C4"]
TWO_HOSTS = """
[hosts.a]
address = "10.0.0.1"
couriers = ["C1", "C2"]
router = "tcp/10.0.0.1:7447"
[hosts.b]
address = "10.0.0.2"
couriers = ["C3", "C4"]
router = "tcp/10.0.0.2:7447"
monitor = true
"""


def test_a_hosts_file_places_each_courier_and_says_who_connects_to_whom():
    plan = parse_hosts(tomllib.loads(TWO_HOSTS), COURIERS)
    assert [h.name for h in plan.hosts] == ["a", "b"]
    assert plan.host_of("C3").name == "b" and plan.host_of(MONITOR).name == "b"
    endpoints = {"C1": "tcp/10.0.0.1:9001", "C2": "tcp/10.0.0.1:9002", "C3": "tcp/10.0.0.2:9003",
                 "C4": "tcp/10.0.0.2:9004", MONITOR: "tcp/10.0.0.2:9005"}
    assert plan.connect_for("C1", endpoints) == ["tcp/10.0.0.1:7447", "tcp/10.0.0.1:9002"]  # its router + its host
    assert plan.connect_for(MONITOR, endpoints) == ["tcp/10.0.0.2:7447", "tcp/10.0.0.2:9003", "tcp/10.0.0.2:9004"]
    assert plan.router_connect(plan.hosts[0]) == ["tcp/10.0.0.2:7447"]  # routers chained to each other
    direct = parse_hosts({"hosts": {"a": {"address": "10.0.0.1", "couriers": COURIERS}}}, COURIERS)
    assert direct.connect_for("C1", endpoints) == [e for n, e in endpoints.items() if n != "C1"]


@pytest.mark.parametrize(("data", "problem"), [
    ({}, "[hosts]"),
    ({"hosts": {"a": {"couriers": COURIERS}}}, "[hosts.a] address"),
    ({"hosts": {"a": {"address": "h", "couriers": ["C1", "C9"]}}}, "'C9' is not a courier"),
    ({"hosts": {"a": {"address": "h", "couriers": COURIERS[:3]}}}, "C4 on no host"),
    ({"hosts": {"a": {"address": "h", "couriers": COURIERS}, "b": {"address": "g", "couriers": ["C1"]}}},
     "already on host 'a'"),
    ({"hosts": {"a": {"address": "h", "couriers": COURIERS, "router": "10.0.0.1:7447"}}}, "PROTOCOL/ADDRESS"),
    ({"hosts": {"a": {"address": "h", "couriers": COURIERS, "routr": "x"}}}, "[hosts.a] routr: unknown key"),
])  # fmt: skip
def test_a_bad_hosts_file_names_the_entry_and_the_rule(data, problem):
    with pytest.raises(InputError) as error:
        parse_hosts(data, COURIERS, "fleet.toml")
    assert "fleet.toml" in str(error.value) and problem in str(error.value)


def test_up_prints_each_hosts_router_and_process_lines(tmp_path):
    path = tmp_path / "hosts.toml"
    path.write_text(TWO_HOSTS)
    done = subprocess.run([sys.executable, "-m", "minifab.agents", "up", "minifactory", "--hosts", str(path),
                           "--print-commands", "--base-port", "17600", "--factory", "fab", "--workdir",
                           str(tmp_path / "run")], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "# host a (10.0.0.1): router, C1, C2"
    assert "# host b (10.0.0.2): router, C3, C4, monitor" in lines
    by_name = {line.split(": ", 1)[0]: line.split(": ", 1)[1] for line in lines if not line.startswith("#")}
    assert set(by_name) == {"a router", "a C1", "a C2", "b router", "b C3", "b C4", "b monitor"}
    assert "router --listen tcp/10.0.0.1:7447 --connect tcp/10.0.0.2:7447 --factory fab" in by_name["a router"]
    assert "--listen tcp/10.0.0.1:17600 --connect tcp/10.0.0.1:7447 --connect tcp/10.0.0.1:17601" in by_name["a C1"]
    assert "10.0.0.2" not in by_name["a C1"] and "--wait-go" not in by_name["a C1"]
    from minifab.agents.cli import build_parser
    from minifab.agents.options import spec_from

    argv = ["run", "minifactory", "--couriers", "4", "--duration", "5", "--hosts", str(path)]
    with pytest.raises(InputError, match="add --print-commands and run each host's lines on that host"):
        spec_from(build_parser(argv).parse_args(argv), seed=0)  # nothing would listen on another host's address


def test_clients_reach_each_other_through_one_router_started_in_process():
    port, = free_ports(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_router, args=(RouterSettings(listen=(endpoint,)), stop),
                              kwargs={"on_ready": lambda _: ready.set()}, daemon=True)
    thread.start()
    try:
        assert ready.wait(30)
        got = threading.Event()
        client = SessionSettings(mode="client", connect=(endpoint,))
        a, b = zenoh.open(build_config(client)), zenoh.open(build_config(client))
        try:
            subscriber = b.declare_subscriber("deploy/test", lambda sample: got.set())
            deadline = time.monotonic() + 20
            while not got.is_set() and time.monotonic() < deadline:
                a.put("deploy/test", b"x")  # again until b's subscription has reached the router
                got.wait(0.2)  # a retry period, not synchronisation: the loop ends on the event
            subscriber.undeclare()
        finally:
            a.close()
            b.close()
        assert got.is_set()
    finally:
        stop.set()
        thread.join(30)


def test_an_agent_alone_says_so_naming_the_endpoints_it_tried(tmp_path):
    listen, nobody = (f"tcp/127.0.0.1:{p}" for p in free_ports(2))
    cmd = [*agent_command(bundled_layout("minifactory"), "C1", ["C1", "C2"], "load", factory="lonely",
                          listen=[listen], connect=[nobody], db=tmp_path / "C1.db", record=tmp_path / "C1.jsonl",
                          t0=0.0), "--no-peer-warning", "1"]
    sup = Supervisor(workdir=tmp_path)
    try:
        agent = sup.add("C1", cmd, tmp_path / "C1.log").spawn()
        warned = agent.wait_event(lambda e: e["event"] in ("no_peer", "exited"), 60)
        assert warned["event"] == "no_peer", agent.log_tail()
        assert warned["tried"] == [nobody] and warned["missing"] == ["C2"] and warned["after_s"] == 1.0
        assert "no peer seen for 1 s" in agent.log_tail() and nobody in agent.log_tail()
        mark = agent.mark()  # the peer it tried to reach comes up: it says so too
        other = agent_command(bundled_layout("minifactory"), "C2", ["C1", "C2"], "unload", factory="lonely",
                              listen=[nobody], connect=[listen], db=tmp_path / "C2.db", record=tmp_path / "C2.jsonl",
                              t0=0.0)
        sup.add("C2", other, tmp_path / "C2.log").spawn()
        seen = agent.wait_event(lambda e: e["event"] in ("peer_seen", "exited"), 60, mark)
        assert seen["event"] == "peer_seen" and seen["alive"] == ["C2"], agent.log_tail()
        sup.stop(["C1", "C2"], grace=15)
    finally:
        sup.close()


def test_clients_with_certificates_meet_and_place_through_a_tls_router(tmp_path):
    pki = tmp_path / "pki"
    for argv in (["init", str(pki), "--factory", "tf"], ["issue", str(pki), "--router", "R1", "--courier", "n1,n2"]):
        made = subprocess.run([sys.executable, "-m", "minifab.agents", "pki", *argv], capture_output=True, text=True,
                              timeout=60, check=False)
        assert made.returncode == 0, made.stderr
    port, = free_ports(1)
    router = f"tls/127.0.0.1:{port}"
    sup = Supervisor(workdir=tmp_path)
    try:
        sup.add("R1", [sys.executable, "-m", "minifab.agents", "router", "--listen", router, "--tls", str(pki / "R1"),
                       "--factory", "tf"], tmp_path / "R1.log").spawn().wait_event(lambda e: e["event"] == "ready", 30)
        nodes = [sup.add(n, [sys.executable, "-m", "minifab.agents.commands.protocol_agent", "--factory", "tf",
                             "--id", n, "--roster", "n1,n2", "--areas", "A1", "--mode", "client", "--connect", router,
                             "--db", str(tmp_path / f"{n}.db"), "--tls", str(pki / n)], tmp_path / f"{n}.log").spawn()
                 for n in ("n1", "n2")]  # clients listen nowhere: everything goes through the router
        for node in nodes:
            assert node.wait_event(lambda e: e["event"] in ("mesh", "exited"), 60)["event"] == "mesh", node.log_tail()
        nodes[0].send("acquire t A1")
        assert nodes[0].wait_event(lambda e: e["event"] == "granted", 30)["areas"] == ["A1"]
    finally:
        sup.close()


def test_with_tls_each_hosts_router_line_carries_its_own_router_identity(tmp_path):
    from minifab.agents.runtime.launcher import FleetSpec, print_host_commands

    pki = tmp_path / "pki"
    made = subprocess.run([sys.executable, "-m", "minifab.agents", "pki", "init", str(pki), "--factory", "fab"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert made.returncode == 0, made.stderr
    plan = parse_hosts(tomllib.loads(TWO_HOSTS.replace('"tcp/', '"tls/')), COURIERS)
    spec = FleetSpec(layout=bundled_layout("minifactory"), couriers=4, factory="fab", workdir=tmp_path / "run",
                     ports=list(range(17600, 17605)), hosts=plan, tls=pki)
    lines: list[str] = []
    assert print_host_commands(spec, lines.append) == 0
    routers = {line.split(":", 1)[0]: line for line in lines if " router: " in line}
    assert routers["a router"].endswith(f"--factory fab --tls {pki / 'router-a'}")
    assert routers["b router"].endswith(f"--factory fab --tls {pki / 'router-b'}")
    assert (pki / "router-a").is_dir() and (pki / "C1").is_dir()
    c1 = next(line for line in lines if line.startswith("a C1: "))
    assert f"--tls {pki / 'C1'}" in c1 and "--listen tls/10.0.0.1:17600 --connect tls/10.0.0.1:7447" in c1
