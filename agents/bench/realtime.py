"""`minifab bench realtime`: the largest number of courier agents this machine runs in real time with under 1 %
control-loop overruns (issues 6 and 14), with one process per courier and with ``--per-process K`` couriers to an
agent host process; the measurement is `minifab.agents.runtime.realtime_capacity`.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.runtime.defaults import DEFAULT_REALTIME
from minifab.agents.runtime.realtime_capacity import PER_PROCESS, SIZES, THRESHOLD, realtime_bench
from minifab.agents.targets import Target, add_check_option, exit_status, report, targets_json
from minifab.layouts.loader import resolve_layout

#: Issue 14's goal: at least this many couriers in real time on the project's 2-core machine.
GOAL = 32
MODES = ("process", "hosted")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("realtime", help="most agents this machine runs in real time (< 1 %% overruns)")
    parser.add_argument("--layout", metavar="FILE",
                        help="layout (default: a generated checkerboard grid that seats 2 N; used if it seats 2 N)")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), metavar="N,N,…")
    parser.add_argument("--seconds", type=float, default=15.0, metavar="S", help="measured seconds per size")
    parser.add_argument("--threshold", type=float, default=THRESHOLD, help="overrun fraction bound (default 0.01)")
    parser.add_argument("--realtime", type=int, default=DEFAULT_REALTIME, metavar="PRIO",
                        help="SCHED_FIFO priority of the control threads (0: normal scheduling)")
    parser.add_argument("--per-process", type=int, default=PER_PROCESS, metavar="K",
                        help="couriers per agent host process in the hosted runs (default %(default)d)")
    parser.add_argument("--modes", default=",".join(MODES), metavar="M,M",
                        help="which fleets: 'process' (one process per courier), 'hosted' (--per-process K); "
                             "default both")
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
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        raise InputError(f"--modes {args.modes!r}: a comma-separated subset of {', '.join(MODES)}")
    if args.per_process < 2:
        raise InputError(f"--per-process {args.per_process}: the hosted runs need at least 2 couriers per process")
    layout = resolve_layout(args.layout) if args.layout else None
    load = os.getloadavg()
    print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} CPUs); real-time "
          "figures of a loaded machine are lower bounds")
    results: dict[str, dict] = {}
    targets: list[Target] = []
    for mode in modes:
        k = 1 if mode == "process" else args.per_process
        what = "one process per courier" if k == 1 else f"{k} couriers per process"
        print(f"{what}:")
        measured_sizes = sizes if k == 1 else [n for n in sizes if n >= 2]  # a host of one is a lone agent
        result = realtime_bench(layout, sizes=measured_sizes, seconds=args.seconds, threshold=args.threshold,
                                realtime=args.realtime, per_process=k)
        results[mode] = result
        bare = result["bare_loop"]
        targets.append(Target(f"{what}: baseline, a bare 1 kHz loop under {100 * args.threshold:g} % overruns",
                              f"{100 * (bare['overrun_fraction'] or 0):.3f} % (max lateness "
                              f"{bare['max_lateness_ms']} ms, {bare['scheduling']})",
                              (bare["overrun_fraction"] or 0) < args.threshold))
        print(f"largest real-time fleet, {what}: {result['max_agents']} agents (< {100 * args.threshold:g} % "
              f"overruns at 1 kHz, {result['cpus']} CPUs)")
        targets += [Target(f"{what}: {row['agents']} agents under {100 * args.threshold:g} % overruns",
                           f"{100 * (row['overrun_fraction'] or 0):.3f} % ({row['overruns']} of {row['periods']} "
                           f"periods, {row['reported_by']} of {row['agents']} reporting, audit "
                           f"{'clean' if row['audit'].get('clean') else 'NOT clean'})",
                           row["passes"] and bool(row["audit"].get("clean"))) for row in result["rows"]]
    best_mode = max(results, key=lambda m: results[m]["max_agents"])
    best = results[best_mode]["max_agents"]
    measured = f"{best} agents ({best_mode})" + ("" if max(sizes) >= args.goal else
                                                 f" (sizes measured only up to {max(sizes)})")
    targets.append(Target(f"largest real-time fleet ≥ {args.goal} couriers", measured, best >= args.goal))
    report(targets)
    out = {"modes": results, "max_agents": best, "best_mode": best_mode, "load_average_before": list(load),
           "targets": targets_json(targets)}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return exit_status(targets, args.check)
