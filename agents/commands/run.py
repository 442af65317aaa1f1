"""`minifab run LAYOUT --couriers N --duration S [--seed K] [--record FILE.jsonl] [--json SUMMARY.json]`.

As `minifab up` (N agent processes and a monitor, a full Zenoh mesh on loopback), with random lifelong missions
between stations for a bounded time; progress lines while it runs; at the end the agents' recordings are merged
into FILE.jsonl and the summary JSON is the monitor's `Auditor` on that recording (docs/agents.md).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from minifab.agents.agent import DEFAULT_PLANT, PLANTS
from minifab.agents.commands.audit import print_summary
from minifab.agents.commands.simulate_fleet import resolve_layout
from minifab.agents.errors import InputError
from minifab.agents.launcher import DEFAULT_REALTIME, FleetSpec, run_fleet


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


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("run", help="run a factory (agent processes + monitor) for a bounded time")
    parser.add_argument("layout", help="layout TOML file (or a bundled layout's name, e.g. minifactory)")
    parser.add_argument("--couriers", type=int, required=True, metavar="N")
    parser.add_argument("--duration", type=float, required=True, metavar="SECONDS")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="seed of missions and start places")
    parser.add_argument("--record", metavar="FILE.jsonl", help="merged recording (default: in the run folder)")
    parser.add_argument("--json", metavar="SUMMARY.json", help="write the summary JSON here")
    add_fleet_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise InputError(f"--duration {args.duration!r}: must be a positive number of seconds")
    spec = spec_from(args, seed=args.seed)
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())  # Ctrl-C: stop early, still merge and audit
    try:
        summary = run_fleet(spec, args.duration, record=args.record, stop=stop,
                            progress=lambda line: print(line, file=sys.stderr, flush=True))
    finally:
        signal.signal(signal.SIGINT, previous)
    print_summary(summary)
    loop = summary["control_loop"]["total"]
    print(f"control loops: {loop['overruns']} overruns in {loop['periods']} periods "
          f"({100 * (loop['overrun_fraction'] or 0):.3f} %); recording {summary['recording']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return 0 if summary["clean"] else 1
