"""Running the live view: in the foreground until a signal (`serve`), or as a child process of `minifab up`, `run`
and `demo` (`ViewProcess`), connected to the fleet's agents (`fleet_with_known_endpoints`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["URL_PREFIX", "ViewProcess", "fleet_with_known_endpoints", "serve", "start_fleet_view", "view_command"]

log = logging.getLogger("minifab.agents.view.running")

#: The line `minifab view` prints when it serves: this prefix, then the URL.
URL_PREFIX = "minifab view: serving "


def serve(feed: Any, *, host: str, port: int, fps: float, duration: float | None = None,
          on_ready: Callable[[str], None] | None = None) -> None:
    """Serve ``feed`` until SIGINT/SIGTERM (or ``duration`` seconds); ``on_ready(url)`` once it listens."""
    from minifab.agents.view.server import ViewServer

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        if duration is not None:
            loop.call_later(duration, stop.set)
        server = ViewServer(feed, host=host, port=port, fps=fps)
        try:
            await server.serve(stop, on_ready)
        finally:
            for signum in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(Exception):
                    loop.remove_signal_handler(signum)

    asyncio.run(main())


def fleet_with_known_endpoints(spec: Any) -> Any:
    """The launcher's `FleetSpec` with its factory name and ports fixed now, so a view can be told them."""
    from minifab.protocol.zenoh_config import free_ports

    factory = spec.factory or f"run{os.getpid()}x{int(time.time() * 1000) % 10**8}"
    ports = list(spec.ports) if spec.ports else free_ports(spec.couriers + 1)
    return dataclasses.replace(spec, factory=factory, ports=ports)


def view_command(*, factory: str, layout: str | Path, connect: Sequence[str], host: str = "127.0.0.1",
                 port: int = 0, extra: Sequence[str] = ()) -> list[str]:
    """The command line of a `minifab view` process for a running factory."""
    cmd = [sys.executable, "-m", "minifab.agents", "view", "--factory", factory, "--layout", str(layout),
           "--host", host, "--port", str(port), *extra]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    return cmd


class ViewProcess:
    """A `minifab view` child process: `start` returns its URL once it serves; `stop` ends it (SIGTERM)."""

    def __init__(self, cmd: Sequence[str], log_path: Path | None = None) -> None:
        self.cmd = list(cmd)
        self.log_path = log_path
        self.popen: subprocess.Popen[str] | None = None
        self.url: str | None = None
        self._lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()

    def _read(self) -> None:
        assert self.popen is not None and self.popen.stdout is not None
        for line in self.popen.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def start(self, timeout: float = 60.0) -> str:
        """Spawn and wait (at most ``timeout`` s) for the URL line; RuntimeError if it exits or times out."""
        stderr = self.log_path.open("ab") if self.log_path is not None else None  # no log file: the terminal
        try:
            self.popen = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                          stderr=stderr, text=True, start_new_session=True)
        finally:
            if self.log_path is not None:
                stderr.close()
        threading.Thread(target=self._read, daemon=True, name="read-view").start()
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                self.stop()
                raise RuntimeError(f"the view did not start within {timeout:g} s") from None
            if line is None:
                from minifab.agents.errors import InputError

                raise InputError(f"--view: the view exited with status {self.popen.wait()} before it served"
                                 + (f" (log {self.log_path})" if self.log_path else ""))
            if line.startswith(URL_PREFIX):
                self.url = line[len(URL_PREFIX):].split()[0]
                return self.url

    def stop(self, grace: float = 10.0) -> int | None:
        """SIGTERM, wait ``grace`` s, SIGKILL if still running; the exit status."""
        popen = self.popen
        if popen is None:
            return None
        if popen.poll() is None:
            popen.terminate()
            try:
                popen.wait(grace)
            except subprocess.TimeoutExpired:
                popen.kill()
                popen.wait(grace)
        return popen.returncode


def start_fleet_view(spec: Any, *, host: str, port: int, log_path: Path | None = None,
                     timeout: float = 60.0) -> ViewProcess:
    """Start a `minifab view` process on the launcher's fleet ``spec`` (factory and ports fixed, see
    `fleet_with_known_endpoints`), connected to every courier's endpoint; it serves once this returns."""
    tls = getattr(spec, "tls", None)  # the factory PKI folder: the view gets the viewer identity "view"
    scheme = "tcp" if tls is None else "tls"
    agents = [f"{scheme}/{spec.host}:{p}" for p in list(spec.ports)[: spec.couriers]]
    extra: list[str] = []
    if tls is not None:
        from minifab.agents.pki.authority import ensure_identities
        from minifab.agents.planning.missions import courier_ids

        ids = list(spec.ids) if spec.ids else courier_ids(spec.couriers)  # the launcher's names, issued first
        roles = {**dict.fromkeys(ids, "courier"), "monitor": "viewer", "view": "viewer"}
        folders = ensure_identities(tls, roles, {name: [spec.host] for name in roles})
        extra = ["--tls", str(folders["view"])]
    from minifab.agents.options import zenoh_argv

    extra += zenoh_argv(getattr(spec, "zenoh_config", None), getattr(spec, "mode", None))  # as every process's
    if getattr(spec, "mode", None) == "client":
        agents = []  # clients listen nowhere: the view reaches them through the router of its --zenoh-config
    process = ViewProcess(view_command(factory=spec.factory, layout=spec.layout, connect=agents, host=host,
                                       port=port, extra=extra), log_path)
    process.start(timeout)
    return process
