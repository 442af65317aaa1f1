"""Matplotlib (Agg) drawings shared by the CLI: domains, traces with mode codes, vector fields."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

MODE_COLOURS = {"s": "tab:red", "j": "tab:orange", "vw": "tab:purple", "v": "tab:blue"}


def draw_domain(ax, domain, **style) -> None:
    """The translation polygon of a convex domain, dashed by default."""
    poly = np.vstack([domain.polygon, domain.polygon[0]])
    ax.plot(poly[:, 0], poly[:, 1], style.pop("ls", "--"), color=style.pop("color", "k"), lw=style.pop("lw", 1.0),
            **style)


def draw_trace(ax, trace, *, marker_every: float = 0.005, label: str | None = None, annotate: bool = True) -> None:
    """Position trace coloured by mode, markers every `marker_every` s, switch codes annotated."""
    xs = np.vstack([trace.x, trace.final_x])
    modes = [*trace.modes, trace.modes[-1]] if trace.modes else []
    start = 0
    for i in range(1, len(modes) + 1):
        if i == len(modes) or modes[i] != modes[start]:
            seg = xs[start : i + 1]
            ax.plot(seg[:, 0], seg[:, 1], "-", color=MODE_COLOURS.get(modes[start], "k"), lw=1.4)
            start = i
    stride = max(1, round(marker_every / trace.dt))
    ax.plot(xs[::stride, 0], xs[::stride, 1], "+", color="k", ms=4, mew=0.8)
    if annotate:
        for t, code in trace.switches():
            i = min(round(t / trace.dt), len(xs) - 1)
            ax.annotate(code, xs[i, :2], textcoords="offset points", xytext=(4, 4), fontsize=8)
    if label:
        ax.annotate(label, xs[0, :2], textcoords="offset points", xytext=(-12, -12), fontsize=11, weight="bold")


def draw_field(ax, field, domain, *, n: int = 17) -> None:
    poly = np.asarray(domain.polygon)
    gx = np.linspace(poly[:, 0].min(), poly[:, 0].max(), n)
    gy = np.linspace(poly[:, 1].min(), poly[:, 1].max(), n)
    X, Y = np.meshgrid(gx, gy)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, field.goal[2])])
    vel = field.velocity(P)
    ax.quiver(P[:, 0], P[:, 1], vel[:, 0], vel[:, 1], color="0.35", angles="xy", width=0.003)


def save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_run(trace, certificate, path: str | Path, *, title: str = "") -> Path:
    """A run: the xy trace in its domain beside x, θ and Υ(u) against time."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8))
    draw_domain(ax, certificate.domain)
    draw_field(ax, certificate.field, certificate.domain, n=13)
    draw_trace(ax, trace)
    ax.plot(*certificate.goal[:2], "k*", ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "position trace (colour = mode)")
    t = trace.t
    e = trace.x - np.asarray(certificate.goal)
    bx.plot(t, e[:, 0], label="x − x* [m]")
    bx.plot(t, e[:, 1], label="y − y* [m]")
    bx.plot(t, e[:, 2], label="θ − θ* [rad]")
    bx.plot(t, trace.upsilon * 0.1, ":", label="Υ(u) × 0.1")
    bx.set_xlabel("t [s]")
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3)
    return save(fig, path)
