"""The paper field (eq. 9) and the fast family's certified field (the direct field where it certifies,
docs/control.md) side by side, and their settle traces."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from minifab.agents.viz.plots import draw_domain, draw_field, save
from minifab.control.bounds import lower_bound
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams
from minifab.control.simulate import simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], [-0.02, 0.02])
GOAL = (0.0, 0.0, 0.0)
START = ((0.09, -0.06, 0.012), (0.0, 0.0, 0.0))
COLOURS = {"paper": "tab:orange", "fast": "tab:blue"}


def make(out_dir: Path) -> list[Path]:
    certificates = {kind: certify(BOX, GOAL, ControllerParams(field=kind)) for kind in ("paper", "fast")}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
    for ax, (kind, c) in zip(axes, certificates.items(), strict=True):
        draw_domain(ax, BOX)
        draw_field(ax, c.field, BOX, n=21)
        vs = ", ".join(f"{v:.3g}" for v in c.vstar)
        ax.set_title(f"{kind} field, certified V* = ({vs})", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    paths = [save(fig, Path(out_dir) / "fields-side-by-side.png")]

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.4))
    e = np.linspace(0.0, 0.1, 801)
    bound = lower_bound(*START, GOAL)
    for kind, c in certificates.items():
        X = np.zeros((len(e), 3))
        X[:, 0] = e
        ax.plot(e * 1000, -c.field.velocity(X)[:, 0], color=COLOURS[kind], label=f"{kind}: |v̂_x| along x")
        trace = simulate(HybridController(c), *START, 0.7, 1e-4)
        err = np.abs(trace.x - np.asarray(GOAL))
        settled = trace.settled_at(GOAL)
        label = f"{kind}: settles at {settled * 1000:.0f} ms ({settled / bound:.2f}× bound)" if settled else kind
        bx.semilogy(trace.t * 1000, np.maximum(err[:, 0], 1e-9), color=COLOURS[kind], label=label)
        bx.semilogy(trace.t * 1000, np.maximum(np.linalg.norm(trace.v, axis=1), 1e-9), ":", color=COLOURS[kind])
    ax.axhline(1.0, color="0.5", ls="--", lw=0.8)
    ax.set_xlabel("|x − x*| [mm]")
    ax.set_ylabel("field speed [m/s]")
    ax.set_title("speed profile along x (y = θ = 0); dashed: ‖ẋ‖_V limit", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    bx.axhline(1e-5, color="0.5", ls="--", lw=0.8)
    bx.axvline(bound * 1000, color="k", ls="--", lw=0.8, label=f"lower bound {bound * 1000:.0f} ms")
    bx.set_xlabel("t [ms]")
    bx.set_ylabel("|x − x*| [m] (solid), ‖ẋ‖ [m/s] (dotted)")
    bx.set_title(f"settling from x₀ = {START[0]} at rest", fontsize=10)
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3, which="both")
    paths.append(save(fig, Path(out_dir) / "fields-settle.png"))
    return paths
