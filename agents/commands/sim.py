"""`minifab sim SCENARIO.toml [--json OUT.json] [--plot OUT.png]`: one courier in one convex region."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.control.certify import certify
from minifab.control.errors import ControlError
from minifab.control.hybrid import HybridController
from minifab.control.report import run_report
from minifab.control.simulate import simulate
from minifab.layouts.scenario import load_scenario, resolve_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sim", help="simulate one courier in one convex region (a scenario file)")
    parser.add_argument("scenario", help="scenario TOML file (or a bundled scenario's name, e.g. example)")
    parser.add_argument("--json", metavar="OUT.json", help="write the run report as JSON")
    parser.add_argument("--plot", metavar="OUT.png", help="write a plot of the run")
    parser.set_defaults(func=run)


def simulate_scenario(scenario):
    """Certify the scenario's region and goal, then simulate; returns (certificate, trace)."""
    try:
        certificate = certify(scenario.domain, scenario.goal, scenario.params)
    except ControlError as error:
        raise InputError(f"{scenario.path}: area and goal cannot be certified: {error}") from None
    controller = HybridController(certificate, control_period=scenario.control_period)
    try:
        trace = simulate(controller, scenario.x0, scenario.v0, scenario.duration, scenario.control_period)
    except ControlError as error:
        raise InputError(f"{scenario.path} [start]: {error}") from None
    return certificate, trace


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(resolve_scenario(args.scenario))
    if scenario.plant is not None:  # the planar-motor plant (docs/plant.md)
        from minifab.layouts.plant_table import simulate_plant_scenario

        certificate, trace, extra = simulate_plant_scenario(scenario)
        report = {**run_report(trace, certificate, domain=scenario.domain), **extra}
    else:
        certificate, trace = simulate_scenario(scenario)
        report = run_report(trace, certificate)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    if args.plot:
        from minifab.agents.viz.plots import plot_run

        plot_run(trace, certificate, args.plot, title=Path(args.scenario).name)
    settled = report["settled_at"]
    print(
        f"modes {' → '.join(report['modes'])}; settled at {settled:.4f} s" if settled is not None
        else f"modes {' → '.join(report['modes'])}; not settled within {scenario.duration} s",
        file=sys.stdout,
    )
    print(
        f"max Υ(u) {report['max_upsilon']:.4f}, max ‖ẋ‖_V {report['max_velocity_norm']:.4f}, "
        f"min boundary margin {report['min_boundary_margin']:.5f}, V* scaled by {certificate.vstar_scale:.4f}"
    )
    return 0
