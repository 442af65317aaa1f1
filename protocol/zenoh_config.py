"""Build the `zenoh.Config` of one protocol session (peer, client or router mode).

Two set-ups (see docs/transport.md):

* tests and benchmarks: explicit endpoints, ``listen = [tcp/127.0.0.1:P_i]`` and ``connect`` = every other
  peer's endpoint, multicast scouting off. Zenoh 1.x peers do not relay for other peers, so the mesh must be
  full; a peer keeps retrying the endpoints it cannot reach yet (fast back-off), so processes may start in any
  order and a restarted peer is reconnected.
* a real LAN or several hosts: ``listen`` on the host's own address, ``connect`` to the other hosts' peers or to
  routers (docs/deployment.md), or multicast scouting on (and gossip).

Nothing listens on every interface unless asked: a session without ``listen`` endpoints listens nowhere (Zenoh's own
default for a peer is ``tcp/[::]:0``). A Zenoh JSON5 file (``config_file``, ``--zenoh-config``) lies *under* the
settings: every key `build_config` sets wins over the file's, except that an empty ``listen``/``connect`` leaves the
file's endpoints in place.
"""

from __future__ import annotations

import json
import random
import re
import socket
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from minifab.protocol.errors import ProtocolError
from minifab.protocol.tls import TlsSession, check_tls_endpoints, session_entries

__all__ = [
    "ENDPOINT",
    "EndpointError",
    "SessionSettings",
    "ZenohConfigError",
    "build_config",
    "check_endpoint",
    "ephemeral_port_range",
    "file_mode",
    "free_ports",
    "load_zenoh_file",
    "loopback_endpoint",
    "loopback_mesh",
    "parse_endpoints",
    "port_is_free",
]

ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/\S+$")


class EndpointError(ProtocolError):
    """An endpoint string Zenoh cannot use."""


class ZenohConfigError(ProtocolError):
    """A Zenoh configuration file (``--zenoh-config``) that cannot be read or that Zenoh rejects."""


#: The session modes a command may ask for (``router`` is `minifab router`'s own).
MODES = ("peer", "client", "router")


def load_zenoh_file(path: str | Path) -> zenoh.Config:
    """The `zenoh.Config` of the JSON5 file ``path``; `ZenohConfigError` naming the file and the problem otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ZenohConfigError(f"--zenoh-config {path}: no such file")
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as error:
        raise ZenohConfigError(f"--zenoh-config {path}: {_zenoh_problem(error)}") from None
    mode = json.loads(config.get_json("mode"))
    if mode is not None and mode not in MODES:
        raise ZenohConfigError(f"--zenoh-config {path}: mode {mode!r}: must be one of {', '.join(MODES)}")
    return config


def file_mode(path: str | Path | None) -> str | None:
    """The ``mode`` a Zenoh JSON5 file sets; None without a file or when it sets none (Zenoh's default: peer)."""
    if path is None:
        return None
    mode = json.loads(load_zenoh_file(path).get_json("mode"))
    return None if mode is None else str(mode)


def _zenoh_problem(error: zenoh.ZError) -> str:
    """Zenoh's message without the Rust source location it appends (``... at /path/lib.rs:1484.``)."""
    text = " ".join(line.strip() for line in str(error).splitlines() if line.strip())
    text = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", text)
    serde = re.search(r'msg: "(.*)", location: Some\(Location \{ line: (\d+), column: (\d+)', text)
    if serde:
        return f"line {serde[2]}, column {serde[3]}: {serde[1]}"
    return text or repr(error)


def check_endpoint(endpoint: str, where: str = "endpoint") -> str:
    """``endpoint`` if it looks like ``PROTOCOL/ADDRESS`` Zenoh accepts; `EndpointError` otherwise."""
    if not ENDPOINT.match(endpoint):
        raise EndpointError(
            f"{where} {endpoint!r}: must look like PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447 "
            "(protocol one of tcp, udp, tls, quic, unixsock-stream, ws)"
        )
    return endpoint


@dataclass(frozen=True)
class SessionSettings:
    """What varies between the test and the LAN set-ups; everything else keeps Zenoh's defaults."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    retry_init_ms: int = 50
    retry_max_ms: int = 1000
    lease_ms: int | None = None
    extra: dict[str, object] = field(default_factory=dict)
    config_file: Path | None = None  # a Zenoh JSON5 file the settings are merged over (`--zenoh-config`)
    tls: TlsSession | None = None  # mutual TLS and the factory's access control (`--tls DIR`)

    def __post_init__(self) -> None:
        for endpoint in (*self.listen, *self.connect):
            check_endpoint(endpoint)
        if self.tls is not None:
            check_tls_endpoints((*self.listen, *self.connect), self.tls.identity.allow_plain)
        if self.mode not in MODES:
            raise EndpointError(f"mode {self.mode!r}: must be one of {', '.join(MODES)}")


def build_config(settings: SessionSettings) -> zenoh.Config:
    """The `zenoh.Config` for ``settings`` (over ``settings.config_file`` if given; `ZenohConfigError` if bad)."""
    config = load_zenoh_file(settings.config_file) if settings.config_file is not None else zenoh.Config()

    def put(key: str, value: object) -> None:
        config.insert_json5(key, json.dumps(value))

    put("mode", settings.mode)
    if settings.listen:
        put("listen/endpoints", list(settings.listen))
    elif config.get_json("listen/endpoints") == _DEFAULT_LISTEN:
        put("listen/endpoints", [])  # not Zenoh's default tcp/[::]:0: nothing listens on every interface unasked
    if settings.connect or settings.config_file is None:
        put("connect/endpoints", list(settings.connect))
    # Keep retrying unreachable peers (they may start later or restart), with a short back-off.
    put("connect/timeout_ms", {"router": -1, "peer": -1, "client": 0})
    put("connect/exit_on_failure", {"router": False, "peer": False, "client": True})
    put(
        "connect/retry",
        {
            "period_init_ms": settings.retry_init_ms,
            "period_max_ms": settings.retry_max_ms,
            "period_increase_factor": 2,
        },
    )
    put("scouting/multicast/enabled", settings.multicast_scouting)
    put("scouting/gossip/enabled", settings.gossip_scouting)
    if settings.lease_ms is not None:
        put("transport/link/tx/lease", settings.lease_ms)
    if settings.tls is not None:
        for key, value in session_entries(settings.tls).items():
            put(key, value)
    for key, value in settings.extra.items():
        put(key, value)
    return config


#: Zenoh's default ``listen/endpoints`` (every interface), as `zenoh.Config.get_json` spells it.
_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")


def loopback_endpoint(port: int) -> str:
    """The TCP endpoint of ``port`` on 127.0.0.1."""
    return f"tcp/127.0.0.1:{port}"


def loopback_mesh(ports: Sequence[int], index: int) -> SessionSettings:
    """Test set-up of peer ``index`` of a full mesh on 127.0.0.1 (multicast scouting off)."""
    return SessionSettings(
        listen=(loopback_endpoint(ports[index]),),
        connect=tuple(loopback_endpoint(p) for i, p in enumerate(ports) if i != index),
    )


#: Where Linux keeps the range it draws the local port of an outgoing connection (and of a bind to port 0) from.
EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: The lowest port `free_ports` hands out (below are well-known and registered services).
LOWEST_LISTEN_PORT = 10000


def ephemeral_port_range(path: Path = EPHEMERAL_RANGE_FILE) -> tuple[int, int]:
    """The kernel's ephemeral port range (Linux's default 32768–60999 where it cannot be read)."""
    try:
        low, high = (int(part) for part in path.read_text().split())
    except (OSError, ValueError):
        return 32768, 60999
    return low, high


def free_ports(count: int, *, rng: random.Random | None = None) -> list[int]:
    """``count`` distinct TCP ports free on 127.0.0.1 now, for listeners started a moment later.

    They are drawn outside the kernel's ephemeral range, so no outgoing connection (whose local port comes from
    that range, e.g. a peer's connect retry) can take one before its listener binds it; a bind to port 0 would
    draw from that very range. Each is checked by binding it; a port in use is skipped. Where the ephemeral range
    leaves no room, falls back to ports the kernel picks."""
    low, high = ephemeral_port_range()
    outside = [*range(LOWEST_LISTEN_PORT, min(low, 65536)), *range(max(high + 1, LOWEST_LISTEN_PORT), 65536)]
    if len(outside) < 16 * count:
        return _kernel_picked_ports(count)
    rng = rng or random.SystemRandom()
    chosen: list[int] = []
    for port in rng.sample(outside, min(len(outside), 64 * count)):
        if port_is_free(port):
            chosen.append(port)
            if len(chosen) == count:
                return chosen
    return _kernel_picked_ports(count)


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a TCP socket can bind ``host:port`` now (bound, then released at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _kernel_picked_ports(count: int) -> list[int]:
    """``count`` ports the kernel picks (bound to port 0 together, then released)."""
    sockets: list[socket.socket] = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            sockets.append(s)
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def parse_endpoints(values: Iterable[str] | None, where: str) -> tuple[str, ...]:
    """Endpoints from CLI values (each may hold several, comma separated)."""
    out: list[str] = []
    for value in values or ():
        for part in value.split(","):
            part = part.strip()
            if part:
                out.append(check_endpoint(part, where))
    return tuple(out)
