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
from minifab.agents.targets import Target, add_check_option, exit_status, report, targets_json
from minifab.layouts.loader import resolve_layout

#: Issue 14's goal: at least this many couriers in real time on the project's 2-core machine.
GOAL = 32


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("realtime", help="most agents this machine runs in real time (< 1 %% overruns)")
    parser.add_argument("--layout", metavar="FILE", help="layout (default: minifactory; used if it seats N)")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), metavar="N,N,…")
    parser.add_argument("--seconds", type=float, default=15.0, metavar="S", help="measured seconds per size")
    parser.add_argument("--threshold", type=float, default=THRESHOLD, help="overrun fraction bound (default 0.01)")
    parser.add_argument("--realtime", type=int, default=DEFAULT_REALTIME, metavar="PRIO",
                        help="SCHED_FIFO priority of the control threads (0: normal scheduling)")
    parser.add_argument("--goal", type=int, default=GOAL, metavar="N",
                        help="target: the largest real-time fleet has at least N couriers (default %(default)d, "
                             "issue 14)")
    parser.add_argument("--json", metavar="OUT.json")
    add_check_option(parser)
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
    targets = [Target(f"{row['agents']} agents under {100 * args.threshold:g} % overruns",
                      f"{100 * (row['overrun_fraction'] or 0):.3f} % ({row['overruns']} of {row['periods']} periods, "
                      f"{row['reported_by']} of {row['agents']} reporting)", row["passes"]) for row in result["rows"]]
    measured = f"{result['max_agents']} agents" + ("" if max(sizes) >= args.goal else
                                                   f" (sizes measured only up to {max(sizes)})")
    targets.append(Target(f"largest real-time fleet ≥ {args.goal} couriers", measured,
                          result["max_agents"] >= args.goal))
    report(targets)
    result["targets"] = targets_json(targets)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return exit_status(targets, args.check)
