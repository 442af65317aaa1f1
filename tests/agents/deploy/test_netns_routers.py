"""Two "hosts" (Linux network namespaces) whose nodes reach each other only through `minifab router`s."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from minifab.agents.runtime.agent import agent_command
from minifab.agents.runtime.supervisor import Supervisor
from minifab.layouts.loader import bundled_layout

pytestmark = pytest.mark.integration

ROUTER_PORT = 7447


def router(hosts, name: str, listen: list[str], connect: list[str] = (), tls: Path | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "minifab.agents", "router", "--factory", "netfab"]
    cmd += [a for e in listen for a in ("--listen", e)] + [a for e in connect for a in ("--connect", e)]
    return hosts.run_in(name, [*cmd, *(["--tls", str(tls)] if tls else [])])


def protocol_agent(hosts, name: str, node: str, port: int, db: Path,
                   router: str = f"tcp/127.0.0.1:{ROUTER_PORT}", tls: Path | None = None) -> list[str]:
    scheme = "tls" if tls else "tcp"
    return hosts.run_in(name, [
        sys.executable, "-m", "minifab.agents.commands.protocol_agent", "--factory", "netfab", "--id", node,
        "--roster", "n1,n2", "--areas", "A1", "--listen", f"{scheme}/127.0.0.1:{port}",
        "--connect", router, "--db", str(db), *(["--tls", str(tls)] if tls else [])])  # fmt: skip


def three_hosts(hosts) -> None:
    """Hosts a and b, each linked only to a middle host m (which does not forward IP): a and b share no route."""
    for name in ("a", "m", "b"):
        hosts.add(name)
    hosts.link("a", "10.77.1.2/24", "m", "10.77.1.1/24")
    hosts.link("m", "10.77.2.1/24", "b", "10.77.2.2/24")
    assert not hosts.routes_to("a", "10.77.2.2")


def place_across(sup, n1, n2) -> None:
    """Both nodes see each other; n2 gets the area only after n1 released it."""
    for node in (n1, n2):
        node.wait_event(lambda e: e["event"] == "mesh", 60)
    n1.send("acquire t1 A1")
    assert n1.wait_event(lambda e: e["event"] == "granted", 30)["areas"] == ["A1"]
    mark = n2.mark()
    n2.send("acquire t2 A1")
    n1.send("release A1")
    released = n1.wait_event(lambda e: e["event"] == "releasing", 30)
    granted = n2.wait_event(lambda e: e["event"] == "granted", 30, mark)
    assert granted["areas"] == ["A1"]
    assert granted["t"] >= released["t"], "n2 got A1 only after n1 let it go (one monotonic clock)"


def test_two_peers_in_two_namespaces_place_through_a_chained_pair_of_routers(hosts, tmp_path):
    hosts.add("a")
    hosts.add("b")
    hosts.link("a", "10.77.3.1/24", "b", "10.77.3.2/24")
    sup = Supervisor(workdir=tmp_path)
    try:
        ra = sup.add("ra", router(hosts, "a", [f"tcp/127.0.0.1:{ROUTER_PORT}", f"tcp/10.77.3.1:{ROUTER_PORT}"]),
                     tmp_path / "ra.log").spawn()
        ready = ra.wait_event(lambda e: e["event"] == "ready", 30)
        assert ready["mode"] == "router" and f"tcp/10.77.3.1:{ROUTER_PORT}" in ready["listen"]
        rb = sup.add("rb", router(hosts, "b", [f"tcp/127.0.0.1:{ROUTER_PORT}"], [f"tcp/10.77.3.1:{ROUTER_PORT}"]),
                     tmp_path / "rb.log").spawn()
        rb.wait_event(lambda e: e["event"] == "ready", 30)
        ra.wait_event(lambda e: e["event"] == "link" and e["kind"] == "open" and e["whatami"] == "router", 30)
        n1 = sup.add("n1", protocol_agent(hosts, "a", "n1", 7501, tmp_path / "n1.db"), tmp_path / "n1.log").spawn()
        n2 = sup.add("n2", protocol_agent(hosts, "b", "n2", 7502, tmp_path / "n2.db"), tmp_path / "n2.log").spawn()
        # n1 and n2 listen on their own namespace's loopback only: neither can reach the other directly
        place_across(sup, n1, n2)
        for node in (n1, n2):
            node.send("quit")
        codes = sup.stop(["n1", "n2", "ra", "rb"], grace=15)
        assert codes == {"n1": 0, "n2": 0, "ra": 0, "rb": 0}, [sup[n].log_tail() for n in codes]
        assert rb.select(lambda e: e["event"] == "bye"), "the router stops cleanly on SIGTERM"
    finally:
        sup.close()


def test_one_router_with_a_subregion_per_host_joins_peers_of_two_hosts(hosts, tmp_path):
    three_hosts(hosts)
    sup = Supervisor(workdir=tmp_path)
    try:
        cmd = router(hosts, "m", [f"tcp/10.77.1.1:{ROUTER_PORT}", f"tcp/10.77.2.1:{ROUTER_PORT}"])
        cmd += ["--subregion-interface", hosts.iface("m", "a"), "--subregion-interface", hosts.iface("m", "b")]
        rm = sup.add("rm", cmd, tmp_path / "rm.log").spawn()
        assert rm.wait_event(lambda e: e["event"] == "ready", 30)["subregions"] == [hosts.iface("m", "a"),
                                                                                   hosts.iface("m", "b")]
        n1 = sup.add("n1", protocol_agent(hosts, "a", "n1", 7501, tmp_path / "n1.db", f"tcp/10.77.1.1:{ROUTER_PORT}"),
                     tmp_path / "n1.log").spawn()
        n2 = sup.add("n2", protocol_agent(hosts, "b", "n2", 7502, tmp_path / "n2.db", f"tcp/10.77.2.1:{ROUTER_PORT}"),
                     tmp_path / "n2.log").spawn()
        place_across(sup, n1, n2)
    finally:
        sup.close()


@pytest.mark.slow  # two courier agents and a router (~7 s); the warning itself is a default test on loopback
def test_peers_of_two_hosts_behind_one_stock_router_never_meet_and_each_says_so(hosts, tmp_path):
    """Zenoh 1.10: one router without subregions does not relay between peers that cannot reach each other; the
    agents do not wait silently (`--no-peer-warning`)."""
    three_hosts(hosts)
    sup = Supervisor(workdir=tmp_path)
    try:
        rm = sup.add("rm", router(hosts, "m", [f"tcp/10.77.1.1:{ROUTER_PORT}", f"tcp/10.77.2.1:{ROUTER_PORT}"]),
                     tmp_path / "rm.log").spawn()
        rm.wait_event(lambda e: e["event"] == "ready", 30)
        agents = {}
        for cid, host, start, address in (("C1", "a", "load", "10.77.1"), ("C2", "b", "unload", "10.77.2")):
            cmd = agent_command(bundled_layout("minifactory"), cid, ["C1", "C2"], start, factory="stock",
                                listen=[f"tcp/{address}.2:7600"], connect=[f"tcp/{address}.1:{ROUTER_PORT}"],
                                db=tmp_path / f"{cid}.db", record=tmp_path / f"{cid}.jsonl", t0=0.0)
            agents[cid] = sup.add(cid, hosts.run_in(host, [*cmd, "--no-peer-warning", "2"]),
                                  tmp_path / f"{cid}.log").spawn()
        for cid, address in (("C1", "10.77.1.1"), ("C2", "10.77.2.1")):
            warned = agents[cid].wait_event(lambda e: e["event"] in ("no_peer", "mesh", "exited"), 60)
            assert warned["event"] == "no_peer", agents[cid].log_tail()
            assert warned["tried"] == [f"tcp/{address}:{ROUTER_PORT}"]
        assert not any(a.select(lambda e: e["event"] in ("mesh", "placed")) for a in agents.values())
    finally:
        sup.close()


def test_without_root_the_namespace_tests_skip_saying_why(monkeypatch, request):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    with pytest.raises(pytest.skip.Exception, match="network namespaces: creating network namespaces needs root"):
        request.getfixturevalue("hosts")


def test_with_tls_the_chained_routers_and_peers_of_two_namespaces_hold_certificates_and_place(hosts, tmp_path):
    pki = tmp_path / "pki"
    for argv in (["init", str(pki), "--factory", "netfab"],
                 ["issue", str(pki), "--router", "ra", "--host", "10.77.3.1"],  # rb reaches ra at that address
                 ["issue", str(pki), "--router", "rb", "--courier", "n1,n2"]):
        made = subprocess.run([sys.executable, "-m", "minifab.agents", "pki", *argv], capture_output=True, text=True,
                              timeout=60, check=False)
        assert made.returncode == 0, made.stderr
    hosts.add("a")
    hosts.add("b")
    hosts.link("a", "10.77.3.1/24", "b", "10.77.3.2/24")
    local = f"tls/127.0.0.1:{ROUTER_PORT}"
    sup = Supervisor(workdir=tmp_path)
    try:
        ra = sup.add("ra", router(hosts, "a", [local, f"tls/10.77.3.1:{ROUTER_PORT}"], tls=pki / "ra"),
                     tmp_path / "ra.log").spawn()
        ra.wait_event(lambda e: e["event"] == "ready", 30)
        rb = sup.add("rb", router(hosts, "b", [local], [f"tls/10.77.3.1:{ROUTER_PORT}"], tls=pki / "rb"),
                     tmp_path / "rb.log").spawn()
        rb.wait_event(lambda e: e["event"] == "ready", 30)
        ra.wait_event(lambda e: e["event"] == "link" and e["kind"] == "open" and e["whatami"] == "router", 30)
        n1 = sup.add("n1", protocol_agent(hosts, "a", "n1", 7501, tmp_path / "n1.db", local, pki / "n1"),
                     tmp_path / "n1.log").spawn()
        n2 = sup.add("n2", protocol_agent(hosts, "b", "n2", 7502, tmp_path / "n2.db", local, pki / "n2"),
                     tmp_path / "n2.log").spawn()
        place_across(sup, n1, n2)
    finally:
        sup.close()
