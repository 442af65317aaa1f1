"""`minifab route FILE --from STATION --to STATION [--json]`: the area sequence with each transition goal."""

from __future__ import annotations

import argparse
import json

from minifab.agents.planning.routing import routes, shortest_route
from minifab.layouts.loader import load_layout, resolve_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("route", help="fastest route between two stations of a layout")
    parser.add_argument("file", help="layout TOML file")
    parser.add_argument("--from", dest="source", required=True, metavar="STATION")
    parser.add_argument("--to", dest="target", required=True, metavar="STATION")
    parser.add_argument("--json", action="store_true", help="print the route as JSON")
    parser.add_argument(
        "--alternatives",
        type=int,
        default=0,
        metavar="K",
        help="also list up to K next-fastest routes (for re-routing)",
    )
    parser.add_argument(
        "--avoid", action="append", default=[], metavar="AREA", help="route around this area (repeatable)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    layout = load_layout(resolve_layout(args.file))
    best = shortest_route(layout, args.source, args.target, avoid=args.avoid)
    others = routes(layout, args.source, args.target, k=1 + args.alternatives, avoid=args.avoid)[1:]
    if args.json:
        out = best.as_dict()
        if args.alternatives:
            out["alternatives"] = [r.as_dict() for r in others]
        print(json.dumps(out, indent=2, ensure_ascii=False))
        return 0
    for rank, route in enumerate([best, *others]):
        head = "route" if rank == 0 else f"alternative {rank}"
        print(f"{head}: {' → '.join(route.areas)} (expected {route.expected_time:.3f} s)")
        for t in route.transitions:
            g = t.goal
            print(f"  {t.source} → {t.target} at goal ({g[0]:.4f}, {g[1]:.4f}, {g[2]:.4f})")
        p = route.target.pose
        print(f"  arrive at {route.target.id} ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) in {route.target.area}")
    return 0
