"""The no-peer warning of an agent (`minifab agent --no-peer-warning S`, docs/deployment.md).

An agent whose session sees no other roster member's liveliness token for ``S`` seconds says so, on stderr and as
a ``no_peer`` event line naming the endpoints it tried to reach, instead of waiting silently (a factory split
across hosts behind a single stock Zenoh 1.10 router never meets, and Zenoh logs nothing). When a peer appears
after a warning, a ``peer_seen`` line follows; a later lonely spell warns again.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from pathlib import Path

from minifab.protocol.zenoh_config import SessionSettings

__all__ = ["DEFAULT_NO_PEER_WARNING", "PeerWatch", "tried_text"]

#: Seconds without any peer before an agent warns (`--no-peer-warning`).
DEFAULT_NO_PEER_WARNING = 10.0

log = logging.getLogger("minifab.agents.runtime.peer_watch")


def tried_text(session: SessionSettings) -> tuple[list[str], str]:
    """(the endpoints the session connects to, a sentence saying what it tried to reach)."""
    connect = list(session.connect)
    parts = []
    if connect:
        parts.append(f"connecting to {', '.join(connect)}")
    if session.listen:
        parts.append(f"listening on {', '.join(session.listen)}")
    if session.config_file is not None:
        parts.append(f"with the endpoints of --zenoh-config {Path(session.config_file)}")
    if session.multicast_scouting:
        parts.append("multicast scouting")
    if not parts:
        parts.append("no endpoint at all (no --connect, --listen, --zenoh-config or --multicast)")
    return connect, "; ".join(parts)


class PeerWatch:
    """Warns once per spell of ``after`` seconds without any peer; `changed` is called on every peer change."""

    def __init__(self, after: float, alone: Callable[[], bool], warn: Callable[[], None],
                 recovered: Callable[[], None]) -> None:
        self.after = after
        self.alone = alone
        self.warn = warn
        self.recovered = recovered
        self._changed = asyncio.Event()

    def changed(self) -> None:
        """A peer came or went (from the loop thread)."""
        self._changed.set()

    async def run(self) -> None:
        """Until cancelled: wait for a spell of ``after`` s alone, warn, wait for a peer, report it, repeat."""
        if self.after <= 0:
            return
        while True:
            while not self.alone():
                self._changed.clear()
                await self._changed.wait()
            self._changed.clear()
            try:  # alone now: warn unless a change comes within `after` seconds
                await asyncio.wait_for(self._changed.wait(), self.after)
                continue  # something changed: look again
            except TimeoutError:
                if not self.alone():
                    continue
            self.warn()
            while self.alone():
                self._changed.clear()
                await self._changed.wait()
            self.recovered()
