"""A stop-controller run (issue #3 part 1): the start of the issue (Σδ ≈ 1.5) and a curved per-axis stop."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from minifab.agents.viz.plots import MODE_COLOURS, draw_domain, draw_field, draw_trace, save
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.hybrid import HybridController
from minifab.control.simulate import simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], [-0.02, 0.02])
GOAL = (0.0, 0.0, 0.0)
#: Starts only Φ_S accepts: the issue's corner example (straight stop) and one whose straight stop would cross
#: x = 0.1 (Σδ ≈ 1.09; the curved per-axis stop brakes x harder than y).
STOP_RUNS = {
    "S1": ((0.091, 0.091, 0.0), (0.7, 0.7, 0.0)),
    "S2": ((0.096, 0.08, 0.0), (0.5, 0.6, 0.0)),
}
LABELS = {"s": "s: stop Φ_S", "j": "j: join", "vw": "vw: Φ_V in N_w", "v": "v: Φ_V in N_v"}


def stop_traces(dt: float = 1e-4, duration: float = 0.6):
    certificate = certify(BOX, GOAL)
    runs = {}
    for name, (x0, v0) in STOP_RUNS.items():
        controller = HybridController(certificate)
        runs[name] = (simulate(controller, x0, v0, duration, dt), controller.stop_plan)
    return certificate, runs


def make(out_dir: Path) -> list[Path]:
    certificate, runs = stop_traces()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.6))
    for ax, zoom in zip(axes, (False, True), strict=True):
        draw_domain(ax, BOX)
        if not zoom:
            draw_field(ax, certificate.field, BOX, n=15)
        for name, (trace, plan) in runs.items():
            draw_trace(ax, trace, marker_every=0.001 if zoom else 0.005, label=name)
            if plan is not None:
                ax.plot(*plan.stop_point[:2], "x", color=MODE_COLOURS["s"], ms=8, mew=1.5)
                if zoom:
                    ax.annotate(f"{plan.kind} stop point", plan.stop_point[:2], textcoords="offset points",
                                xytext=(-40, -14), fontsize=8, color=MODE_COLOURS["s"])
        ax.plot(*GOAL[:2], "k*", ms=12)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if zoom:
            ax.set_xlim(0.075, 0.1015)
            ax.set_ylim(0.075, 0.1015)
            ax.set_title("near the corner (+ every 1 ms; × = planned stop point)", fontsize=10)
        else:
            for code, colour in MODE_COLOURS.items():
                ax.plot([], [], color=colour, label=LABELS[code])
            ax.legend(loc="lower left", fontsize=8)
            ax.set_title("s → j → v from starts outside Σδ < 1 (+ every 5 ms)", fontsize=10)
    return [save(fig, Path(out_dir) / "stop-controller.png")]
