"""`minifab demo`: the embedded minifactory (`layouts/minifactory.toml`) with 4 courier agents for about 30 s.

Starts 4 agent processes and a monitor on loopback (`minifab run`'s launcher), with random lifelong missions, then
writes into ``./minifab-demo/``: ``summary.json`` (the run's summary: the Auditor on the merged recording),
``recording.jsonl`` (the merged recording), ``paths.png`` (a plot of the couriers' paths) and ``run.gif`` (the
animation, via `minifab replay`'s module). ``--paper`` also writes the paper's Figure 3 runs (the earlier demo) into
``paper/``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.options import (
    add_cache_options,
    add_committee_options,
    add_fleet_tls_options,
    add_plant_options,
    add_view_options,
    add_zenoh_options,
    cache_settings,
    fleet_tls,
    protocol_choice,
    start_view,
    zenoh_options,
)
from minifab.agents.runtime.defaults import DEFAULT_REALTIME
from minifab.layouts.loader import bundled_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="4 couriers on the minifactory for ~30 s: summary, plot and GIF in "
                                                "./minifab-demo/")
    parser.add_argument("--out", default="minifab-demo", help="output folder (default: ./minifab-demo)")
    parser.add_argument("--duration", type=float, default=30.0, metavar="S", help="seconds of missions (default 30)")
    parser.add_argument("--couriers", type=int, default=4, metavar="N", help="default 4")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="missions and start places (default 0)")
    parser.add_argument("--realtime", type=int, default=DEFAULT_REALTIME, metavar="PRIO",
                        help="SCHED_FIFO priority of the control threads (0: normal scheduling)")
    parser.add_argument("--paper", action="store_true", help="also write the paper's Figure 3 runs into paper/")
    add_plant_options(parser)
    add_cache_options(parser)
    add_zenoh_options(parser)
    add_fleet_tls_options(parser)
    add_view_options(parser)
    add_committee_options(parser)
    parser.set_defaults(func=run)


def paper_page(out: Path) -> None:
    """The paper's Figure 3 cases (the provisional demo): a summary and three plots."""
    from minifab.agents.viz.figures.paper import FIGURE3_RUNS, figure3_traces
    from minifab.agents.viz.plots import plot_run
    from minifab.control.report import run_report

    out.mkdir(parents=True, exist_ok=True)
    certificate, traces = figure3_traces()
    summary = {}
    for name, trace in traces.items():
        report = run_report(trace, certificate)
        report.pop("certificate")
        report["start"] = {"x": list(FIGURE3_RUNS[name][0]), "v": list(FIGURE3_RUNS[name][1])}
        summary[name] = report
        plot_run(trace, certificate, out / f"run-{name}.png", title=f"run {name}")
    summary["certificate"] = certificate.as_dict()
    (out / "summary.json").write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    print(f"wrote {out}/summary.json and run-A/B/C.png (paper Figure 3)")


def run(args: argparse.Namespace) -> int:
    from minifab.agents.monitor.report import print_summary
    from minifab.agents.runtime.launcher import FleetSpec, realtime_line, run_fleet, startup_line

    if not args.duration > 0 or args.couriers < 1:
        raise InputError("demo: --duration must be positive and --couriers at least 1")
    from minifab.agents.monitor.auditor import load_audit_layout
    from minifab.agents.viz.replay import sample, write_animation, write_path_plot

    zenoh = zenoh_options(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout_path = bundled_layout("minifactory")
    spec = FleetSpec(layout=layout_path, couriers=args.couriers, factory="demo", workdir=out / "agents",
                     tls=fleet_tls(args), protocol=protocol_choice(args),
                     seed=args.seed, realtime=args.realtime, plant=args.plant, plant_seed=args.plant_seed,
                     cache=cache_settings(args), zenoh_config=zenoh["config_file"],  # type: ignore[arg-type]
                     mode=zenoh["mode"] if args.mode or zenoh["config_file"] else None)  # type: ignore[arg-type]
    if spec.workdir.is_dir():
        shutil.rmtree(spec.workdir)  # a fresh run: the agents must not recover an earlier demo's state
    record = out / "recording.jsonl"
    spec, view = start_view(args, spec, out)
    if view is not None:
        print(f"live view: {view.url}", file=sys.stderr, flush=True)
    try:
        summary = run_fleet(spec, args.duration, record=record,
                            progress=lambda line: print(line, file=sys.stderr, flush=True))
    finally:
        if view is not None:
            view.stop()
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    print_summary(summary)
    print(startup_line(summary["startup"]))
    print(realtime_line(summary))
    layout = load_audit_layout(layout_path)
    fps = 10.0
    replay = sample([str(record)], layout, fps=fps, speed=2.0, max_frames=200)
    from minifab.agents.progress import progress_bar

    bar = progress_bar(len(replay.frames), "rendering run.gif")
    try:  # 1050 px wide, labels and paths legible
        gif = write_animation(replay, layout, out / "run.gif", fps=fps, progress=bar)
    finally:
        bar.close()
    plot = write_path_plot(replay, layout, out / "paths.png")
    print(f"wrote {out}/summary.json, {record.name}, {plot.name}, {gif.name} ({len(replay.frames)} frames)")
    if args.paper:
        paper_page(out / "paper")
    return 0 if summary["clean"] else 1
