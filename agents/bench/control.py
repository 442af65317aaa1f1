"""`minifab bench control [--json OUT]`: microseconds per control step of the full hybrid controller."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from minifab.agents.targets import Target, add_check_option, exit_status, report, targets_json
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.hybrid import HybridController

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
TARGET_US = 25.0
TARGET_BATCH = 1_000_000


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("control", help="µs per step of the hybrid controller (one courier)")
    parser.add_argument("--steps", type=int, default=20000, help="control steps per repetition (default 20000)")
    parser.add_argument("--repeat", type=int, default=5, help="repetitions; the median is reported (default 5)")
    parser.add_argument("--json", metavar="OUT", help="write the figures as JSON")
    add_check_option(parser)
    parser.set_defaults(func=run)


def single_courier_us_per_step(steps: int, repeat: int, seed: int = 0) -> dict:
    """Closed-loop steps (controller + ZOH integration) from random starts in the join domain; µs per step."""
    certificate = certify(BOX, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(seed)
    dt = 1e-4
    per_mode: dict[str, float] = {}
    totals = []
    for _ in range(repeat):
        while True:
            x = [float(rng.uniform(-0.08, 0.08)), float(rng.uniform(-0.08, 0.08)), float(rng.uniform(-0.015, 0.015))]
            v = [float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.1, 0.1))]
            controller = HybridController(certificate)
            if controller.classify(x, v) == "j":
                break
        half = 0.5 * dt * dt
        step = controller.step
        t0 = time.perf_counter()
        for _ in range(steps):
            out = step(x, v)
            u = out.u
            x = [x[0] + v[0] * dt + half * u[0], x[1] + v[1] * dt + half * u[1], x[2] + v[2] * dt + half * u[2]]
            v = [v[0] + dt * u[0], v[1] + dt * u[1], v[2] + dt * u[2]]
        totals.append((time.perf_counter() - t0) / steps * 1e6)
    # Per-mode cost on fixed states: a join step (domain checks included) and a velocity-controller step.
    controller = HybridController(certificate)
    for code, (x, v) in {"j": ([0.05, 0.05, 0.0], [0.4, 0.3, 0.0]), "v": ([0.05, 0.03, 0.0], None)}.items():
        if v is None:
            v = [float(c) for c in certificate.field.velocity(x)]
        mode = code  # forced: from mode None this state would start in Φ_S (activation uses `join_accepts`)
        t0 = time.perf_counter()
        for _ in range(steps):
            controller.mode = mode
            controller.step(x, v)
        per_mode[code] = (time.perf_counter() - t0) / steps * 1e6
    return {
        "us_per_step": statistics.median(totals),
        "us_per_step_runs": totals,
        "us_per_step_join_only": per_mode["j"],
        "us_per_step_velocity_only": per_mode["v"],
        "target_us": TARGET_US,
        "core_share_at_1khz": statistics.median(totals) * 1e-6 * 1000,
    }


def run(args: argparse.Namespace) -> int:
    figures = {"single": single_courier_us_per_step(args.steps, args.repeat)}
    from minifab.control.batch_sim import batch_throughput

    figures["batched"] = batch_throughput(certify(BOX, (0.0, 0.0, 0.0)), couriers=1000, steps=2000)
    s = figures["single"]
    print(f"hybrid controller, one courier: {s['us_per_step']:.2f} µs/step closed loop (median of {args.repeat}; "
          f"target ≤ {TARGET_US:g} µs) → {100 * s['core_share_at_1khz']:.2f} % of a core at 1 kHz")
    print(f"  join step {s['us_per_step_join_only']:.2f} µs, velocity-controller step "
          f"{s['us_per_step_velocity_only']:.2f} µs (including domain checks)")
    b = figures["batched"]
    print(f"batched (numpy), {b['couriers']} couriers: {b['courier_steps_per_second']:,.0f} courier-steps/s "
          f"({b['courier_steps_per_cpu_second']:,.0f} per CPU second; target ≥ {TARGET_BATCH:,})")
    checks = [Target(f"one courier: ≤ {TARGET_US:g} µs per control step", f"{s['us_per_step']:.2f} µs",
                     s["us_per_step"] <= TARGET_US),
              Target(f"batched: ≥ {TARGET_BATCH:,} courier-steps per CPU second",
                     f"{b['courier_steps_per_cpu_second']:,.0f}", b["courier_steps_per_cpu_second"] >= TARGET_BATCH)]
    report(checks)
    figures["targets"] = targets_json(checks)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    return exit_status(checks, args.check)
