"""`minifab bench motion [--json OUT]`: settle time of both velocity fields against a time-optimal lower bound.

The lower bound of a start (issue #3, part 2) is the larger of the per-axis minimum times (bang-coast-bang from the
start velocity with the axis' largest pure acceleration from Υ, `Envelope.axis_limits`, and its speed limit
1/√V_j) and ‖x* − x₀‖_V (since ‖ẋ‖_V ≤ 1). Settling is `Trace.settled_at` (1e-5 m, 1e-4 rad, 1e-3 speed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
from pathlib import Path

import numpy as np

from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.hybrid import HybridController
from minifab.control.params import DEFAULT_PARAMS, ControllerParams
from minifab.control.simulate import simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)
FIELDS = ("paper", "fast")
#: Goals of issue #3: median and worst settle time over the lower bound for the fast field.
MEDIAN_GOAL, WORST_GOAL = 1.5, 2.0

#: The fixed suite: (name, x₀, ẋ₀) in the ±0.1 m, ±0.02 rad box with the goal at the origin.
SUITE: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float]], ...] = (
    ("rest +x edge", (0.09, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ("rest −y edge", (0.0, -0.09, 0.005), (0.0, 0.0, 0.0)),
    ("rest corner", (0.09, 0.09, 0.01), (0.0, 0.0, 0.0)),
    ("rest far corner θ", (-0.09, -0.09, -0.018), (0.0, 0.0, 0.0)),
    ("rest off-diagonal", (-0.05, 0.08, -0.015), (0.0, 0.0, 0.0)),
    ("rest skewed", (-0.09, -0.03, 0.005), (0.0, 0.0, 0.0)),
    ("rest near", (0.03, 0.02, 0.0), (0.0, 0.0, 0.0)),
    ("rest mixed", (0.06, -0.07, 0.012), (0.0, 0.0, 0.0)),
    ("moving: sim example", (0.05, 0.06, 0.01), (0.3, 0.5, -0.1)),
    ("moving: crossing", (0.08, -0.05, 0.01), (-0.6, 0.3, 0.05)),
    ("A: wrong way at edge", (0.09, 0.0, 0.0), (0.5, 0.0, 0.0)),
    ("B: too fast to goal", (0.06, 0.06, 0.0), (-0.6, -0.6, 0.0)),
    ("C: perpendicular", (0.05, -0.08, 0.0), (0.0, 0.8, 0.0)),
    ("stop: Σδ≈1.5 corner", (0.091, 0.091, 0.0), (0.7, 0.7, 0.0)),
)


def axis_minimum_time(error: float, speed: float, accel: float, vmax: float) -> float:
    """Minimum time to bring one axis from error e, velocity ẋ to (0, 0) with |u| ≤ A, |ẋ| ≤ v_max."""
    d, v = -error, speed  # displacement still to go, and the velocity along it
    if d < 0.0:
        d, v = -d, -v
    if v < 0.0:  # moving away: stop first (distance v²/2A the wrong way), then a rest-to-rest move
        return -v / accel + axis_minimum_time(-(d + v * v / (2.0 * accel)), 0.0, accel, vmax)
    stopping = v * v / (2.0 * accel)
    if stopping > d:  # overshoot unavoidable: stop, then come back from rest
        return v / accel + axis_minimum_time(stopping - d, 0.0, accel, vmax)
    peak = math.sqrt(accel * d + 0.5 * v * v)
    if peak <= vmax:
        return (peak - v) / accel + peak / accel
    cruise = d - (vmax * vmax - v * v) / (2.0 * accel) - vmax * vmax / (2.0 * accel)
    return (vmax - v) / accel + vmax / accel + cruise / vmax


def lower_bound(x0, v0, goal, params: ControllerParams = DEFAULT_PARAMS) -> float:
    """max(per-axis bang-coast-bang minimum times, ‖x* − x₀‖_V)."""
    A = params.envelope.axis_limits()
    V = np.asarray(params.velocity_norm)
    e = np.asarray(x0, dtype=float) - np.asarray(goal, dtype=float)
    per_axis = max(axis_minimum_time(float(e[j]), float(v0[j]), float(A[j]), 1.0 / math.sqrt(V[j])) for j in range(3))
    return max(per_axis, float(np.sqrt(np.sum(V * e * e))))


def run_suite(field: str, *, dt: float = 1e-4, duration: float = 1.5, suite=SUITE, domain=BOX, goal=GOAL,
              params: ControllerParams = DEFAULT_PARAMS) -> dict:
    """Simulate every start of the suite with `field`; settle times, bounds, ratios and constraint figures."""
    params = dataclasses.replace(params, field=field)
    certificate = certify(domain, goal, params)
    V = params.velocity_norm
    rows = []
    for name, x0, v0 in suite:
        controller = HybridController(certificate)
        trace = simulate(controller, x0, v0, duration, dt)
        settled = trace.settled_at(goal)
        bound = lower_bound(x0, v0, goal, params)
        rows.append({
            "name": name, "x0": list(x0), "v0": list(v0), "settled_at": settled, "lower_bound": bound,
            "ratio": settled / bound if settled is not None else None, "modes": trace.merged_modes(),
            "max_upsilon": float(trace.upsilon.max()), "max_velocity_norm": float(trace.velocity_norms(V).max()),
            "min_boundary_margin": float(trace.boundary_margins(domain).min()), "saturations": controller.saturations,
        })
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    violations = sum(
        1 for r in rows
        if r["max_upsilon"] > 1.0 + 1e-9 or r["max_velocity_norm"] > 1.0 + 1e-9 or r["min_boundary_margin"] < -1e-12
    )
    return {
        "field": field, "certificate": {k: v for k, v in certificate.as_dict().items() if k != "checks"},
        "starts": rows, "median_ratio": statistics.median(ratios) if ratios else None,
        "worst_ratio": max(ratios) if len(ratios) == len(rows) else None,
        "unsettled": len(rows) - len(ratios), "violations": violations,
    }


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("motion", help="settle time of the paper and fast fields vs the lower bound")
    parser.add_argument("--dt", type=float, default=1e-4, help="control period, s (default 1e-4)")
    parser.add_argument("--duration", type=float, default=1.5, help="simulated time per start, s (default 1.5)")
    parser.add_argument("--json", metavar="OUT", help="write the figures as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    results = {f: run_suite(f, dt=args.dt, duration=args.duration) for f in FIELDS}
    names = [name for name, _, _ in SUITE]
    width = max(len(n) for n in names)
    header = f"{'start':<{width}}  {'bound s':>8}  " + "  ".join(f"{f + ' s':>8} {'ratio':>6}" for f in FIELDS)
    print(f"settle time (1e-5 m, 1e-4 rad, 1e-3 speed) vs lower bound, ±0.1 m box, dt = {args.dt:g} s")
    print(header)
    for i, name in enumerate(names):
        bound = results[FIELDS[0]]["starts"][i]["lower_bound"]
        cells = []
        for f in FIELDS:
            row = results[f]["starts"][i]
            t = row["settled_at"]
            cells.append(f"{t:8.4f} {row['ratio']:6.2f}" if t is not None else f"{'—':>8} {'—':>6}")
        print(f"{name:<{width}}  {bound:8.4f}  " + "  ".join(cells))
    for f in FIELDS:
        r = results[f]
        med = f"{r['median_ratio']:.2f}" if r["median_ratio"] is not None else "—"
        worst = f"{r['worst_ratio']:.2f}" if r["worst_ratio"] is not None else "— (unsettled starts)"
        print(f"{f}: median ratio {med}, worst {worst}, violations {r['violations']}, unsettled {r['unsettled']}")
    fast = results["fast"]
    print(f"goal (fast): median ≤ {MEDIAN_GOAL:g}, worst ≤ {WORST_GOAL:g}, zero violations")
    if args.json:
        out = {"dt": args.dt, "duration": args.duration, "fields": results,
               "goal": {"median": MEDIAN_GOAL, "worst": WORST_GOAL},
               "goal_met": bool(fast["median_ratio"] is not None and fast["median_ratio"] <= MEDIAN_GOAL
                                and fast["worst_ratio"] is not None and fast["worst_ratio"] <= WORST_GOAL
                                and fast["violations"] == 0)}
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0
