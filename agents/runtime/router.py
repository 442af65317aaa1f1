"""`minifab router`: a Zenoh router run by the eclipse-zenoh package itself (docs/deployment.md, "Routers").

No ``zenohd`` binary exists for this platform; a session opened in ``router`` mode with a ``listen`` list and
multicast scouting off is a working router. Since Zenoh 1.10 one router does not relay between *peers* that cannot
reach each other, so the topologies that work across hosts are: a router per host, chained (each host's peers and
clients connect to their host's router, the routers to each other or to a middle router); or one router whose
``gateway.south`` puts each host in its own subregion (`subregion_gateway`, ``--subregion-interface``); or
clients. The process prints JSON lines like the agents' (``ready`` with its endpoints, ``link`` when a node
connects or leaves, ``bye``) and runs until SIGTERM or Ctrl-C.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from minifab.protocol.transport import open_session
from minifab.protocol.zenoh_config import SessionSettings

if TYPE_CHECKING:
    from minifab.protocol.tls import TlsSession

__all__ = ["RouterSettings", "router_command", "run_router", "subregion_gateway"]


@dataclass(frozen=True)
class RouterSettings:
    """One router: where it listens, which routers it connects to, the factory it serves (for its lines)."""

    listen: tuple[str, ...]
    connect: tuple[str, ...] = ()
    factory: str | None = None
    subregion_interfaces: tuple[str, ...] = ()  # each: the nodes reached through it form one subregion
    zenoh_config: Path | None = None
    extra: dict[str, object] = field(default_factory=dict)  # further Zenoh keys
    tls: TlsSession | None = None  # mutual TLS with a router identity and the factory's access control (`--tls`)

    def session(self) -> SessionSettings:
        """The router's `SessionSettings` (router mode, multicast scouting off)."""
        extra = dict(self.extra)
        if self.subregion_interfaces:
            extra["gateway"] = subregion_gateway(self.subregion_interfaces)
        return SessionSettings(listen=self.listen, connect=self.connect, mode="router", multicast_scouting=False,
                               config_file=self.zenoh_config, extra=extra, tls=self.tls)


def subregion_gateway(interfaces: Sequence[str]) -> dict[str, Any]:
    """``gateway`` of a router that puts the nodes behind each of ``interfaces`` in its own subregion (and every
    other node in one more): the one-router topology between hosts that reach each other only through it."""
    south: list[dict[str, Any]] = [{"filters": [{"interfaces": [name]}]} for name in interfaces]
    return {"south": [*south, {}]}


def emit(event: str, **fields: Any) -> None:
    """One JSON line on stdout (``event``, ``t`` = ``time.monotonic()``, as `minifab protocol-agent`'s)."""
    sys.stdout.write(json.dumps({"event": event, "t": round(time.monotonic(), 6), **fields}) + "\n")
    sys.stdout.flush()


def _link_fields(session: zenoh.Session, event: Any) -> dict[str, Any]:
    """What a transport event says about the node: its id, kind, and where its link comes from."""
    transport = event.transport
    zid = str(transport.zid)
    remote = [str(link.dst) for link in session.info.links() if str(link.zid) == zid]
    return {"kind": "open" if "put" in str(event.kind).lower() else "closed", "zid": zid,
            "whatami": str(transport.whatami).lower(), "remote": remote}


def run_router(settings: RouterSettings, stop: threading.Event | None = None,
               on_ready: Callable[[zenoh.Session], None] | None = None) -> int:
    """Open the router, print ``ready``, print a ``link`` line per node that connects or leaves, until ``stop``
    (or SIGTERM/SIGINT when run in the main thread); then close it and print ``bye``."""
    stop = stop or threading.Event()
    session = open_session(settings.session())
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGTERM, signal.SIGINT):
            previous[signum] = signal.signal(signum, lambda *_: stop.set())
    listener = session.info.declare_transport_events_listener(
        lambda event: emit("link", **_link_fields(session, event)))
    try:
        emit("ready", mode="router", zid=str(session.info.zid()), listen=list(settings.listen),
             connect=list(settings.connect), factory=settings.factory,
             subregions=list(settings.subregion_interfaces))
        if on_ready is not None:
            on_ready(session)
        while not stop.wait(1.0):  # wakes each second so a signal's handler is seen promptly
            pass
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        with contextlib.suppress(Exception):  # closing anyway
            listener.undeclare()
        session.close()
        emit("bye", mode="router")
    return 0


def router_command(listen: Sequence[str], connect: Sequence[str] = (), *, factory: str | None = None,
                   subregion_interfaces: Sequence[str] = (), tls: str | Path | None = None,
                   python: str = sys.executable) -> list[str]:
    """The command line of one router process (`minifab router`); ``tls``: its identity folder."""
    cmd = [python, "-m", "minifab.agents", "router"]
    for endpoint in listen:
        cmd += ["--listen", endpoint]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    if factory:
        cmd += ["--factory", factory]
    for name in subregion_interfaces:
        cmd += ["--subregion-interface", name]
    if tls is not None:
        cmd += ["--tls", str(tls)]
    return cmd
