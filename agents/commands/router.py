"""`minifab router --listen E [--connect E] [--factory F] [--subregion-interface IF]`: a Zenoh router process.

Run by the eclipse-zenoh package itself (`agents.runtime.router`; no ``zenohd`` exists for this platform). Prints a
JSON ``ready`` line with its endpoints, a ``link`` line per node that connects or leaves, and runs until SIGTERM or
Ctrl-C. The topologies that work across hosts are in docs/deployment.md ("Topologies").
"""

from __future__ import annotations

import argparse
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.options import add_tls_options


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("router", help="run a Zenoh router (hosts reach each other through routers)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", required=True,
                        help="endpoint to listen on, e.g. tcp/10.0.0.5:7447 (repeatable, comma separated; "
                             "tcp/0.0.0.0:7447 listens on every interface: only when asked)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to connect to (a router per host, chained; repeatable)")
    parser.add_argument("--factory", help="the factory this router serves (named in its lines; with --tls, whose "
                        "access control it enforces on the links it terminates)")
    parser.add_argument("--subregion-interface", action="append", default=[], metavar="IFACE", dest="subregions",
                        help="the nodes reached through network interface IFACE form one subregion (repeat per "
                             "host: one router between hosts that reach each other only through it)")
    parser.add_argument("--zenoh-config", metavar="FILE", dest="zenoh_config",
                        help="Zenoh JSON5 configuration merged under the router's own settings (its mode, listen, "
                             "connect and scouting win)")
    add_tls_options(parser, role="router")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from minifab.agents.options import tls_options
    from minifab.agents.runtime.router import RouterSettings, run_router
    from minifab.protocol.keys import KeyNameError, check_name
    from minifab.protocol.zenoh_config import load_zenoh_file, parse_endpoints

    listen = parse_endpoints(args.listen, "--listen")
    if not listen:
        raise InputError("--listen: give at least one endpoint, e.g. tcp/10.0.0.5:7447")
    connect = parse_endpoints(args.connect, "--connect")
    factory = None
    if args.factory is not None:
        try:
            factory = check_name(args.factory, "--factory")
        except KeyNameError as error:
            raise InputError(str(error)) from None
    for name in args.subregions:
        if not name or "/" in name or len(name) > 15:
            raise InputError(f"--subregion-interface {name!r}: must be a network interface name (e.g. eth1)")
    config = Path(args.zenoh_config) if args.zenoh_config else None
    if config is not None:
        load_zenoh_file(config)  # a bad file: one line naming it, exit 2
    settings = RouterSettings(listen=listen, connect=connect, factory=factory,
                              subregion_interfaces=tuple(args.subregions), zenoh_config=config,
                              tls=tls_options(args).get("tls"))
    return run_router(settings)
