"""`minifab reservations --factory NAME`: what every live agent holds and waits for, asked of any peer.

Opens a short-lived Zenoh peer session (``--connect`` endpoints, or multicast scouting on a LAN when none are
given), lists the live agents from their liveliness tokens, and asks ``minifab/<f>/admin/fleet/*`` (each
reachable agent relays to every agent it reaches: Zenoh 1.x peers do not relay queries) and
``minifab/<f>/reservations/*`` directly. It retries for up to ``--timeout`` seconds until every live agent has
answered, since remote declarations reach a fresh session shortly after it connects.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from minifab.agents.monitor.reservations import collect
from minifab.agents.options import add_session_options, session_settings
from minifab.protocol.transport import open_client_session


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("reservations", help="what every live agent of a factory holds and waits for")
    add_session_options(parser)
    parser.add_argument("--json", action="store_true", help="print the snapshots as JSON")
    parser.set_defaults(func=run)


def _areas_text(entries: list[dict[str, Any]]) -> str:
    return "; ".join(f"{e.get('request_id')}: {','.join(e.get('areas', []))}" for e in entries) or "-"


def print_table(alive: set[str], snapshots: dict[str, dict[str, Any]]) -> None:
    names = sorted(alive | set(snapshots))
    print(f"{'agent':<12} {'live':<5} {'holds':<28} waits for")
    for name in names:
        snap = snapshots.get(name)
        live = "yes" if name in alive else "no"
        if snap is None:
            print(f"{name:<12} {live:<5} {'(no answer)':<28} -")
            continue
        holds = ",".join(snap.get("held", [])) or "-"
        waits = "; ".join(
            f"{w.get('request_id')}: {','.join(w.get('areas', []))}"
            + (f" (blocked by {','.join(w['blocked_by'])})" if w.get("blocked_by") else "")
            for w in snap.get("waiting", [])
        )
        print(f"{name:<12} {live:<5} {holds:<28} {waits or '-'}")
    # what the voters granted: shows the areas of dead couriers that stay blocked
    granted: dict[str, set[str]] = {}
    for snap in snapshots.values():
        for grant in snap.get("voter_grants", []):
            granted.setdefault(grant.get("courier", "?"), set()).update(grant.get("areas", []))
    dead = {c: a for c, a in granted.items() if c not in alive and a}
    for courier, areas in sorted(dead.items()):
        print(f"{courier:<12} {'no':<5} {','.join(sorted(areas)):<28} (votes still held for a courier not live)")


def run(args: argparse.Namespace) -> int:
    keys, settings = session_settings(args)
    session = open_client_session(settings)
    try:
        alive, snapshots = collect(session, keys, args.timeout)
    finally:
        session.close()
    if args.json:
        print(json.dumps({"factory": args.factory, "alive": sorted(alive), "agents": snapshots}, indent=2))
    elif not alive and not snapshots:
        print(f"no live agent of factory {args.factory!r} answered within {args.timeout} s")
    else:
        print_table(alive, snapshots)
    return 0 if snapshots else 1
