"""`minifab bench motion [--json OUT] [--check]`: settle time of both velocity fields vs a time-optimal lower bound.

The lower bound of a start (issue #3, part 2) is the larger of the per-axis minimum times (bang-coast-bang from the
start velocity with the axis' largest pure acceleration from Υ, `Envelope.axis_limits`, and its speed limit
1/√V_j) and ‖x* − x₀‖_V (since ‖ẋ‖_V ≤ 1). Settling is `Trace.settled_at` (1e-5 m, 1e-4 rad, 1e-3 speed).

Two suites: issue #3's `SUITE` (14 starts in the ±0.1 m box, unchanged) and issue #17's `EXTENDED_SUITE`, which adds
acute triangles, narrow corridors with the goal at one end and starts moving fast away from the goal (`AREAS`).
Both are reported against issue #17's goals (`TARGETS`); `--check` exits 1 if one fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
from pathlib import Path

from minifab.control.bounds import lower_bound
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import CertificationError
from minifab.control.hybrid import HybridController
from minifab.control.params import DEFAULT_PARAMS, ControllerParams
from minifab.control.simulate import simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)
FIELDS = ("paper", "fast")
#: Goals of issue #3: median and worst settle time over the lower bound for the fast field.
MEDIAN_GOAL, WORST_GOAL = 1.5, 2.0
#: Goals of issue #17 for the fast field, on both suites: median and worst ratio, and zero constraint violations.
TARGET_MEDIAN, TARGET_WORST = 1.25, 1.6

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

#: The areas of the extended suite: name → (domain, goal). The triangles have acute vertices (45°; 54°; 30°, where
#: the paper's field is refused); the corridors have the goal at one end.
AREAS: dict[str, tuple[ConvexDomain, tuple[float, float, float]]] = {
    "box": (BOX, GOAL),
    "right triangle": (ConvexDomain.from_polygon([[0, 0], [0.25, 0], [0, 0.25]], (-0.02, 0.02)), (0.05, 0.05, 0.0)),
    "acute triangle": (ConvexDomain.from_polygon([[0, 0], [0.3, 0], [0.15, 0.206]], (-0.02, 0.02)),
                       (0.15, 0.069, 0.0)),
    "30° triangle": (ConvexDomain.from_polygon([[0, 0], [0.3, 0], [0.3, 0.1732]], (-0.02, 0.02)), (0.2, 0.058, 0.0)),
    "corridor x": (ConvexDomain.from_polygon([[0, 0], [0.6, 0], [0.6, 0.06], [0, 0.06]], (-0.02, 0.02)),
                   (0.03, 0.03, 0.0)),
    "corridor y": (ConvexDomain.from_polygon([[0, 0], [0.05, 0], [0.05, 0.5], [0, 0.5]], (-0.02, 0.02)),
                   (0.025, 0.47, 0.0)),
}

#: Issue #17's suite: (area, name, x₀, ẋ₀); issue #3's `SUITE` in the box, then the new starts.
EXTENDED_SUITE: tuple[tuple[str, str, tuple[float, float, float], tuple[float, float, float]], ...] = (
    *(("box", name, x0, v0) for name, x0, v0 in SUITE),
    ("right triangle", "rest by 45° vertex x", (0.21, 0.02, 0.01), (0.0, 0.0, 0.0)),
    ("right triangle", "rest by 45° vertex y", (0.02, 0.21, -0.01), (0.0, 0.0, 0.0)),
    ("right triangle", "moving along hypotenuse", (0.15, 0.07, 0.0), (-0.5, 0.4, 0.0)),
    ("right triangle", "moving away", (0.08, 0.08, 0.0), (0.6, 0.5, 0.0)),
    ("acute triangle", "rest by base vertex", (0.03, 0.01, 0.0), (0.0, 0.0, 0.0)),
    ("acute triangle", "rest by apex", (0.15, 0.18, 0.01), (0.0, 0.0, 0.0)),
    ("acute triangle", "moving away", (0.17, 0.08, 0.0), (0.6, 0.3, 0.05)),
    ("30° triangle", "rest by 30° vertex", (0.04, 0.01, 0.0), (0.0, 0.0, 0.0)),
    ("30° triangle", "rest by right angle", (0.29, 0.16, -0.01), (0.0, 0.0, 0.0)),
    ("30° triangle", "moving away", (0.21, 0.06, 0.0), (-0.6, -0.2, 0.0)),
    ("corridor x", "rest at far end", (0.57, 0.03, 0.01), (0.0, 0.0, 0.0)),
    ("corridor x", "moving to goal", (0.5, 0.02, 0.0), (-0.8, 0.05, 0.0)),
    ("corridor x", "moving away fast", (0.15, 0.03, 0.0), (0.9, 0.0, 0.0)),
    ("corridor x", "rest at the side by the goal", (0.07, 0.005, 0.0), (0.0, 0.0, 0.0)),
    ("corridor y", "rest at far end", (0.025, 0.03, -0.01), (0.0, 0.0, 0.0)),
    ("corridor y", "moving away fast", (0.025, 0.35, 0.0), (0.0, -0.9, 0.0)),
    ("corridor y", "rest at the side, midway", (0.045, 0.25, 0.005), (0.0, 0.0, 0.0)),
    ("box", "moving away fast", (0.02, 0.01, 0.0), (0.9, 0.2, 0.0)),
    ("box", "moving away diagonal", (-0.03, -0.03, 0.005), (-0.6, -0.6, -0.1)),
)


def run_suite(field: str, *, dt: float = 1e-4, duration: float = 1.5, suite=SUITE, domain=BOX, goal=GOAL,
              params: ControllerParams = DEFAULT_PARAMS) -> dict:
    """Simulate every start of the suite with `field`; settle times, bounds, ratios and constraint figures."""
    params = dataclasses.replace(params, field=field)
    certificate = certify(domain, goal, params)
    rows = [_run_start(certificate, name, x0, v0, dt, duration) for name, x0, v0 in suite]
    return {"field": field, "certificate": {k: v for k, v in certificate.as_dict().items() if k != "checks"},
            "starts": rows, **_summary(rows)}


def run_extended(field: str, *, dt: float = 1e-4, duration: float = 1.5, suite=EXTENDED_SUITE, areas=None,
                 params: ControllerParams = DEFAULT_PARAMS) -> dict:
    """Simulate every start of the extended suite with `field`, each area certified once (refused areas: rows with
    `refused` set and no settle time; they count as neither settled nor unsettled)."""
    areas = AREAS if areas is None else areas
    params = dataclasses.replace(params, field=field)
    certificates, refusals = {}, {}
    for area in dict.fromkeys(a for a, _, _, _ in suite):
        domain, goal = areas[area]
        try:
            certificates[area] = certify(domain, goal, params)
        except CertificationError as error:
            refusals[area] = str(error)
    rows = []
    for area, name, x0, v0 in suite:
        if area in refusals:
            rows.append({"area": area, "name": name, "x0": list(x0), "v0": list(v0), "refused": refusals[area],
                         "lower_bound": lower_bound(x0, v0, areas[area][1], params), "settled_at": None,
                         "ratio": None})
            continue
        rows.append({"area": area, **_run_start(certificates[area], name, x0, v0, dt, duration)})
    return {
        "field": field,
        "areas": {a: ({"design": c.design, "field": c.params.field, "vstar": list(c.vstar), "slab": c.slab}
                      if (c := certificates.get(a)) is not None else {"refused": refusals[a]}) for a in areas
                  if a in certificates or a in refusals},
        "starts": rows, **_summary(rows),
    }


def _run_start(certificate, name, x0, v0, dt: float, duration: float) -> dict:
    goal, domain = certificate.goal, certificate.domain
    V = certificate.params.velocity_norm
    bound = lower_bound(x0, v0, goal, certificate.params)
    controller = HybridController(certificate)
    if controller.classify(x0, v0) is None:
        return {"name": name, "x0": list(x0), "v0": list(v0), "unsavable": True, "lower_bound": bound,
                "settled_at": None, "ratio": None}
    trace = simulate(controller, x0, v0, duration, dt)
    settled = trace.settled_at(goal)
    return {
        "name": name, "x0": list(x0), "v0": list(v0), "settled_at": settled, "lower_bound": bound,
        "ratio": settled / bound if settled is not None else None, "modes": trace.merged_modes(),
        "max_upsilon": float(trace.upsilon.max()), "max_velocity_norm": float(trace.velocity_norms(V).max()),
        "min_boundary_margin": float(trace.boundary_margins(domain).min()), "saturations": controller.saturations,
    }


def _summary(rows: list[dict]) -> dict:
    run = [r for r in rows if "refused" not in r]
    ratios = [r["ratio"] for r in run if r["ratio"] is not None]
    violations = sum(
        1 for r in run if "max_upsilon" in r and (
            r["max_upsilon"] > 1.0 + 1e-9 or r["max_velocity_norm"] > 1.0 + 1e-9 or r["min_boundary_margin"] < -1e-12)
    )
    return {
        "median_ratio": statistics.median(ratios) if ratios else None,
        "worst_ratio": max(ratios) if ratios and len(ratios) == len(run) else None,
        "unsettled": len(run) - len(ratios), "violations": violations, "refused": len(rows) - len(run),
    }


def targets(results: dict) -> list[tuple[str, bool]]:
    """Issue #17's goals for the fast field on both suites: (description, met) per target.

    `results` is `run_extended`'s output per field; the old suite is its first `len(SUITE)` starts (the box).
    """
    fast = results["fast"]["starts"]
    out = []
    for label, rows in (("old suite", fast[:len(SUITE)]), ("extended suite", fast)):
        s = _summary(rows)
        med, worst = s["median_ratio"], s["worst_ratio"]
        out.append((f"fast, {label}: median ratio ≤ {TARGET_MEDIAN:g} (got {_fmt(med, 3)})",
                    med is not None and med <= TARGET_MEDIAN))
        out.append((f"fast, {label}: worst ratio ≤ {TARGET_WORST:g} (got {_fmt(worst, 3)})",
                    worst is not None and worst <= TARGET_WORST))
        out.append((f"fast, {label}: zero violations, every start settled (got {s['violations']} violations, "
                    f"{s['unsettled']} unsettled, {s['refused']} refused)",
                    s["violations"] == 0 and s["unsettled"] == 0 and s["refused"] == 0))
    return out


def _fmt(value, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if value is not None else "—"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("motion", help="settle time of the paper and fast fields vs the lower bound")
    parser.add_argument("--dt", type=float, default=1e-4, help="control period, s (default 1e-4)")
    parser.add_argument("--duration", type=float, default=1.5, help="simulated time per start, s (default 1.5)")
    parser.add_argument("--json", metavar="OUT", help="write the figures as JSON")
    parser.add_argument("--check", action="store_true", help="exit 1 unless every target is met (PASS/FAIL each)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    results = {f: run_extended(f, dt=args.dt, duration=args.duration) for f in FIELDS}
    print(f"settle time (1e-5 m, 1e-4 rad, 1e-3 speed) vs lower bound, dt = {args.dt:g} s")
    print("areas (certified design per field; paper refusals shown as —):")
    for area in AREAS:
        cells = [f"{f} {results[f]['areas'][area].get('design', '—')}" for f in FIELDS if area in results[f]["areas"]]
        print(f"  {area}: " + ", ".join(cells))
    width = max(len(f"{a}: {n}") for a, n, _, _ in EXTENDED_SUITE)
    header = f"{'start':<{width}}  {'bound s':>8}  " + "  ".join(f"{f + ' s':>8} {'ratio':>6}" for f in FIELDS)
    for label, lo, hi in (("issue #3 suite (±0.1 m box, unchanged)", 0, len(SUITE)),
                          ("added by issue #17", len(SUITE), len(EXTENDED_SUITE))):
        print(f"\n{label}")
        print(header)
        for i in range(lo, hi):
            area, name, _, _ = EXTENDED_SUITE[i]
            bound = results[FIELDS[0]]["starts"][i]["lower_bound"]
            cells = []
            for f in FIELDS:
                row = results[f]["starts"][i]
                t = row["settled_at"]
                mark = "refused" if "refused" in row else "—"
                cells.append(f"{t:8.4f} {row['ratio']:6.2f}" if t is not None else f"{mark:>8} {'—':>6}")
            title = name if area == "box" and i < len(SUITE) else f"{area}: {name}"
            print(f"{title:<{width}}  {bound:8.4f}  " + "  ".join(cells))
    summaries = {}
    print()
    for label, n in (("old suite", len(SUITE)), ("extended suite", len(EXTENDED_SUITE))):
        for f in FIELDS:
            s = _summary(results[f]["starts"][:n])
            summaries[f"{f}, {label}"] = s
            refused = f", refused {s['refused']} (area not certified)" if s["refused"] else ""
            worst = _fmt(s["worst_ratio"]) if s["worst_ratio"] is not None or not s["unsettled"] else "— (unsettled)"
            print(f"{f}, {label} ({n} starts): median ratio {_fmt(s['median_ratio'])}, worst {worst}, "
                  f"violations {s['violations']}, unsettled {s['unsettled']}{refused}")
    checks = targets(results)
    print()
    for text, ok in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {text}")
    if args.json:
        out = {"dt": args.dt, "duration": args.duration, "fields": results, "summaries": summaries,
               "targets": [{"target": text, "met": ok} for text, ok in checks],
               "goal": {"median": TARGET_MEDIAN, "worst": TARGET_WORST},
               "goal_met": all(ok for _, ok in checks)}
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 1 if args.check and not all(ok for _, ok in checks) else 0
