"""The Zenoh ``access_control`` of one factory, generated from its identities and their roles (pure).

Subjects are certificate common names (mutual TLS, `minifab.protocol.tls`); the default is deny, and the rules
below name what each role may send *into* the node that holds them (ingress; egress to a factory identity is
allowed). Zenoh enforces the rules only at the node that holds them, so every session of the factory holds them
for its own ingress, and every router for the links it terminates (docs/deployment.md).

===========  ==================================================================================================
role         may send (``P`` = ``minifab/<factory>``)
===========  ==================================================================================================
courier C    ``put`` only on its own sender keys: ``P/proto/to/*/from/C``, ``P/proto/all/from/C``,
             ``P/telemetry/C``; its own queryables ``P/reservations/C``, ``P/admin/fleet/C``,
             ``P/admin/force-release/C``; its own liveliness tokens ``P/alive/C`` and ``P/identity/C/*``;
             subscriptions to its inbox
             and to broadcasts; snapshot queries (``P/reservations/*``, ``P/admin/fleet/*``) and their replies
operator     queries of snapshots and of ``P/admin/force-release/*`` (the only role that may), telemetry
             subscriptions, liveliness queries
viewer       read-only: telemetry subscriptions, snapshot queries, liveliness queries
router       everything under ``P`` (routers are part of the trusted base)
===========  ==================================================================================================
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from minifab.protocol.keys import FactoryKeys

__all__ = ["MESSAGES", "access_control"]

#: Every message kind Zenoh 1.10's access control knows.
MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)
_LIVELINESS_READ = ("declare_liveliness_subscriber", "liveliness_query")


def _rule(rule_id: str, messages: Iterable[str], keys: Iterable[str], flow: str = "ingress") -> dict[str, Any]:
    return {"id": rule_id, "messages": list(messages), "flows": [flow], "permission": "allow",
            "key_exprs": list(keys)}


def access_control(factory: str, identities: Mapping[str, str], couriers: Iterable[str] = ()) -> dict[str, Any]:
    """The ``access_control`` section for ``factory``: ``identities`` maps common names to roles; ``couriers``
    (e.g. a roster) are couriers too."""
    keys = FactoryKeys(factory)
    p = keys.prefix
    roles = dict(identities)
    for courier in couriers:
        roles.setdefault(courier, "courier")
    snapshots = [keys.reservations_all(), keys.fleet_all()]
    replies = [keys.reservations_all(), keys.fleet_all(), f"{p}/admin/force-release/*"]
    telemetry = [f"{p}/telemetry/**"]
    alive = [keys.alive_all(), f"{p}/identity/**"]  # membership and the duplicate-id claims
    rules = [
        _rule("egress", MESSAGES, [p, f"{p}/**"], flow="egress"),
        _rule("member-liveliness", _LIVELINESS_READ, alive),
        _rule("member-replies", ["reply"], replies),
        _rule("read-snapshots", ["query"], snapshots),
        _rule("read-telemetry", ["declare_subscriber"], telemetry),
        _rule("operator-force-release", ["query"], [f"{p}/admin/force-release/*"]),
        _rule("router-all", MESSAGES, [p, f"{p}/**"]),
    ]
    subjects = []
    policies = []
    shared = {
        "courier": ["egress", "member-liveliness", "member-replies", "read-snapshots"],
        "operator": ["egress", "member-liveliness", "read-snapshots", "read-telemetry", "operator-force-release"],
        "viewer": ["egress", "member-liveliness", "read-snapshots", "read-telemetry"],
        "router": ["egress", "router-all"],
    }
    for name, role in sorted(roles.items()):
        subject = f"subject:{name}"
        subjects.append({"id": subject, "cert_common_names": [name]})
        own: list[str] = []
        if role == "courier":
            own = [f"put:{name}", f"declare:{name}"]
            rules.append(_rule(f"put:{name}", ["put"], [
                f"{p}/proto/to/*/from/{name}", keys.broadcast(name), keys.telemetry(name)]))
            rules.append(_rule(f"declare:{name}", ["declare_subscriber"], [keys.inbox(name), keys.broadcasts()]))
            rules.append(_rule(f"serve:{name}", ["declare_queryable"], [
                keys.reservations(name), keys.fleet(name), keys.force_release(name)]))
            rules.append(_rule(f"token:{name}", ["liveliness_token"], [keys.alive(name), f"{p}/identity/{name}/*"]))
            own += [f"serve:{name}", f"token:{name}"]
        policies.append({"id": f"policy:{name}", "rules": shared.get(role, []) + own, "subjects": [subject]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
