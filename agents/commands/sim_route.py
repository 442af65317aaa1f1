"""`minifab sim-route FILE --from S --to S [--json OUT] [--plot OUT.png]`: one courier through the chain."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.planning.route_sim import DEFAULT_CONTROL_PERIOD, route_report, simulate_route
from minifab.agents.planning.routing import shortest_route
from minifab.layouts.loader import load_layout, resolve_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sim-route", help="simulate one courier along a route through a layout")
    parser.add_argument("file", help="layout TOML file")
    parser.add_argument("--from", dest="source", required=True, metavar="STATION")
    parser.add_argument("--to", dest="target", required=True, metavar="STATION")
    parser.add_argument("--json", metavar="OUT.json", help="write the run report as JSON")
    parser.add_argument("--plot", metavar="OUT.png", help="draw the run over the layout")
    parser.add_argument(
        "--control-period",
        type=float,
        default=DEFAULT_CONTROL_PERIOD,
        metavar="S",
        help=f"control period in seconds (default {DEFAULT_CONTROL_PERIOD})",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="time budget (default: 5 × the route's expected time, at least 5 s)",
    )
    parser.add_argument(
        "--stop-at-transitions",
        action="store_true",
        help="come to rest at every transition goal before handing over (never the default)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.control_period > 0 or (args.duration is not None and not args.duration > 0):
        raise InputError("sim-route: --control-period and --duration must be positive")
    layout = load_layout(resolve_layout(args.file))
    route = shortest_route(layout, args.source, args.target)
    chain_run = simulate_route(
        route, control_period=args.control_period, duration=args.duration, stop_at_transitions=args.stop_at_transitions
    )
    report = route_report(layout, route, chain_run)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    if args.plot:
        from minifab.agents.viz.layouts import plot_chain_run

        plot_chain_run(
            layout, chain_run, route.areas, args.plot, title=f"{layout.name}: {route.source.id} → {route.target.id}"
        )
    entered = ", ".join(f"{area} @ {t:.4f} s" for t, area in report["areas"])
    arrived = report["arrived_at"]
    print(f"areas entered: {entered}")
    print(
        f"modes {' → '.join(report['modes'])}; "
        + (f"arrived at {arrived:.4f} s" if arrived is not None else "did not arrive within the time budget")
    )
    print(
        f"max Υ(u) {report['max_upsilon']:.4f}, max ‖ẋ‖_V {report['max_velocity_norm']:.4f}, "
        f"min boundary margin {report['min_boundary_margin']:.6f}"
    )
    return 0 if arrived is not None else 1
