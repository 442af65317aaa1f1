"""`minifab bench route`: a route through the L-corridor chained at speed vs stopping at each transition goal.

Both runs start at rest at the first station and end when the courier has settled at the last one (the simulator's
settling rule); the figures are simulated arrival times, plus the wall time each simulation took.
"""

from __future__ import annotations

import argparse
import time

from minifab.agents.planning.route_sim import DEFAULT_CONTROL_PERIOD, simulate_route
from minifab.agents.planning.routing import shortest_route
from minifab.agents.targets import Target, add_check_option, exit_status, report
from minifab.layouts.loader import bundled_layout, load_layout, resolve_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("route", help="chained route without stops vs stopping at every transition goal")
    parser.add_argument("--layout", default=None, metavar="FILE", help="layout file (default: the L-corridor)")
    parser.add_argument("--from", dest="source", default="load", metavar="STATION")
    parser.add_argument("--to", dest="target", default="unload", metavar="STATION")
    parser.add_argument("--control-period", type=float, default=DEFAULT_CONTROL_PERIOD, metavar="S")
    add_check_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    layout = load_layout(resolve_layout(args.layout) if args.layout else bundled_layout("l-corridor"))
    route = shortest_route(layout, args.source, args.target)
    print(
        f"{layout.name}: {route.source.id} → {route.target.id} through {' → '.join(route.areas)}, "
        f"control period {args.control_period:g} s"
    )
    results = {}
    for label, stop in (("no intermediate stops", False), ("stop at each transition goal", True)):
        start = time.perf_counter()
        chain_run = simulate_route(route, control_period=args.control_period, stop_at_transitions=stop)
        wall = time.perf_counter() - start
        results[stop] = chain_run.arrived_at
        entered = ", ".join(f"{route.areas[leg]} @ {t:.4f} s" for t, leg in chain_run.handovers)
        arrival = f"{chain_run.arrived_at:.4f} s" if chain_run.arrived_at is not None else "did not arrive"
        print(f"  {label:30s} arrived at {arrival} (areas entered: {entered}; wall {wall:.2f} s)")
    arrived = [Target(f"{label} arrives at {route.target.id}", "arrived" if results[stop] is not None else
                      "did not arrive", results[stop] is not None)
               for label, stop in (("chained at speed", False), ("stopping at each transition goal", True))]
    if results[False] is None or results[True] is None:
        print("  a run did not arrive: no comparison")
        report(arrived)
        return 1
    gain = results[True] - results[False]
    print(f"  chaining at speed is {gain:.4f} s faster ({100 * gain / results[True]:.1f} % of the stopping run)")
    checks = [*arrived, Target("chaining at speed arrives before stopping at each transition goal",
                               f"{results[False]:.4f} s vs {results[True]:.4f} s", gain > 0)]
    report(checks)
    return exit_status(checks, args.check)
