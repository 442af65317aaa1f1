"""`minifab demo`: the main job. Runs the paper's Figure 3 cases and writes a summary and plots to ./minifab-demo/.

(Grows into the multi-courier factory demo once the agents exist.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from minifab.agents.figures.paper import FIGURE3_RUNS, figure3_traces
from minifab.agents.plots import plot_run
from minifab.agents.sim_report import run_report


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="run the demo and write its summary and plots to ./minifab-demo/")
    parser.add_argument("--out", default="minifab-demo", help="output folder (default: ./minifab-demo)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    certificate, traces = figure3_traces()
    summary = {}
    for name, trace in traces.items():
        report = run_report(trace, certificate)
        report.pop("certificate")
        report["start"] = {"x": list(FIGURE3_RUNS[name][0]), "v": list(FIGURE3_RUNS[name][1])}
        summary[name] = report
        plot_run(trace, certificate, out / f"run-{name}.png", title=f"run {name}")
        print(f"run {name}: modes {' → '.join(report['modes'])}, settled at {report['settled_at']} s, "
              f"max Υ {report['max_upsilon']:.3f}, min margin {report['min_boundary_margin']:.4f} m")
    summary["certificate"] = certificate.as_dict()
    (out / "summary.json").write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    print(f"wrote {out}/summary.json and run-A/B/C.png")
    return 0
