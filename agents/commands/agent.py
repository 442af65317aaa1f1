"""`minifab agent --layout FILE --id C1 --start STATION [...]`: one courier agent process (docs/agents.md)."""

from __future__ import annotations

import argparse
import math

from minifab.agents.errors import InputError
from minifab.agents.options import (
    add_cache_options,
    add_committee_options,
    add_tls_options,
    add_zenoh_options,
    cache_settings,
    protocol_choice,
    zenoh_options,
)
from minifab.agents.runtime.agent import AgentSettings, default_paths, roster_of, run_agent
from minifab.agents.runtime.defaults import DEFAULT_PLANT, PLANTS
from minifab.agents.runtime.peer_watch import DEFAULT_NO_PEER_WARNING
from minifab.layouts.loader import resolve_layout
from minifab.layouts.validation import read_toml_file
from minifab.protocol.keys import check_name
from minifab.protocol.zenoh_config import SessionSettings, parse_endpoints

__all__ = ["register", "run", "settings_from"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``minifab agent``."""
    parser = subparsers.add_parser("agent", help="run one courier agent (Zenoh peer, protocol node, 1 kHz loop)")
    parser.add_argument("--layout", required=True, metavar="FILE", help="layout TOML file")
    parser.add_argument("--id", required=True, dest="courier", help="this courier's id, e.g. C1")
    parser.add_argument("--start", metavar="STATION",
                        help="start station (or AREA@X,Y,THETA); ignored when the courier's persisted state exists")
    parser.add_argument("--roster", metavar="C1,C2,...", help="every courier of the factory (default: this one)")
    parser.add_argument("--factory", default="minifab", help="factory name, the key prefix minifab/<factory>/")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable, comma separated)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="peer endpoint to connect to (repeatable; Zenoh 1.x peers do not relay: list them all)")
    parser.add_argument("--multicast", action="store_true", help="turn multicast scouting on (a LAN without a list)")
    parser.add_argument("--no-gossip", action="store_true",
                        help="turn Zenoh's gossip scouting off: connect only to the --connect endpoints (test relays)")
    add_zenoh_options(parser)
    parser.add_argument("--no-peer-warning", type=float, default=DEFAULT_NO_PEER_WARNING, metavar="S",
                        help="after S seconds without any other roster member, say so on stderr and as a 'no_peer' "
                             "line naming the endpoints tried (default %(default)g; 0: never)")
    add_tls_options(parser, role="courier", name_from="courier")
    parser.add_argument("--db", metavar="PATH", help="SQLite file of the protocol state (default "
                        "minifab-state/<factory>/<id>.db); the courier's physical state is kept beside it")
    parser.add_argument("--record", metavar="FILE.jsonl", help="this agent's recording (default beside --db)")
    parser.add_argument("--t0", type=float, metavar="EPOCH", help="unix time of t = 0 of the run (default: now)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--missions", metavar="S1,S2,...", help="scripted missions: these stations in order")
    group.add_argument("--seed", type=int, metavar="K", help="random lifelong missions from seed K")
    parser.add_argument("--control-period", type=float, default=1e-3, metavar="S", help="default 0.001 (1 kHz)")
    parser.add_argument("--stop-on-eof", action="store_true", help="stop cleanly when stdin closes")
    parser.add_argument("--wait-go", action="store_true",
                        help="first start: once the start area is held, wait for a line 'go' on stdin (launchers "
                             "use it so that every courier holds its start area before any moves)")
    parser.add_argument("--stats-every", type=float, default=0.0, metavar="S",
                        help="print a stats line (control-loop counters) every S seconds")
    parser.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                        help="run the control thread SCHED_FIFO at this priority (1-99; needs CAP_SYS_NICE)")
    parser.add_argument("--plant", choices=PLANTS, default=DEFAULT_PLANT,
                        help="simulated plant: 'planar' (the planar-motor model: derating, quantised sensor, "
                             "observer; controllers certified on domains shrunk by its margin) or 'ideal' (ẍ = u); "
                             "default %(default)s")
    parser.add_argument("--plant-seed", type=int, default=0, metavar="K",
                        help="seed of the planar plant's sensor noise (with the courier id and incarnation)")
    parser.add_argument("--test-faults", action="store_true",
                        help="accept test-only faults as 'fault ...' lines on stdin (drive out of the held areas, "
                             "slow control loop; docs/testing.md); only the process that started the agent can send "
                             "them")
    parser.add_argument("--no-park", dest="park", action="store_false",
                        help="once its missions are done (or between random ones) the courier stays where it is "
                             "instead of driving to a parking station; it still steps aside for others")
    add_cache_options(parser)
    add_committee_options(parser, voters_help="; every agent of a factory must be given the same committee")
    parser.set_defaults(func=run)


def settings_from(args: argparse.Namespace) -> AgentSettings:
    """The agent's settings from its checked arguments (InputError naming the option otherwise)."""
    courier = check_name(args.courier, "--id")
    factory = check_name(args.factory, "--factory")
    layout = resolve_layout(args.layout)
    if not layout.exists():
        raise InputError(f"--layout {layout}: no such file")
    read_toml_file(layout, "layout")  # any bytes: a LayoutError naming the file and the rule, never a traceback
    if not (math.isfinite(args.control_period) and 1e-4 <= args.control_period <= 0.1):
        raise InputError(f"--control-period {args.control_period!r}: must be between 0.0001 and 0.1 s")
    if not 0 <= args.realtime <= 99:
        raise InputError(f"--realtime {args.realtime}: must be a SCHED_FIFO priority 1-99 (0: off)")
    if not (math.isfinite(args.no_peer_warning) and args.no_peer_warning >= 0):
        raise InputError(f"--no-peer-warning {args.no_peer_warning!r}: must be a number of seconds >= 0 (0: never)")
    listen = parse_endpoints(args.listen, "--listen")
    connect = parse_endpoints(args.connect, "--connect")
    db, record = default_paths(factory, courier, args.db, args.record)
    roster = roster_of(args.roster, courier)
    protocol = protocol_choice(args)
    protocol.committee(roster)  # an explicit voter outside the roster: refused now, naming it
    missions = None
    if args.missions is not None:
        missions = tuple(s.strip() for s in args.missions.split(",") if s.strip())
    return AgentSettings(
        layout=layout, courier=courier, roster=roster, start=args.start, db=db, protocol=protocol,
        record=record, factory=factory,
        session=SessionSettings(listen=listen, connect=connect, multicast_scouting=args.multicast,
                                gossip_scouting=not args.no_gossip, **zenoh_options(args)),
        t0=args.t0, missions=missions, seed=args.seed, dt=args.control_period, stop_on_eof=args.stop_on_eof,
        stats_every=args.stats_every, realtime=args.realtime, wait_go=args.wait_go, plant=args.plant,
        plant_seed=args.plant_seed, test_faults=args.test_faults, no_peer_warning=args.no_peer_warning,
        cache=cache_settings(args), park=args.park,
    )


def run(args: argparse.Namespace) -> int:
    """Run one courier agent until it is stopped."""
    return run_agent(settings_from(args))
