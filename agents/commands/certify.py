"""`minifab certify SCENARIO.toml [--samples N] [--seed K] [--json OUT]`: certificate and Monte Carlo report.

Prints the certificate of the scenario's region and goal (scaled V*, ε_v, ε_w, every check with its worst value and
point) and runs N random savable starts (x uniform in 𝒫, ẋ uniform in ‖ẋ‖_V < 1, kept if the hybrid controller's
domain holds them) through the batched simulator (`minifab.control.batch`) with the scenario's control period and
duration: violations of (2), (3), (5) and of monotone sequencing (must be 0), and the settle-time distribution.
With a `[plant]` table the certificate is the plant's (derated envelope on the shrunk area, docs/plant.md) and the
Monte Carlo runs the ideal ẍ = u under it, judged against the real region.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from minifab.agents.errors import InputError
from minifab.control.certify import certify
from minifab.control.errors import ControlError
from minifab.layouts.scenario import load_scenario, resolve_scenario

#: Couriers per batched run (larger sample counts run in chunks).
CHUNK = 2000


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("certify", help="certify a scenario's region and Monte Carlo its savable starts")
    parser.add_argument("scenario", help="scenario TOML file (or a bundled scenario's name, e.g. example)")
    parser.add_argument("--samples", type=int, default=1000, metavar="N", help="random savable starts (default 1000)")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="random seed (default 0)")
    parser.add_argument("--json", metavar="OUT", help="write the report as JSON")
    parser.set_defaults(func=run)


def _certificate(scenario):
    try:
        if scenario.plant is None:
            return certify(scenario.domain, scenario.goal, scenario.params), None
        from minifab.control.robustness import certify_for_plant

        pc = certify_for_plant(scenario.domain, scenario.goal, scenario.params, scenario.plant,
                               scenario.control_period)
        return pc.certificate, pc
    except ControlError as error:
        raise InputError(f"{scenario.path}: area and goal cannot be certified: {error}") from None


def monte_carlo(certificate, samples: int, seed: int, duration: float, dt: float, domain=None) -> dict:
    """Violations and settle times over `samples` random savable starts (batched, chunks of CHUNK couriers)."""
    from minifab.control.batch import MODE_NAMES, BatchController
    from minifab.control.batch_sim import sample_savable_starts, simulate_batch

    rng = np.random.default_rng(seed)
    x, v, codes = sample_savable_starts(BatchController(certificate, 1), samples, rng)
    settle, violations = [], {}
    worst = {"max_upsilon": 0.0, "max_velocity_norm": 0.0, "min_margin": np.inf}
    steps, wall, cpu = 0, 0.0, 0.0
    from minifab.agents.progress import progress_bar

    bar = progress_bar(samples, "Monte Carlo", unit="start")
    for lo in range(0, samples, CHUNK):
        hi = min(samples, lo + CHUNK)
        batch = BatchController(certificate, hi - lo)
        t0 = time.process_time()
        result = simulate_batch(batch, x[lo:hi], v[lo:hi], duration, dt)
        cpu += time.process_time() - t0
        wall += result.seconds
        steps += result.steps * (hi - lo)
        bar(hi)
        for rule, count in result.violations().items():
            violations[rule] = violations.get(rule, 0) + count
        if domain is not None:  # judge (5) against the real region too
            margins = np.min(domain.beta(result.final_x), axis=1)
            violations["position (5), real region, final"] = violations.get(
                "position (5), real region, final", 0) + int(np.sum(margins < -1e-9))
        worst["max_upsilon"] = max(worst["max_upsilon"], float(result.max_upsilon.max()))
        worst["max_velocity_norm"] = max(worst["max_velocity_norm"], float(result.max_velocity_norm.max()))
        worst["min_margin"] = min(worst["min_margin"], float(result.min_margin.min()))
        settle.append(result.settled_at)
    bar.close()
    times = np.concatenate(settle)
    done = times[~np.isnan(times)]
    quantiles = {f"p{q}": float(np.percentile(done, q)) for q in (10, 50, 90, 99)} if len(done) else {}
    return {
        "samples": samples,
        "seed": seed,
        "duration": duration,
        "control_period": dt,
        "start_modes": {MODE_NAMES[int(c)]: int(np.sum(codes == c)) for c in np.unique(codes)},
        "violations": violations,
        "total_violations": int(sum(violations.values())),
        "worst": worst,
        "settle_time": {
            "settled": len(done),
            "not_settled": int(len(times) - len(done)),
            "min": float(done.min()) if len(done) else None,
            "mean": float(done.mean()) if len(done) else None,
            "max": float(done.max()) if len(done) else None,
            **quantiles,
        },
        "courier_steps": steps,
        "courier_steps_per_second": steps / wall if wall > 0 else None,
        "courier_steps_per_cpu_second": steps / cpu if cpu > 0 else None,
    }


def _point(p) -> str:
    return "—" if p is None else "(" + ", ".join(f"{c:.4g}" for c in p) + ")"


def run(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise InputError(f"--samples: must be ≥ 1, got {args.samples}")
    scenario = load_scenario(resolve_scenario(args.scenario))
    certificate, plant_cert = _certificate(scenario)
    c = certificate
    print(f"certificate for {scenario.path} (field {c.params.field!r}, goal {_point(c.goal)})")
    print(f"  V* = {_point(c.vstar)} (scaled by {c.vstar_scale:.4f}); ε_v = {c.eps_v:.4g}, ε_w = {c.eps_w:.4g}, "
          f"slab b = {c.slab:.4g}, λ_w = {c.clearance_rate:.4g}, U₁ = {c.feedforward_bound:.4f}, "
          f"sup ‖v̂‖_V = {c.speed_bound:.4f}")
    if plant_cert is not None:
        m = plant_cert.margin
        print(f"  plant: derating f(θ_max) = {plant_cert.derating:.4f}, rotation c_rot = {plant_cert.rotation:.4f}, "
              f"area shrunk by {m.translation:.4g} m / {m.angle:.4g} rad "
              + "(" + ", ".join(f"{k} {a:.3g}/{b:.3g}" for k, (a, b) in m.terms.items()) + ")")
    for check in c.checks:
        face = "" if check.face is None else f" face {check.face}"
        print(f"  [{'ok' if check.passed else 'FAIL'}] {check.name}: {check.value:.6g} vs {check.limit:.6g}{face} "
              f"at {_point(check.point)}")
    report = monte_carlo(c, args.samples, args.seed, scenario.duration, scenario.control_period,
                         scenario.domain if plant_cert is not None else None)
    s = report["settle_time"]
    print(f"Monte Carlo: {report['samples']} savable starts (seed {report['seed']}; start modes "
          + ", ".join(f"{k} {n}" for k, n in report["start_modes"].items())
          + f"), dt = {scenario.control_period:g} s, up to {scenario.duration:g} s")
    print("  violations: " + ", ".join(f"{k} {n}" for k, n in report["violations"].items())
          + f" — total {report['total_violations']}")
    w = report["worst"]
    print(f"  worst: max Υ(u) {w['max_upsilon']:.6f}, max ‖ẋ‖_V {w['max_velocity_norm']:.6f}, "
          f"min β {w['min_margin']:.3g}")
    if s["settled"]:
        print(f"  settle time: {s['settled']} settled, {s['not_settled']} not; min {s['min']:.4f} s, "
              f"p10 {s['p10']:.4f}, median {s['p50']:.4f}, p90 {s['p90']:.4f}, p99 {s['p99']:.4f}, "
              f"max {s['max']:.4f} s")
    else:
        print(f"  settle time: none of {report['samples']} settled within {scenario.duration:g} s")
    rate = report["courier_steps_per_second"]
    cpu = report["courier_steps_per_cpu_second"]
    print(f"  {report['courier_steps']:,} courier-steps, {rate:,.0f}/s wall, {cpu:,.0f}/s CPU")
    if args.json:
        out = {"scenario": scenario.path, "certificate": c.as_dict(), "monte_carlo": report}
        if plant_cert is not None:
            out["plant"] = plant_cert.as_dict()
        Path(args.json).write_text(json.dumps(out, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return 0 if report["total_violations"] == 0 else 1
