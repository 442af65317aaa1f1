"""`minifab bench realtime`: the largest number of courier agents this machine runs in real time with under 1 %
control-loop overruns (issue 6); the measurement is `minifab.agents.runtime.realtime_capacity`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.runtime.defaults import DEFAULT_REALTIME
from minifab.agents.runtime.realtime_capacity import SIZES, THRESHOLD, realtime_bench
from minifab.layouts.loader import resolve_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("realtime", help="most agents this machine runs in real time (< 1 %% overruns)")
    parser.add_argument("--layout", metavar="FILE", help="layout (default: minifactory; used if it seats N)")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), metavar="N,N,…")
    parser.add_argument("--seconds", type=float, default=15.0, metavar="S", help="measured seconds per size")
    parser.add_argument("--threshold", type=float, default=THRESHOLD, help="overrun fraction bound (default 0.01)")
    parser.add_argument("--realtime", type=int, default=DEFAULT_REALTIME, metavar="PRIO",
                        help="SCHED_FIFO priority of the control threads (0: normal scheduling)")
    parser.add_argument("--json", metavar="OUT.json")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        sizes = sorted({int(s) for s in args.sizes.split(",") if s.strip()})
    except ValueError:
        raise InputError(f"--sizes {args.sizes!r}: expected comma-separated integers") from None
    if not sizes or sizes[0] < 1 or not args.seconds > 0 or not 0 < args.threshold < 1:
        raise InputError("--sizes must be ≥ 1, --seconds > 0 and --threshold in (0, 1)")
    result = realtime_bench(resolve_layout(args.layout) if args.layout else None, sizes=sizes, seconds=args.seconds,
                            threshold=args.threshold, realtime=args.realtime)
    print(f"largest real-time fleet: {result['max_agents']} agents (< {100 * args.threshold:g} % overruns at 1 kHz, "
          f"{result['cpus']} CPUs)")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0
