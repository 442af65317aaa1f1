"""Figures 2 and 3 of the paper, regenerated from minifab's controller."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from minifab.agents.viz.plots import MODE_COLOURS, draw_domain, draw_field, draw_trace, save
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.field import PaperField
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams
from minifab.control.simulate import simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], [-0.02, 0.02])
GOAL = (0.0, 0.0, 0.0)

#: Figure 3's three starts: A wrong way near a boundary, B too fast toward the goal, C roughly perpendicular.
FIGURE3_RUNS = {
    "A": ((0.085, 0.02, 0.01), (0.55, 0.15, 0.05)),
    "B": ((-0.07, 0.07, 0.0), (0.566, -0.651, 0.0)),
    "C": ((-0.005, -0.02, 0.0), (0.697, 0.352, 0.0)),
}


def figure3_traces(dt: float = 1e-4, duration: float = 0.6):
    certificate = certify(BOX, GOAL)
    return certificate, {
        name: simulate(HybridController(certificate), x0, v0, duration, dt) for name, (x0, v0) in FIGURE3_RUNS.items()
    }


def make(out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
    for ax, alpha in zip(axes, [(0.05, 0.05, 0.01), (0.02, 0.08, 0.01)], strict=True):
        certificate = certify(BOX, GOAL, ControllerParams(alpha=alpha))
        draw_domain(ax, BOX)
        draw_field(ax, PaperField(GOAL, alpha, certificate.vstar), BOX, n=21)
        ax.set_title(f"v̂ of eq. (9)–(10): α₁ = {alpha[0] * 100:g} cm, α₂ = {alpha[1] * 100:g} cm")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    paths.append(save(fig, out_dir / "figure2-vector-field.png"))

    certificate, traces = figure3_traces()
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    draw_domain(ax, BOX)
    draw_field(ax, certificate.field, BOX, n=15)
    for name, trace in traces.items():
        draw_trace(ax, trace, label=name)
    ax.plot(*GOAL[:2], "k*", ms=12)
    ax.annotate("G", GOAL[:2], textcoords="offset points", xytext=(5, -12), weight="bold")
    for code, colour in MODE_COLOURS.items():
        ax.plot([], [], color=colour, label={"s": "s: stop", "j": "j: join", "vw": "vw: Φ_V in N_w",
                                             "v": "v: Φ_V in N_v"}[code])
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Figure 3: runs A, B, C (+ every 5 ms), boundary dashed")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    paths.append(save(fig, out_dir / "figure3-traces.png"))
    return paths
