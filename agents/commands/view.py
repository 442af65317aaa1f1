"""`minifab view --factory F --layout L --connect E ...` (live) or `minifab view FILE.jsonl` (replay): the
factory in the browser.

Serves a web page (aiohttp, docs/operator.md) on 127.0.0.1 (``--host`` to change) that draws the platen, the areas
(held ones tinted by courier, waited-for ones dashed), every courier's footprint, heading, trail and mission,
wait-for cycles, and a panel with missions per minute, acquire latency, loop overruns and the monitor's verdict (a
collision, area violation, overlap or stuck courier turns it red, naming the couriers). Live, it opens one Zenoh
session that only subscribes and queries; with recordings it replays them with play/pause, speed and a time
slider. ``/api/state`` is the fleet state as JSON for other tools.
"""

from __future__ import annotations

import argparse
import logging

from minifab.agents.errors import InputError
from minifab.agents.options import add_tls_options, add_zenoh_options, zenoh_options
from minifab.protocol.keys import KeyNameError, check_name
from minifab.protocol.zenoh_config import parse_endpoints

log = logging.getLogger("minifab.agents.commands.view")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("view", help="the factory (live, or a recording) in the browser")
    parser.add_argument("files", nargs="*", metavar="FILE.jsonl", help="replay these recordings (merged)")
    parser.add_argument("--factory", help="live: the factory's name (key prefix minifab/<factory>/)")
    parser.add_argument("--layout", metavar="FILE", help="layout file or bundled name (live: required; replay: "
                        "default the header's)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="live: an agent's endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; none: multicast)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="live: listen here too")
    add_zenoh_options(parser)
    add_tls_options(parser)
    parser.add_argument("--host", default="127.0.0.1", help="address the page listens on (default %(default)s)")
    parser.add_argument("--port", type=int, default=8765, help="port of the page (default %(default)d; 0: any)")
    parser.add_argument("--fps", type=float, default=20.0, help="frames per second sent (default %(default)g)")
    parser.add_argument("--speed", type=float, default=1.0, help="replay: run seconds per second (default 1)")
    parser.add_argument("--paused", action="store_true", help="replay: start paused")
    parser.add_argument("--duration", type=float, metavar="S", help="stop by itself after S seconds")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from minifab.agents.view.running import URL_PREFIX, serve

    if not 0 < args.fps <= 60:
        raise InputError(f"--fps {args.fps:g}: must be in (0, 60]")
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: must be 0-65535")
    if args.files:
        if args.factory or args.connect or args.listen or args.zenoh_config:
            raise InputError("give recordings (replay) or --factory/--connect (live), not both")
        from minifab.agents.view.sources import ReplayFeed
        from minifab.layouts.loader import resolve_layout

        layout = resolve_layout(args.layout) if args.layout else None
        feed = ReplayFeed(args.files, layout, playing=not args.paused, speed=args.speed)
    else:
        if not args.factory or not args.layout:
            raise InputError("live view: give --factory and --layout (or recordings to replay)")
        try:
            check_name(args.factory, "factory")
        except KeyNameError as error:
            raise InputError(f"--factory: {error}") from None
        from minifab.agents.view.sources import LiveFeed
        from minifab.layouts.loader import resolve_layout

        feed = LiveFeed(args.factory, resolve_layout(args.layout), listen=parse_endpoints(args.listen, "--listen"),
                        connect=parse_endpoints(args.connect, "--connect"), zenoh=zenoh_options(args))
    try:
        serve(feed, host=args.host, port=args.port, fps=args.fps, duration=args.duration,
              on_ready=lambda url: print(f"{URL_PREFIX}{url} (Ctrl-C stops)", flush=True))
    except OSError as error:  # the page's address: in use, or not this machine's
        raise InputError(f"--host {args.host} --port {args.port}: cannot listen there ({error.strerror or error})") \
            from None
    return 0
