"""Reading a factory's reservations over Zenoh: which agents are alive and every node's snapshot.

Used by `minifab reservations` and `minifab release`.
"""

from __future__ import annotations

import time
from typing import Any

from minifab.protocol.keys import FactoryKeys
from minifab.protocol.transport import decode_json_replies, query_blocking


def live_agents(session: Any, keys: FactoryKeys, timeout: float) -> set[str]:
    """Agents whose liveliness token is present now."""
    names = set()
    for reply in session.liveliness().get(keys.alive_all(), timeout=timeout):
        if reply.ok is not None:
            node = keys.node_of_alive(str(reply.ok.key_expr))
            if node:
                names.add(node)
    return names


def collect(session: Any, keys: FactoryKeys, timeout: float) -> tuple[set[str], dict[str, dict[str, Any]]]:
    """(live agents, snapshot per agent), retrying until every live agent answered or ``timeout`` passed."""
    deadline = time.monotonic() + timeout
    snapshots: dict[str, dict[str, Any]] = {}
    alive: set[str] = set()
    while True:
        step = max(0.2, min(1.0, deadline - time.monotonic()))
        alive |= live_agents(session, keys, step)
        replies = query_blocking(session, keys.fleet_all(), timeout=step + 0.5)
        replies += query_blocking(session, keys.reservations_all(), timeout=step)
        for snap in decode_json_replies(replies):
            if isinstance(snap.get("node"), str):
                snapshots[snap["node"]] = snap
        # Alive: tokens this session sees, every agent that answered, and the live peers they report.
        alive |= set(snapshots)
        for snap in snapshots.values():
            alive |= {p for p in snap.get("alive_peers", []) if isinstance(p, str)}
        if (alive and alive <= set(snapshots)) or time.monotonic() >= deadline:
            return alive, snapshots
