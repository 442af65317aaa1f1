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
import time
from typing import Any

from minifab.agents.errors import InputError
from minifab.protocol.keys import FactoryKeys, KeyNameError
from minifab.protocol.transport import decode_json_replies, open_client_session, query_blocking
from minifab.protocol.zenoh_config import SessionSettings, parse_endpoints


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("reservations", help="what every live agent of a factory holds and waits for")
    add_session_options(parser)
    parser.add_argument("--json", action="store_true", help="print the snapshots as JSON")
    parser.set_defaults(func=run)


def add_session_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--factory", required=True)
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the agents' answers")


def session_settings(args: argparse.Namespace) -> tuple[FactoryKeys, SessionSettings]:
    try:
        keys = FactoryKeys(args.factory)
    except KeyNameError as error:
        raise InputError(f"--factory: {error}") from None
    connect = parse_endpoints(args.connect, "--connect")
    if args.timeout <= 0:
        raise InputError(f"--timeout {args.timeout}: must be positive")
    return keys, SessionSettings(connect=connect, multicast_scouting=not connect)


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
