"""`minifab monitor --factory NAME --layout FILE [--listen E] [--connect E] [--json OUT]`: the live monitor process.

Subscribes to the factory's telemetry (agents/monitor_live.py), prints a progress line every ``--progress``
seconds, and on SIGINT/SIGTERM (or after ``--duration``) closes its Zenoh session, writes the summary JSON and
exits 0 if the run was clean so far, 1 if a violation was seen.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import signal

from minifab.agents.errors import InputError
from minifab.agents.monitor.auditor import AuditGeometry, Auditor, load_audit_layout
from minifab.agents.monitor.live import DEFAULT_REORDER_WINDOW, LiveMonitor, monitor_settings
from minifab.agents.monitor.report import print_summary, write_summary
from minifab.agents.options import add_check_options, add_tls_options, add_zenoh_options, settings_from, zenoh_options
from minifab.layouts.loader import resolve_layout
from minifab.protocol.keys import check_name
from minifab.protocol.zenoh_config import parse_endpoints


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("monitor", help="live monitor of a running factory (Zenoh telemetry)")
    parser.add_argument("--factory", required=True, help="factory name (key prefix minifab/<factory>/)")
    parser.add_argument("--layout", required=True, metavar="FILE", help="layout file of the run")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on, e.g. tcp/127.0.0.1:7450 (repeatable, comma separated)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to connect to (repeatable); with any endpoint, multicast scouting is off")
    parser.add_argument("--json", metavar="OUT.json", help="write the summary JSON here on exit")
    add_zenoh_options(parser)
    add_tls_options(parser)
    add_check_options(parser)
    parser.add_argument("--progress", type=float, default=1.0, metavar="S",
                        help="seconds between progress lines (default %(default)g)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop by itself after S seconds")
    parser.add_argument("--reorder-window", type=float, default=DEFAULT_REORDER_WINDOW, metavar="S",
                        help="how long records wait to be put back in t order (default %(default)g)")
    parser.set_defaults(func=run)


async def monitor(args: argparse.Namespace) -> dict:
    layout = load_audit_layout(resolve_layout(args.layout))
    auditor = Auditor(AuditGeometry.from_layout(layout), settings_from(args))
    settings = monitor_settings(parse_endpoints(args.listen, "--listen"), parse_endpoints(args.connect, "--connect"))
    zenoh = zenoh_options(args)
    settings = dataclasses.replace(settings, **zenoh, multicast_scouting=settings.multicast_scouting
                                   and zenoh["config_file"] is None)
    live = LiveMonitor(args.factory, auditor, settings, reorder_window=args.reorder_window,
                       progress=lambda line: print(line, flush=True), progress_period=args.progress)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    try:
        return await live.run(stop, args.duration)
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(signum)


def run(args: argparse.Namespace) -> int:
    check_name(args.factory, "factory")
    if args.progress <= 0 or (args.duration is not None and args.duration <= 0):
        raise InputError("--progress and --duration must be positive numbers of seconds")
    summary = asyncio.run(monitor(args))
    print_summary(summary)
    write_summary(summary, args.json)
    print(f"monitor {args.factory}: stopped, {'clean' if summary['clean'] else 'NOT clean'}", flush=True)
    return 0 if summary["clean"] else 1
