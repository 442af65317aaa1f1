"""`minifab up LAYOUT [--couriers N]`: start N courier agents and a monitor as separate processes; Ctrl-C stops them.

Peer to peer on loopback by default (explicit ``tcp/127.0.0.1:PORT`` endpoints, multicast scouting off, a full
mesh); ``--host``/``--base-port`` choose the endpoints and ``--print-commands`` prints each process's command line,
to run the same agents across machines (docs/agents.md "A real LAN"). Couriers run random lifelong missions
(``--seed``) unless ``--no-missions``. On Ctrl-C (or SIGTERM) the processes are stopped cleanly, their recordings
merged (``--record``) and the run's summary printed (``--json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import signal
import sys
import threading
import time
from pathlib import Path

from minifab.agents.options import add_fleet_options, add_view_options, spec_from, start_view


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("up", help="start a factory (agent processes + monitor) until Ctrl-C")
    parser.add_argument("layout", help="layout TOML file (or a bundled layout's name, e.g. minifactory)")
    parser.add_argument("--couriers", type=int, default=4, metavar="N", help="default %(default)d")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="seed of missions and start places")
    parser.add_argument("--no-missions", action="store_true", help="couriers hold their start places, no missions")
    parser.add_argument("--record", metavar="FILE.jsonl", help="merged recording on exit (default: run folder)")
    parser.add_argument("--json", metavar="SUMMARY.json", help="write the run's summary JSON on exit")
    parser.add_argument("--print-commands", action="store_true", help="print every process's command line")
    parser.add_argument("--per-process", type=int, default=1, metavar="K",
                        help="couriers per process: K > 1 runs them K to an agent host process (one control thread "
                             "for its couriers, each still with its own identity, session and store); default 1, one "
                             "process per courier")
    add_fleet_options(parser)
    add_view_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from minifab.agents.monitor.report import print_summary
    from minifab.agents.runtime.launcher import Fleet, ordered_summary, realtime_line, startup_line
    from minifab.agents.runtime.scratch import remove_scratch

    spec = spec_from(args, seed=None if args.no_missions else args.seed)
    spec = dataclasses.replace(spec, per_process=args.per_process)  # checked by the launcher
    stop = threading.Event()
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    # the monitor's progress lines only: its own summary at exit would repeat the run's (printed once, below)
    fleet_lines = lambda name, line: say(line) if name == "monitor" and line.startswith("monitor ") else None  # noqa: E731
    if spec.hosts is not None:  # several hosts: print each host's lines, launch nothing here
        from minifab.agents.runtime.launcher import print_host_commands

        return print_host_commands(spec)
    spec, view = start_view(args, spec, Path(args.workdir) if args.workdir else None)
    try:
        fleet = Fleet(spec, on_line=fleet_lines, progress=say)

        def on_signal(*_: object) -> None:
            stop.set()
            fleet.cancel.set()

        handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        if args.print_commands:
            for name, cmd in fleet.commands().items():
                print(f"{name}: {shlex.join(cmd)}")
        try:
            with fleet:
                say(f"factory {fleet.factory}: {len(fleet.ids)} couriers and a monitor, endpoints "
                    f"{', '.join(fleet.endpoints)}; run folder {fleet.workdir}; Ctrl-C stops")
                if view is not None:
                    say(f"live view: {view.url}")
                began = time.monotonic()
                try:
                    fleet.go()  # says "all N agents running after X s"
                    began = time.monotonic()
                except InterruptedError:
                    pass
                stop.wait()
                ran = time.monotonic() - began
                say("stopping ...")
        finally:
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
    finally:
        if view is not None:
            view.stop()
    merged = Path(args.record) if args.record else fleet.workdir / "run.jsonl"
    fleet.merge(merged)
    summary = ordered_summary({**fleet.audit(merged, ran), "recording": str(merged), "startup": dict(fleet.startup)})
    print_summary(summary)
    print(startup_line(summary["startup"]))
    print(realtime_line(summary))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if not args.workdir and not args.keep:
        remove_scratch(fleet.workdir, keep=[merged])
        print("removed the run folder's scratch files (--keep keeps them)")
    print(f"stopped; recording {merged}")
    return 0 if summary["clean"] else 1
