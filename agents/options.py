"""Argument groups shared by several `minifab` commands; each turns parsed arguments into a library value."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from minifab.agents.errors import InputError
from minifab.agents.runtime.defaults import DEFAULT_PLANT, DEFAULT_REALTIME, PLANTS
from minifab.protocol.config import DEFAULT_COMMITTEE_SIZE
from minifab.protocol.keys import FactoryKeys, KeyNameError, check_name
from minifab.protocol.zenoh_config import SessionSettings, file_mode, load_zenoh_file, parse_endpoints

if TYPE_CHECKING:  # the heavy modules load when a command runs, not for --help
    from minifab.agents.monitor.auditor import AuditSettings
    from minifab.agents.runtime.committee import ProtocolChoice
    from minifab.agents.runtime.launcher import FleetSpec
    from minifab.layouts.cache import CacheSettings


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


def add_committee_options(parser: argparse.ArgumentParser, *, voters_help: str = "") -> None:
    """``--voters``, ``--committee-size``, ``--no-lazy-held``, ``--no-thrifty``: the voter committee and fast paths of
    every node of a fleet (`runtime.committee.ProtocolChoice`; the same on `agent`, `up`, `run`, `demo` and
    `simulate-fleet`)."""
    group = parser.add_argument_group(
        "voter committee and protocol paths (docs/agents.md, \"Voter committee and protocol paths\")")
    which = group.add_mutually_exclusive_group()
    which.add_argument("--voters", metavar="C1,C2,...|K",
                       help="the voter committee: these couriers, or K couriers drawn from the roster (as "
                            "--committee-size K)" + voters_help)
    which.add_argument("--committee-size", metavar="K|all",
                       help=f"K couriers drawn deterministically from the roster vote (spread over the sorted roster); "
                            f"0 or 'all': every courier votes (default {DEFAULT_COMMITTEE_SIZE}, or every courier when "
                            f"there are at most {DEFAULT_COMMITTEE_SIZE})")
    group.add_argument("--no-lazy-held", action="store_true",
                       help="write a request's record before its grant is reported (NodeConfig.lazy_held off; "
                            "docs/protocol.md \"Lazy held\")")
    group.add_argument("--no-thrifty", action="store_true",
                       help="send a new request to every voter at once, not to a quorum first (NodeConfig.thrifty off)")


def protocol_choice(args: argparse.Namespace) -> ProtocolChoice:
    """The `ProtocolChoice` of `add_committee_options`' arguments (checked: `InputError` naming the option)."""
    from minifab.agents.runtime.committee import ProtocolChoice

    voters: tuple[str, ...] | None = None
    size: int | None = DEFAULT_COMMITTEE_SIZE
    text = getattr(args, "voters", None)
    if text is not None and text.strip().isdigit():
        size = int(text)
        if size < 1:
            raise InputError(f"--voters {text}: must be at least 1 (a committee of K couriers) or courier ids")
    elif text is not None:
        voters = tuple(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
        for name in voters:
            check_name(name, "--voters entry")
        if not voters:
            raise InputError(f"--voters {text!r}: name at least one courier")
    size_text = getattr(args, "committee_size", None)
    if size_text is not None:
        if size_text.strip().lower() == "all" or size_text.strip() == "0":
            size = None
        elif size_text.strip().isdigit():
            size = int(size_text)
        else:
            raise InputError(f"--committee-size {size_text!r}: must be a number of couriers, 0 or 'all'")
    return ProtocolChoice(voters=voters, committee_size=size, lazy_held=not getattr(args, "no_lazy_held", False),
                          thrifty=not getattr(args, "no_thrifty", False))


def add_fleet_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--factory", default="", help="factory name (default: a fresh one per run)")
    parser.add_argument("--workdir", metavar="DIR", help="folder for the agents' databases, recordings and logs "
                        "(default: a new temporary folder, whose scratch files are removed at the end)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary run folder's scratch files (stores, "
                        "logs, the agents' own recordings)")
    parser.add_argument("--host", default="127.0.0.1", help="address the processes listen on (default loopback)")
    parser.add_argument("--base-port", type=int, metavar="P",
                        help="ports P, P+1, ... (couriers, then the monitor); default: free ports")
    parser.add_argument("--hosts", metavar="FILE.toml", help="place the processes on named hosts ([hosts.NAME] "
                        "address, couriers, router; docs/deployment.md): with --print-commands, print each host's "
                        "command lines (run them on that host) instead of launching here")
    add_zenoh_options(parser)
    add_fleet_tls_options(parser)
    parser.add_argument("--realtime", type=int, default=DEFAULT_REALTIME, metavar="PRIO",
                        help="SCHED_FIFO priority of the agents' control threads (default %(default)d; 0: normal "
                             "scheduling; without CAP_SYS_NICE the agents fall back to normal scheduling)")
    add_plant_options(parser)
    add_cache_options(parser)
    add_committee_options(parser)


def add_plant_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", choices=PLANTS, default=DEFAULT_PLANT,
                        help="the agents' simulated plant: 'planar' (planar-motor model, controllers certified on "
                             "domains shrunk by its margin) or 'ideal' (ẍ = u); default %(default)s")
    parser.add_argument("--plant-seed", type=int, default=0, metavar="K", help="seed of the planar plant's noise")


def add_cache_options(parser: argparse.ArgumentParser) -> None:
    """``--cache-dir`` and ``--no-cache``: the layout certification cache (`minifab.layouts.cache`)."""
    parser.add_argument("--cache-dir", metavar="DIR",
                        help="layout certification cache (default $MINIFAB_CACHE_DIR, else $XDG_CACHE_HOME/minifab, "
                             "else ~/.cache/minifab)")
    parser.add_argument("--no-cache", action="store_true", help="validate and certify the layout afresh, no cache")


def cache_settings(args: argparse.Namespace) -> CacheSettings:
    """The `CacheSettings` of `add_cache_options`' arguments."""
    from minifab.layouts.cache import CacheSettings

    if args.no_cache and args.cache_dir:
        raise InputError("--cache-dir and --no-cache: give one or the other")
    return CacheSettings(directory=Path(args.cache_dir) if args.cache_dir else None, enabled=not args.no_cache)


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
    zenoh = zenoh_options(args)
    hosts = None
    if getattr(args, "hosts", None):
        from minifab.agents.planning.missions import courier_ids
        from minifab.agents.runtime.hosts import load_hosts

        hosts = load_hosts(args.hosts, courier_ids(args.couriers))
        if not getattr(args, "print_commands", False):
            raise InputError(f"--hosts {args.hosts}: the processes run on those hosts, not here: add "
                             "--print-commands and run each host's lines on that host")
    return FleetSpec(hosts=hosts, layout=resolve_layout(args.layout), couriers=args.couriers, factory=args.factory,
                     workdir=Path(args.workdir) if args.workdir else None, seed=seed, host=args.host, ports=ports,
                     realtime=args.realtime, plant=args.plant, plant_seed=args.plant_seed, cache=cache_settings(args),
                     zenoh_config=zenoh["config_file"],
                     mode=zenoh["mode"] if args.mode or zenoh["config_file"] else None, tls=fleet_tls(args),
                     protocol=protocol_choice(args))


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


def add_zenoh_options(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-config FILE`` and ``--mode peer|client``: on every command that opens a Zenoh session."""
    parser.add_argument("--zenoh-config", metavar="FILE", dest="zenoh_config",
                        help="Zenoh JSON5 configuration merged under this command's own settings (its listen, "
                             "connect and scouting win; docs/deployment.md)")
    parser.add_argument("--mode", choices=("peer", "client"), default=None,
                        help="Zenoh session mode (default: the --zenoh-config file's, else peer); a client talks "
                             "through the router it connects to and listens nowhere")


def zenoh_options(args: argparse.Namespace) -> dict[str, object]:
    """``config_file`` and ``mode`` for `SessionSettings` from `add_zenoh_options`' arguments (the file checked)."""
    path = getattr(args, "zenoh_config", None)
    if path is not None:
        load_zenoh_file(path)  # a bad file: ZenohConfigError naming it (exit 2) before anything starts
    mode = getattr(args, "mode", None) or file_mode(path) or "peer"
    if mode == "router":
        raise InputError(f"--zenoh-config {path}: mode 'router' is `minifab router`'s; this command runs as peer or "
                         "client (--mode)")
    if mode == "client" and getattr(args, "listen", None):
        raise InputError("--mode client: a client listens nowhere (it reaches others through its router); drop "
                         "--listen or run as --mode peer")
    return {"config_file": Path(path) if path is not None else None, "mode": mode, **tls_options(args)}


def zenoh_argv(config_file: Path | str | None, mode: str | None) -> list[str]:
    """The ``--zenoh-config``/``--mode`` arguments a launcher passes to a process it starts."""
    argv: list[str] = []
    if config_file is not None:
        argv += ["--zenoh-config", str(config_file)]
    if mode is not None:
        argv += ["--mode", mode]
    return argv


def add_session_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--factory", required=True)
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the agents' answers")
    add_zenoh_options(parser)
    add_tls_options(parser)


def session_settings(args: argparse.Namespace) -> tuple[FactoryKeys, SessionSettings]:
    try:
        keys = FactoryKeys(args.factory)
    except KeyNameError as error:
        raise InputError(f"--factory: {error}") from None
    connect = parse_endpoints(args.connect, "--connect")
    if args.timeout <= 0:
        raise InputError(f"--timeout {args.timeout}: must be positive")
    zenoh = zenoh_options(args)
    return keys, SessionSettings(connect=connect, multicast_scouting=not connect and zenoh["config_file"] is None,
                                 **zenoh)


def add_tls_options(parser: argparse.ArgumentParser, *, role: str | None = None, name_from: str | None = None) -> None:
    """``--tls DIR`` (this process's identity folder of `minifab pki issue`) and ``--allow-plain``; ``role``: the
    role the identity must have; ``name_from``: the argument its common name must equal (e.g. ``courier``)."""
    parser.add_argument("--tls", metavar="DIR", help="mutual TLS with the identity folder DIR (`minifab pki issue`): "
                        "tls/ endpoints only, peers must hold a certificate of the factory CA, the factory's access "
                        "control on (docs/deployment.md)")
    parser.add_argument("--allow-plain", action="store_true", help="with --tls: accept plain tcp/ endpoints too")
    parser.set_defaults(tls_role=role, tls_name_from=name_from)


def add_fleet_tls_options(parser: argparse.ArgumentParser) -> None:
    """``--tls DIR`` of the launchers: the factory PKI folder; each process gets its own identity folder in it."""
    parser.add_argument("--tls", metavar="DIR", dest="tls_pki",
                        help="mutual TLS: DIR is the factory PKI folder (`minifab pki init`); each process gets its "
                             "own identity folder DIR/<name>, issued now if missing")


def tls_options(args: argparse.Namespace) -> dict[str, object]:
    """``{"tls": TlsSession}`` for `SessionSettings` from `add_tls_options`' arguments (``{}`` without ``--tls``)."""
    folder = getattr(args, "tls", None)
    if folder is None:
        if getattr(args, "allow_plain", False):
            raise InputError("--allow-plain: only with --tls DIR")
        return {}
    from minifab.protocol.tls import TlsIdentity, TlsSession

    factory = getattr(args, "factory", None)
    if not factory:
        raise InputError("--tls: give --factory too (the access control is the factory's)")
    identity = TlsIdentity.load(folder, allow_plain=bool(getattr(args, "allow_plain", False)))
    role, name_from = getattr(args, "tls_role", None), getattr(args, "tls_name_from", None)
    if role is not None:
        identity.expect(str(getattr(args, name_from)) if name_from else identity.name, role)
    roster = getattr(args, "roster", None)
    couriers = tuple(n.strip() for n in roster.split(",") if n.strip()) if isinstance(roster, str) else ()
    return {"tls": TlsSession(identity, str(factory), couriers)}


def fleet_tls(args: argparse.Namespace) -> Path | None:
    """The factory PKI folder of a launcher's ``--tls`` (checked: it holds a factory CA), or None."""
    folder = getattr(args, "tls_pki", None)
    if folder is None:
        return None
    root = Path(folder)
    if not (root / "ca" / "ca.pem").is_file() or not (root / "ca" / "ca-key.pem").is_file():
        raise InputError(f"--tls {root}: no factory CA there (a launcher's --tls is the PKI folder of "
                         f"`minifab pki init {root}`, not an identity folder)")
    return root
