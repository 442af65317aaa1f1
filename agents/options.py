"""Argument groups shared by several `minifab` commands; each turns parsed arguments into a library value."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from minifab.agents.errors import InputError
from minifab.agents.runtime.defaults import DEFAULT_PLANT, DEFAULT_REALTIME, PLANTS
from minifab.protocol.keys import FactoryKeys, KeyNameError
from minifab.protocol.zenoh_config import SessionSettings, parse_endpoints

if TYPE_CHECKING:  # the heavy modules load when a command runs, not for --help
    from minifab.agents.monitor.auditor import AuditSettings
    from minifab.agents.runtime.launcher import FleetSpec


def add_check_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by `audit` and `monitor`."""
    from minifab.agents.monitor.auditor import AuditSettings

    defaults = AuditSettings()
    parser.add_argument("--stuck-bound", type=float, default=defaults.stuck_bound, metavar="S",
                        help=f"seconds on a mission without moving before a courier counts as stuck "
                             f"(default {defaults.stuck_bound:g})")
    parser.add_argument("--sync-window", type=float, default=defaults.sync_window, metavar="S",
                        help="states of two couriers at most this far apart in t are checked for collision "
                             f"(default {defaults.sync_window:g})")


def settings_from(args: argparse.Namespace) -> AuditSettings:
    from minifab.agents.monitor.auditor import AuditSettings

    for name in ("stuck_bound", "sync_window"):
        value = getattr(args, name)
        if not value > 0:
            raise InputError(f"--{name.replace('_', '-')} {value!r}: must be a positive number of seconds")
    return AuditSettings(stuck_bound=args.stuck_bound, sync_window=args.sync_window)


def add_fleet_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--factory", default="", help="factory name (default: a fresh one per run)")
    parser.add_argument("--workdir", metavar="DIR", help="folder for the agents' databases, recordings and logs "
                        "(default: a new temporary folder, whose scratch files are removed at the end)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary run folder's scratch files (stores, "
                        "logs, the agents' own recordings)")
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
    """The `FleetSpec` of `up`/`run`'s arguments (checked)."""
    from minifab.agents.runtime.launcher import FleetSpec
    from minifab.layouts.loader import resolve_layout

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


def add_view_options(parser: argparse.ArgumentParser) -> None:
    """``--view`` (serve the live view of the run and print its URL), ``--view-port``, ``--view-host``."""
    parser.add_argument("--view", action="store_true", help="serve the live view (`minifab view`) of the run in the "
                        "browser and print its URL")
    parser.add_argument("--view-port", type=int, default=8765, metavar="P",
                        help="port of the live view (default %(default)d; 0: any free port)")
    parser.add_argument("--view-host", default="127.0.0.1", metavar="H",
                        help="address the live view listens on (default %(default)s)")


def start_view(args: argparse.Namespace, spec: FleetSpec, log_dir: Path | None = None):
    """With ``--view``: (the spec with its factory and ports fixed, the started view process); else (spec, None)."""
    if not getattr(args, "view", False):
        return spec, None
    if not 0 <= args.view_port <= 65535:
        raise InputError(f"--view-port {args.view_port}: must be 0-65535")
    from minifab.agents.view.running import fleet_with_known_endpoints, start_fleet_view

    spec = fleet_with_known_endpoints(spec)
    log = None
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        log = log_dir / "view.log"
    return spec, start_fleet_view(spec, host=args.view_host, port=args.view_port, log_path=log)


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
