"""Round trip per router hop between two network-namespace "hosts" (docs/deployment.md, "Topologies"); needs root.

``python tests/agents/deploy/router_hops.py [N]``: for each topology, an echo session on host b answers a pinger
on host a (a 64-byte put and its echo, N round trips after 50 warm-up ones, one at a time) and prints the p50 and
p90 in ms, then one JSON line of all. The routers are `minifab router` processes; the namespaces are removed at the
end. Not a test: a measurement, run by hand (the figures in docs/deployment.md come from it).
"""

from __future__ import annotations

import importlib.util
import json
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

WARM_UP = 50
PAYLOAD = b"x" * 64


def _config(mode: str, listen: list[str], connect: list[str]) -> Any:
    import zenoh

    config = zenoh.Config()
    for key, value in (("mode", mode), ("listen/endpoints", listen), ("connect/endpoints", connect),
                       ("scouting/multicast/enabled", False)):
        config.insert_json5(key, json.dumps(value))
    return config


def echo(mode: str, listen: list[str], connect: list[str]) -> None:
    """Answer every ``rtt/ping`` on ``rtt/pong`` until stdin closes."""
    import zenoh

    session = zenoh.open(_config(mode, listen, connect))
    publisher = session.declare_publisher("rtt/pong")
    session.declare_subscriber("rtt/ping", lambda sample: publisher.put(sample.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()
    session.close()


def ping(mode: str, connect: list[str], count: int) -> dict[str, float]:
    """``count`` round trips, one at a time, after the echo first answers (and 50 warm-up ones)."""
    import zenoh

    session = zenoh.open(_config(mode, [], connect))
    got = threading.Event()
    session.declare_subscriber("rtt/pong", lambda sample: got.set())
    publisher = session.declare_publisher("rtt/ping")
    deadline = time.monotonic() + 30
    while not got.is_set():  # again until the echo's subscription has reached us
        if time.monotonic() > deadline:
            raise SystemExit("no echo within 30 s")
        publisher.put(PAYLOAD)
        got.wait(0.2)
    samples = []
    for i in range(count + WARM_UP):
        got.clear()
        start = time.perf_counter()
        publisher.put(PAYLOAD)
        if got.wait(2.0) and i >= WARM_UP:
            samples.append((time.perf_counter() - start) * 1e3)
    session.close()
    samples.sort()
    return {"n": len(samples), "p50_ms": round(statistics.median(samples), 3),
            "p90_ms": round(samples[int(0.9 * len(samples))], 3)}


def _hosts_module() -> Any:
    spec = importlib.util.spec_from_file_location("deploy_conftest", Path(__file__).with_name("conftest.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules["deploy_conftest"] = module
    spec.loader.exec_module(module)
    return module


def measure(count: int) -> dict[str, dict[str, float]]:
    """Every topology's round trip (direct, one router with subregions, clients, two and three routers chained)."""
    hosts_module = _hosts_module()
    me = [sys.executable, str(Path(__file__).resolve())]

    def router(h: Any, ns: str, listen: list[str], connect: list[str] = (), extra: list[str] = ()) -> Any:
        cmd = [sys.executable, "-m", "minifab.agents", "router", *[a for e in listen for a in ("--listen", e)],
               *[a for e in connect for a in ("--connect", e)], *extra]
        proc = subprocess.Popen(h.run_in(ns, cmd), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert '"ready"' in proc.stdout.readline()
        return proc

    def echo_on(h: Any, ns: str, mode: str, listen: list[str], connect: list[str]) -> Any:
        proc = subprocess.Popen(h.run_in(ns, [*me, "echo", mode, json.dumps(listen), json.dumps(connect)]),
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        return proc

    def ping_from(h: Any, ns: str, mode: str, connect: list[str]) -> dict[str, float]:
        done = subprocess.run(h.run_in(ns, [*me, "ping", mode, json.dumps(connect), str(count)]),
                              capture_output=True, text=True, timeout=600, check=True)
        return json.loads(done.stdout.strip().splitlines()[-1])

    def two(h: Any) -> None:
        h.add("a")
        h.add("b")
        h.link("a", "10.77.3.1/24", "b", "10.77.3.2/24")

    def three(h: Any) -> None:
        for name in "amb":
            h.add(name)
        h.link("a", "10.77.1.2/24", "m", "10.77.1.1/24")
        h.link("m", "10.77.2.1/24", "b", "10.77.2.2/24")

    middle = ["tcp/10.77.1.1:7447", "tcp/10.77.2.1:7447"]
    local = ["tcp/127.0.0.1:7447"]

    def direct(h: Any, procs: list) -> dict[str, float]:
        two(h)
        procs.append(echo_on(h, "b", "peer", ["tcp/10.77.3.2:7500"], []))
        return ping_from(h, "a", "peer", ["tcp/10.77.3.2:7500"])

    def one_router_subregions(h: Any, procs: list) -> dict[str, float]:
        three(h)
        procs.append(router(h, "m", middle, extra=["--subregion-interface", h.iface("m", "a"),
                                                   "--subregion-interface", h.iface("m", "b")]))
        procs.append(echo_on(h, "b", "peer", ["tcp/127.0.0.1:7500"], ["tcp/10.77.2.1:7447"]))
        return ping_from(h, "a", "peer", ["tcp/10.77.1.1:7447"])

    def clients_one_router(h: Any, procs: list) -> dict[str, float]:
        three(h)
        procs.append(router(h, "m", middle))
        procs.append(echo_on(h, "b", "client", [], ["tcp/10.77.2.1:7447"]))
        return ping_from(h, "a", "client", ["tcp/10.77.1.1:7447"])

    def two_routers_chained(h: Any, procs: list) -> dict[str, float]:
        two(h)
        procs.append(router(h, "a", [*local, "tcp/10.77.3.1:7447"]))
        procs.append(router(h, "b", local, ["tcp/10.77.3.1:7447"]))
        procs.append(echo_on(h, "b", "peer", ["tcp/127.0.0.1:7500"], local))
        return ping_from(h, "a", "peer", local)

    def three_routers_chained(h: Any, procs: list) -> dict[str, float]:
        three(h)
        procs.append(router(h, "m", middle))
        procs.append(router(h, "a", local, ["tcp/10.77.1.1:7447"]))
        procs.append(router(h, "b", local, ["tcp/10.77.2.1:7447"]))
        procs.append(echo_on(h, "b", "peer", ["tcp/127.0.0.1:7500"], local))
        return ping_from(h, "a", "peer", local)

    cases: dict[str, Callable[[Any, list], dict[str, float]]] = {
        "direct (0 routers)": direct, "one router, subregions (1)": one_router_subregions,
        "clients, one router (1)": clients_one_router, "two routers chained (2)": two_routers_chained,
        "three routers chained (3)": three_routers_chained}
    results = {}
    for index, (name, build) in enumerate(cases.items()):
        h = hosts_module.Hosts(prefix=f"rh{index}")
        procs: list = []
        try:
            results[name] = build(h, procs)
        finally:
            for proc in procs:
                proc.terminate()
            for proc in procs:
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    proc.kill()
            h.remove()
        print(f"{name:30} p50 {results[name]['p50_ms']:.3f} ms  p90 {results[name]['p90_ms']:.3f} ms", flush=True)
    return results


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "echo":
        echo(sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4]))
    elif len(sys.argv) > 1 and sys.argv[1] == "ping":
        print(json.dumps(ping(sys.argv[2], json.loads(sys.argv[3]), int(sys.argv[4]))))
    else:
        print(json.dumps(measure(int(sys.argv[1]) if len(sys.argv) > 1 else 1000)))
