"""Argument groups shared by several `minifab` commands; each turns parsed arguments into a library value."""

from __future__ import annotations

import argparse
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.monitor.auditor import AuditSettings
from minifab.agents.runtime.agent import DEFAULT_PLANT, PLANTS
from minifab.agents.runtime.launcher import DEFAULT_REALTIME, FleetSpec
from minifab.layouts.loader import resolve_layout
from minifab.protocol.keys import FactoryKeys, KeyNameError
from minifab.protocol.zenoh_config import SessionSettings, parse_endpoints


def add_check_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by `audit` and `monitor`."""
    defaults = AuditSettings()
    parser.add_argument("--stuck-bound", type=float, default=defaults.stuck_bound, metavar="S",
                        help=f"seconds on a mission without moving before a courier counts as stuck "
                             f"(default {defaults.stuck_bound:g})")
    parser.add_argument("--sync-window", type=float, default=defaults.sync_window, metavar="S",
                        help="states of two couriers at most this far apart in t are checked for collision "
                             f"(default {defaults.sync_window:g})")


def settings_from(args: argparse.Namespace) -> AuditSettings:
    for name in ("stuck_bound", "sync_window"):
        value = getattr(args, name)
        if not value > 0:
            raise InputError(f"--{name.replace('_', '-')} {value!r}: must be a positive number of seconds")
    return AuditSettings(stuck_bound=args.stuck_bound, sync_window=args.sync_window)


def add_fleet_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--factory", default="", help="factory name (default: a fresh one per run)")
    parser.add_argument("--workdir", metavar="DIR", help="folder for the agents' databases, recordings and logs "
                        "(default: a new temporary folder)")
    parser.add_argument("--host", default="127.0.0.1", help="address the processes listen on (default loopback)")
    parser.add_argument("--base-port", type=int, metavar="P",
                        help="ports P, P+1, ... (couriers, then the monitor); default: free ports")
    parser.add_argument("--realtime", type=int, default=DEFAULT_REALTIME, metavar="PRIO",
                        help="SCHED_FIFO priority of the agents' control threads (default %(default)d; 0: normal "
                             "scheduling; without CAP_SYS_NICE the agents fall back to normal scheduling)")
    add_plant_options(parser)


def add_plant_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", choices=PLANTS, default=DEFAULT_PLANT,
                        help="the agents' simulated plant: 'planar' (planar-motor model, controllers certified on "
                             "domains shrunk by its margin) or 'ideal' (ẍ = u); default %(default)s")
    parser.add_argument("--plant-seed", type=int, default=0, metavar="K", help="seed of the planar plant's noise")


def spec_from(args: argparse.Namespace, *, seed: int | None) -> FleetSpec:
    if args.couriers < 1:
        raise InputError(f"--couriers {args.couriers}: must be at least 1")
    if not 0 <= args.realtime <= 99:
        raise InputError(f"--realtime {args.realtime}: must be a SCHED_FIFO priority 1-99 (0: off)")
    ports = None
    if args.base_port is not None:
        if not 1024 <= args.base_port <= 65535 - args.couriers - 1:
            raise InputError(f"--base-port {args.base_port}: must leave {args.couriers + 1} ports below 65536")
        ports = list(range(args.base_port, args.base_port + args.couriers + 1))
    return FleetSpec(layout=resolve_layout(args.layout), couriers=args.couriers, factory=args.factory,
                     workdir=Path(args.workdir) if args.workdir else None, seed=seed, host=args.host, ports=ports,
                     realtime=args.realtime, plant=args.plant, plant_seed=args.plant_seed)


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
