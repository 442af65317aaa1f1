"""Zenoh key expressions of the reservation protocol, all under ``minifab/<factory>/``.

=============================================  ==========================================================
``minifab/<f>/proto/to/<dest>/from/<sender>``  a protocol message for one peer (directed)
``minifab/<f>/proto/all/from/<sender>``        a protocol message for every roster peer (broadcast)
``minifab/<f>/alive/<node>``                   liveliness token of a running node (membership, not safety)
``minifab/<f>/identity/<node>/<claim>``        liveliness token: one process claims id <node> (duplicate check)
``minifab/<f>/reservations/<node>``            queryable: that node's ``snapshot()`` as JSON
``minifab/<f>/admin/fleet/<node>``             queryable: snapshots of every node reachable from <node>
``minifab/<f>/admin/force-release/<node>``     query to <node>: force-release the courier in the payload
``minifab/<f>/telemetry/<courier>``            reserved for the agents layer (courier telemetry)
=============================================  ==========================================================

The sender's id is part of the key (``.../from/<sender>``): a node subscribes to ``proto/to/<me>/from/*``
and ``proto/all/from/*``, and the transport hands the sender taken from the key to the node, which checks it
against the sender named inside the message. Names are single key chunks: non-empty, none of ``* $ / # ?``,
no whitespace.
"""

from __future__ import annotations

from dataclasses import dataclass

from minifab.protocol.errors import ProtocolError

__all__ = ["FORBIDDEN", "ROOT", "FactoryKeys", "KeyNameError", "check_name"]

ROOT = "minifab"
FORBIDDEN = frozenset("*$/#?")


class KeyNameError(ProtocolError):
    """A factory or node name that cannot be one chunk of a key expression."""


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it can be one key chunk; raise `KeyNameError` naming the rule broken otherwise."""
    if not isinstance(name, str) or name == "":
        raise KeyNameError(f"{what} {name!r}: must be a non-empty string")
    bad = sorted({ch for ch in name if ch in FORBIDDEN or ch.isspace()})
    if bad:
        raise KeyNameError(f"{what} {name!r}: must not contain {' '.join(repr(ch) for ch in bad)}")
    return name


@dataclass(frozen=True)
class FactoryKeys:
    """Every key expression of one factory."""

    factory: str

    def __post_init__(self) -> None:
        check_name(self.factory, "factory")

    @property
    def prefix(self) -> str:
        """The root of every key of this factory: ``minifab/<factory>``."""
        return f"{ROOT}/{self.factory}"

    # protocol traffic
    def directed(self, dest: str, sender: str) -> str:
        """The key of a protocol message from ``sender`` to ``dest``."""
        return f"{self.prefix}/proto/to/{check_name(dest, 'node')}/from/{check_name(sender, 'node')}"

    def broadcast(self, sender: str) -> str:
        """The key of a protocol message from ``sender`` to every node."""
        return f"{self.prefix}/proto/all/from/{check_name(sender, 'node')}"

    def inbox(self, node: str) -> str:
        """What ``node`` subscribes to for messages addressed to it."""
        return f"{self.prefix}/proto/to/{check_name(node, 'node')}/from/*"

    def broadcasts(self) -> str:
        """What every node subscribes to for broadcast protocol messages."""
        return f"{self.prefix}/proto/all/from/*"

    def sender_of(self, key: str) -> str | None:
        """The sender chunk of a protocol key of this factory, or None if ``key`` is not one."""
        parts = str(key).split("/")
        prefix = self.prefix.split("/")
        if parts[: len(prefix)] != prefix or len(parts) < len(prefix) + 3:
            return None
        rest = parts[len(prefix) :]
        if rest[:2] == ["proto", "all"] and len(rest) == 4 and rest[2] == "from":
            return rest[3] or None
        if rest[:2] == ["proto", "to"] and len(rest) == 5 and rest[3] == "from":
            return rest[4] or None
        return None

    # membership
    def alive(self, node: str) -> str:
        """The liveliness token of ``node``."""
        return f"{self.prefix}/alive/{check_name(node, 'node')}"

    def identity(self, node: str, claim: str) -> str:
        """The token by which one process claims the id ``node`` (``claim``: unique to that process)."""
        return f"{self.prefix}/identity/{check_name(node, 'node')}/{check_name(claim, 'claim')}"

    def identities(self, node: str) -> str:
        """Every process's claim of the id ``node``."""
        return f"{self.prefix}/identity/{check_name(node, 'node')}/*"

    def claim_of(self, key: str) -> str | None:
        """The claim chunk of an identity token key of this factory, or None if ``key`` is not one."""
        parts = str(key).split("/")
        prefix = self.prefix.split("/")
        if parts[: len(prefix)] != prefix or len(parts) != len(prefix) + 3 or parts[len(prefix)] != "identity":
            return None
        return parts[-1] or None

    def alive_all(self) -> str:
        """Every node's liveliness token."""
        return f"{self.prefix}/alive/*"

    def node_of_alive(self, key: str) -> str | None:
        """The node of a liveliness key of this factory, or None if ``key`` is not one."""
        head = f"{self.prefix}/alive/"
        key = str(key)
        node = key[len(head) :] if key.startswith(head) else ""
        return node if node and "/" not in node else None

    # introspection and operator commands
    def reservations(self, node: str) -> str:
        """Queryable of ``node``'s reservation snapshot."""
        return f"{self.prefix}/reservations/{check_name(node, 'node')}"

    def reservations_all(self) -> str:
        """Every node's reservation snapshot."""
        return f"{self.prefix}/reservations/*"

    def fleet(self, node: str) -> str:
        """Queryable of ``node`` that relays every reachable node's snapshot."""
        return f"{self.prefix}/admin/fleet/{check_name(node, 'node')}"

    def fleet_all(self) -> str:
        """Every node's fleet relay."""
        return f"{self.prefix}/admin/fleet/*"

    def force_release(self, node: str) -> str:
        """Queryable of ``node`` for operator force-releases (payload: ``{"courier": ID}``)."""
        return f"{self.prefix}/admin/force-release/{check_name(node, 'node')}"

    def last_chunk(self, key: str) -> str:
        """The last ``/`` chunk of ``key`` (a node id, for keys that end with one)."""
        return str(key).rsplit("/", 1)[-1]

    # reserved for the agents layer
    def telemetry(self, courier: str) -> str:
        """The key of ``courier``'s telemetry (reserved for the agents layer)."""
        return f"{self.prefix}/telemetry/{check_name(courier, 'courier')}"
