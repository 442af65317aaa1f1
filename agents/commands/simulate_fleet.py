"""`minifab simulate-fleet LAYOUT --couriers N --sim-seconds S --seed K [--voters K] [--record FILE.jsonl]
[--json SUMMARY.json] [--blocks] [--avoid-cycles] [--push]`: the virtual-time fleet simulation (docs/fleet-sim.md)
with the summary and recording of `minifab run`. The committee and protocol paths are the real agents'
(`--voters`, `--committee-size`, `--no-lazy-held`, `--no-thrifty`, `agents/options.py`): by default 5 voters drawn
from the roster, lazy held and thrifty on."""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

from minifab.agents import recording as rec
from minifab.agents.brain.config import BrainConfig
from minifab.agents.errors import InputError
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.options import add_committee_options, protocol_choice
from minifab.agents.progress import progress_bar
from minifab.layouts.loader import load_layout, resolve_layout
from minifab.protocol.config import NodeConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("simulate-fleet", help="deterministic virtual-time simulation of a courier fleet")
    parser.add_argument("layout", help="layout TOML file (or the name of a bundled layout, e.g. grid)")
    parser.add_argument("--couriers", type=int, required=True, metavar="N")
    parser.add_argument("--sim-seconds", type=float, required=True, metavar="S", help="simulated duration (s)")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="seed of missions, starts and network")
    parser.add_argument("--record", metavar="FILE.jsonl", help="write the run's recording (JSON Lines)")
    parser.add_argument("--json", metavar="SUMMARY.json", help="write the summary as JSON")
    parser.add_argument("--audit", choices=("auto", "records", "fast"), default="auto",
                        help="feed every 10 ms state to the monitor's Auditor (records) or check vectorised (fast)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--blocks", action="store_true",
                        help="the brain's block reservation (BrainConfig.blocks; docs/fleet-sim.md)")
    parser.add_argument("--avoid-cycles", action="store_true",
                        help="make no request that closes a known wait-for cycle (BrainConfig.avoid_cycles)")
    parser.add_argument("--push", action="store_true",
                        help="priority push with pass-through requests (BrainConfig.push and through; "
                             "docs/fleet-sim.md)")
    add_committee_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.couriers < 1 or not args.sim_seconds > 0:
        raise InputError("simulate-fleet: --couriers must be ≥ 1 and --sim-seconds > 0")
    protocol = protocol_choice(args)
    layout = load_layout(resolve_layout(args.layout))
    bar = None if args.quiet else progress_bar(math.ceil(args.sim_seconds), "simulate-fleet", unit="sim s")

    def progress(line: str) -> None:  # one updating line: simulated seconds done, rate, time left, the figures
        match = re.match(r"t=\s*([-0-9.]+)s\s+(.*)", line)
        if bar is not None and match:
            bar.note(" ".join(w for w in match.group(2).split() if w.split("=")[0] in (
                "missions", "collisions", "area_violations", "overlaps", "stuck")))
            bar(min(bar.total, max(0, math.floor(float(match.group(1))))))

    config = FleetConfig(couriers=args.couriers, sim_seconds=args.sim_seconds, seed=args.seed, audit=args.audit,
                         voters=protocol.fleet_voters(), progress=None if bar is None else progress,
                         node=NodeConfig(lazy_held=protocol.lazy_held, thrifty=protocol.thrifty),
                         brain=BrainConfig(blocks=args.blocks, avoid_cycles=args.avoid_cycles, push=args.push,
                                           through=args.push))
    handle = None
    sink = None
    if args.record:
        record_path = Path(args.record)
        record_path.parent.mkdir(parents=True, exist_ok=True)
        handle = record_path.open("wb")
        sink = lambda record: handle.write(rec.encode(record))  # noqa: E731
    try:
        summary = FleetSim(layout, config, sink=sink).run()
    finally:
        if handle is not None:
            handle.close()
        if bar is not None:
            bar(bar.total)
            bar.close()
    text = json.dumps(summary, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n", encoding="utf-8")
    keys = ("missions_completed", "collisions", "area_violations", "reservation_overlaps", "deadlocks_detected",
            "deadlocks_resolved", "longest_wait_s", "throughput_per_min", "wall_seconds")
    print(" ".join(f"{k}={summary[k]}" for k in keys), f"voters={len(summary['voters'])}",
          f"cache_hit_rate={summary['cache']['hit_rate']}")
    return 0
