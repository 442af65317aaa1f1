"""`minifab run LAYOUT --couriers N --duration S [--seed K] [--record FILE.jsonl] [--json SUMMARY.json]`.

As `minifab up` (N agent processes and a monitor, a full Zenoh mesh on loopback), with random lifelong missions
between stations for a bounded time; progress lines while it runs; at the end the agents' recordings are merged
into FILE.jsonl and the summary JSON is the monitor's `Auditor` on that recording (docs/agents.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.options import add_fleet_options, add_view_options, spec_from, start_view


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("run", help="run a factory (agent processes + monitor) for a bounded time")
    parser.add_argument("layout", help="layout TOML file (or a bundled layout's name, e.g. minifactory)")
    parser.add_argument("--couriers", type=int, required=True, metavar="N")
    parser.add_argument("--duration", type=float, required=True, metavar="SECONDS")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="seed of missions and start places")
    parser.add_argument("--record", metavar="FILE.jsonl", help="merged recording (default: in the run folder)")
    parser.add_argument("--json", metavar="SUMMARY.json", help="write the summary JSON here")
    parser.add_argument("--print-commands", action="store_true",
                        help="with --hosts: print each host's command lines (run them there) instead of running")
    parser.add_argument("--per-process", type=int, default=1, metavar="K",
                        help="couriers per process: K > 1 runs them K to an agent host process (one control thread "
                             "for its couriers, each still with its own identity, session and store); default 1, one "
                             "process per courier")
    add_fleet_options(parser)
    add_view_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from minifab.agents.monitor.report import print_summary
    from minifab.agents.runtime.launcher import realtime_line, run_fleet, startup_line
    from minifab.agents.runtime.scratch import remove_scratch

    if not args.duration > 0:
        raise InputError(f"--duration {args.duration!r}: must be a positive number of seconds")
    if args.print_commands and not args.hosts:
        raise InputError("--print-commands: only with --hosts FILE here (`minifab up --print-commands` prints the "
                         "lines of a run on this machine)")
    spec = spec_from(args, seed=args.seed)
    spec = dataclasses.replace(spec, per_process=args.per_process)  # checked by the launcher
    if spec.hosts is not None:  # several hosts: print each host's lines, run nothing here
        from minifab.agents.runtime.launcher import print_host_commands

        return print_host_commands(spec)
    stop = threading.Event()
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    spec, view = start_view(args, spec, Path(args.workdir) if args.workdir else None)
    if view is not None:
        say(f"live view: {view.url}")
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())  # Ctrl-C: stop early, still merge and audit
    try:
        summary = run_fleet(spec, args.duration, record=args.record, stop=stop, progress=say)
    finally:
        signal.signal(signal.SIGINT, previous)
        if view is not None:
            view.stop()
    print_summary(summary)
    print(startup_line(summary["startup"]))
    print(realtime_line(summary))
    print(f"recording {summary['recording']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if not args.workdir and not args.keep:
        remove_scratch(summary["workdir"], keep=[summary["recording"]])
        print(f"removed the run folder's scratch files (--keep keeps them); recording {summary['recording']}")
    return 0 if summary["clean"] else 1
