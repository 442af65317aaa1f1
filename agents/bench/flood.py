"""`minifab bench flood`: a concurrent acquisition's latency under a flood of malformed protocol messages.

A fleet of protocol agents on loopback (`minifab.agents.runtime.protocol_bench.bench_flood`); one agent acquires and
releases its own area ``--samples`` times without a flood, then again while a rogue Zenoh session publishes
``--rate`` malformed messages per second on the protocol key space. Prints both medians, what the agents dropped,
and the target (ratio of the medians at most 2×, docs/performance.md) as a PASS/FAIL line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.runtime.protocol_bench import bench_flood
from minifab.agents.targets import Target, add_check_option, exit_status, report, targets_json

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench flood`` to ``minifab bench``."""
    parser = subparsers.add_parser("flood", help="acquire latency under a flood of malformed protocol messages")
    parser.add_argument("--rate", type=float, default=10_000.0, help="malformed messages per second (default 10000)")
    parser.add_argument("--agents", type=int, default=3, help="fleet size (default 3)")
    parser.add_argument("--samples", type=int, default=200, help="acquisitions without and with the flood")
    parser.add_argument("--gap-ms", type=float, default=5.0, help="pause after each release (default 5)")
    parser.add_argument("--db-dir", type=Path, help="folder of the agents' SQLite stores (default: temporary)")
    parser.add_argument("--json", type=Path, help="write the row as JSON to this file")
    add_check_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print the figures and the target (PASS/FAIL; ``--check``: exit 1 if it failed)."""
    if not 0 < args.rate <= 1_000_000:
        raise InputError(f"--rate {args.rate}: must be in (0, 1000000] messages per second")
    if not 1 <= args.agents <= 16:
        raise InputError(f"--agents {args.agents}: must be 1..16")
    if args.samples < 1 or args.gap_ms < 0:
        raise InputError("--samples must be ≥ 1 and --gap-ms ≥ 0")
    if args.db_dir is not None and not args.db_dir.is_dir():
        raise InputError(f"--db-dir {args.db_dir}: not a folder")
    print(f"bench flood: {args.agents} agents, {args.rate:.0f} malformed messages/s ...", flush=True)
    row = bench_flood(args.rate, size=args.agents, samples=args.samples, gap_ms=args.gap_ms, db_dir=args.db_dir,
                      progress=lambda line: print(line, flush=True))
    q, f = row["quiet_ms"], row["flood_ms"]
    print(f"quiet:   p50 {q['p50']:.2f} ms  p99 {q['p99']:.2f} ms  (n={q['n']})")
    print(f"flooded: p50 {f['p50']:.2f} ms  p99 {f['p99']:.2f} ms  (n={f['n']}), flood achieved "
          f"{row['flood_achieved_per_s']:.0f}/s ({row['flood_sent']} sent)")
    print(f"dropped by the agents: {row['dropped']}")
    ratio = row["median_ratio"]
    targets = [Target(f"median acquire latency under {args.rate:.0f} malformed messages/s ≤ 2× the quiet median",
                      f"{ratio:.2f}×" if ratio == ratio else "not measured", ratio <= 2 and row["failures"] == 0)]
    if args.json is not None:
        args.json.write_text(json.dumps({**row, "targets": targets_json(targets)}, indent=2) + "\n")
        print(f"wrote {args.json}")
    report(targets)
    return exit_status(targets, args.check)
