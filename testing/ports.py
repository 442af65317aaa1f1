"""TCP ports for factories under test: each pytest-xdist worker draws from its own range, so parallel workers never
hand the same port to two factories, and every port is checked free on 127.0.0.1 before it is handed out."""

from __future__ import annotations

import itertools
import os
import threading

from minifab.protocol.zenoh_config import port_is_free

__all__ = ["BASE_PORT", "SPAN", "PortError", "factory_ports", "worker_index"]

#: First port of worker 0's range (below Linux's ephemeral range 32768-60999, where connections' own ports live).
BASE_PORT = 21000
#: Ports per worker range.
SPAN = 500

_lock = threading.Lock()
_cursor: dict[int, itertools.count] = {}


class PortError(RuntimeError):
    """No free port left in this worker's range."""


def worker_index(worker: str | None = None) -> int:
    """The pytest-xdist worker number (``gw3`` → 3); 0 outside xdist (``PYTEST_XDIST_WORKER`` unset)."""
    name = worker if worker is not None else os.environ.get("PYTEST_XDIST_WORKER", "")
    digits = name[2:] if name.startswith("gw") else ""
    return int(digits) % 20 if digits.isdigit() else 0


def factory_ports(count: int, worker: str | None = None) -> list[int]:
    """``count`` distinct ports from this worker's range [BASE_PORT + i·SPAN, BASE_PORT + (i+1)·SPAN), free now,
    taken round-robin (a port handed out is not handed out again for SPAN draws)."""
    index = worker_index(worker)
    low = BASE_PORT + index * SPAN
    ports: list[int] = []
    with _lock:
        cursor = _cursor.setdefault(index, itertools.count((os.getpid() * 7) % SPAN))
        for _ in range(SPAN):
            port = low + next(cursor) % SPAN
            if port not in ports and port_is_free(port):
                ports.append(port)
                if len(ports) == count:
                    return ports
    raise PortError(f"no {count} free TCP ports on 127.0.0.1 in {low}-{low + SPAN - 1} (pytest-xdist worker {index})")
