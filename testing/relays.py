"""Network partitions without root: local TCP relays the test process owns between every pair of couriers.

With relays, courier i does not connect to courier j's endpoint ``tcp/127.0.0.1:L_j`` but to a relay of its own,
``tcp/127.0.0.1:P_ij``, which forwards the bytes to L_j. Cutting a link closes its open connections (both ways) and
refuses new ones until it is healed; Zenoh then sees the peer go (its lease ends, its liveliness token goes away)
and keeps retrying the endpoint, exactly as across a broken cable. A partition cuts every link between two groups,
in both directions (i → j and j → i). The test process's own session and the monitor connect to the agents
directly, so telemetry keeps flowing (Zenoh 1.x peers do not route for other peers, so they are no bypass). Zenoh's
gossip scouting must be off for the couriers (``minifab agent --no-gossip``), else a courier learns the others' real
endpoints and connects around the relays.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Iterable

__all__ = ["BUFFER", "Link", "Relays"]

#: Bytes read at once from one side of a relayed connection.
BUFFER = 65536


class Link:
    """A relay from ``tcp/127.0.0.1:port`` to ``127.0.0.1:target``; `cut` and `heal` it."""

    def __init__(self, port: int, target: int, name: str = "") -> None:
        self.port = port
        self.target = target
        self.name = name or f"{port}->{target}"
        self.open = True
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._server = socket.create_server(("127.0.0.1", port), reuse_port=False)
        self._closed = False
        threading.Thread(target=self._accept, daemon=True, name=f"relay-{self.name}").start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            with self._lock:
                refuse = not self.open or self._closed
            if refuse:
                conn.close()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target), timeout=5.0)
                upstream.settimeout(None)
            except OSError:
                conn.close()
                continue
            with self._lock:
                self._pairs.append((conn, upstream))
            for a, b in ((conn, upstream), (upstream, conn)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True, name=f"relay-{self.name}").start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(BUFFER):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for s in (source, sink):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def _drop(self) -> None:
        with self._lock:
            pairs, self._pairs = self._pairs, []
        for pair in pairs:
            for s in pair:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                s.close()

    def cut(self) -> None:
        """Close the open connections and refuse new ones."""
        with self._lock:
            self.open = False
        self._drop()

    def heal(self) -> None:
        """Accept connections again (the peers reconnect on their own)."""
        with self._lock:
            self.open = True

    def close(self) -> None:
        """Stop listening and close everything."""
        with self._lock:
            self._closed = True
            self.open = False
        with contextlib.suppress(OSError):
            self._server.shutdown(socket.SHUT_RDWR)
        self._server.close()
        self._drop()


class Relays:
    """One `Link` per ordered pair of couriers: ``links[(i, j)]`` carries i's connection to j."""

    def __init__(self, listen: dict[str, int], ports: Iterable[int]) -> None:
        self.listen = dict(listen)
        free = iter(ports)
        self.links: dict[tuple[str, str], Link] = {}
        try:
            for i in self.listen:
                for j, target in self.listen.items():
                    if i != j:
                        self.links[(i, j)] = Link(next(free), target, f"{i}->{j}")
        except BaseException:
            self.close()
            raise

    @staticmethod
    def count(couriers: int) -> int:
        """Ports needed for ``couriers`` couriers."""
        return couriers * (couriers - 1)

    def connect(self, courier: str) -> list[str]:
        """The endpoints ``courier`` connects to: its relays to every other courier."""
        return [f"tcp/127.0.0.1:{link.port}" for (i, _), link in self.links.items() if i == courier]

    def partition(self, group: Iterable[str], other: Iterable[str]) -> None:
        """Cut every link between ``group`` and ``other``, both ways."""
        group, other = set(group), set(other)
        for (i, j), link in self.links.items():
            if (i in group and j in other) or (i in other and j in group):
                link.cut()

    def heal(self) -> None:
        """Heal every link."""
        for link in self.links.values():
            link.heal()

    def cut_links(self) -> list[tuple[str, str]]:
        """The ordered pairs whose link is cut now."""
        return sorted(pair for pair, link in self.links.items() if not link.open)

    def close(self) -> None:
        """Close every link."""
        for link in self.links.values():
            link.close()
