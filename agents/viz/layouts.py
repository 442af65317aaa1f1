"""Drawings of layouts (`minifab layout show`) and of chained runs through them (`minifab sim-route --plot`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.patches import FancyArrowPatch, Rectangle
from matplotlib.patches import Polygon as PolygonPatch

from minifab.agents.viz.plots import plt, save
from minifab.layouts.model import Layout

AREA_COLOURS = plt.get_cmap("tab10").colors


def _ring(points) -> np.ndarray:
    pts = np.asarray(points)
    return np.vstack([pts, pts[:1]])


def draw_layout(ax, layout: Layout, *, labels: bool = True, domains: bool = True) -> None:
    """Platen tiles (grey), areas (coloured outlines), their domains (dashed), the domains' overlaps (hatched),
    stations (squares), transition goals (dots) with arrows for each allowed direction."""
    for x0, y0, x1, y1 in layout.tiles:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.92", edgecolor="0.6", lw=0.8, zorder=0))
    centres = {}
    for index, area in enumerate(layout.areas):
        colour = AREA_COLOURS[index % len(AREA_COLOURS)]
        ring = _ring(area.polygon)
        ax.plot(ring[:, 0], ring[:, 1], "-", color=colour, lw=1.6, zorder=2)
        if domains:
            d = _ring(area.domain.polygon)
            ax.plot(d[:, 0], d[:, 1], "--", color=colour, lw=0.8, zorder=2)
        c = area.shape.centroid
        centres[area.id] = (c.x, c.y)
        if labels:
            top = area.domain.shapely_polygon().bounds[3]
            ax.annotate(
                area.id,
                (c.x, c.y + 0.6 * (top - c.y)),
                color=colour,
                fontsize=8,
                ha="center",
                va="center",
                weight="bold",
                zorder=5,
            )
    drawn: set[frozenset[str]] = set()
    for t in layout.transitions:
        pair = frozenset((t.source, t.target))
        if pair not in drawn:
            drawn.add(pair)
            ax.add_patch(
                PolygonPatch(
                    np.asarray(t.overlap),
                    closed=True,
                    facecolor="tab:green",
                    alpha=0.25,
                    hatch="///",
                    edgecolor="tab:green",
                    lw=0.5,
                    zorder=1,
                )
            )
            ax.plot(t.goal[0], t.goal[1], "o", color="tab:green", ms=3.5, zorder=4)
        start = np.asarray(centres[t.source])
        goal = np.asarray(t.goal[:2])
        tip = start + 0.85 * (goal - start)
        ax.add_patch(
            FancyArrowPatch(
                tuple(start + 0.35 * (goal - start)),
                tuple(tip),
                arrowstyle="-|>",
                mutation_scale=8,
                color="0.25",
                lw=0.7,
                zorder=3,
            )
        )
    for station in layout.stations:
        x, y, _ = station.pose
        w, d = layout.courier.footprint
        ax.add_patch(
            Rectangle((x - w / 2, y - d / 2), w, d, facecolor="none", edgecolor="tab:red", lw=0.8, ls=":", zorder=3)
        )
        ax.plot(x, y, "s", color="tab:red", ms=4, zorder=4)
        if labels:
            ax.annotate(
                station.id, (x, y), textcoords="offset points", xytext=(4, -10), fontsize=7, color="tab:red", zorder=5
            )
    x0, y0, x1, y1 = layout.platen.bounds
    pad = 0.03 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _figure_for(layout: Layout, scale: float = 5.0):
    x0, y0, x1, y1 = layout.platen.bounds
    width = max(4.0, min(14.0, scale * (x1 - x0) + 1.5))
    height = max(3.0, min(12.0, width * (y1 - y0) / (x1 - x0) + 1.2))
    return plt.subplots(figsize=(width, height))


def plot_layout(layout: Layout, path: str | Path) -> Path:
    fig, ax = _figure_for(layout)
    draw_layout(ax, layout)
    ax.set_title(
        f"layout {layout.name!r}: platen, areas (solid), domains (dashed), overlaps, stations, transitions", fontsize=9
    )
    return save(fig, path)


def plot_chain_run(layout: Layout, run, area_ids, path: str | Path, *, title: str = "") -> Path:
    """The chained run's xy trace over the layout, coloured by the active area, hand-overs marked."""
    fig, ax = _figure_for(layout)
    draw_layout(ax, layout, labels=True, domains=True)
    xs = np.vstack([run.trace.x, run.trace.final_x])
    legs = np.append(run.legs, run.legs[-1])
    index = {a.id: i for i, a in enumerate(layout.areas)}
    for leg, area_id in enumerate(area_ids):
        mask = legs == leg
        if mask.any():
            seg = xs[mask]
            ax.plot(seg[:, 0], seg[:, 1], "-", lw=2.0, color=AREA_COLOURS[index[area_id] % len(AREA_COLOURS)], zorder=6)
    for t, leg in run.handovers[1:]:
        i = min(round(t / run.trace.dt), len(xs) - 1)
        ax.plot(xs[i, 0], xs[i, 1], "k|", ms=10, mew=1.5, zorder=7)
        ax.annotate(
            f"{area_ids[leg]} @ {t:.3f} s", xs[i, :2], textcoords="offset points", xytext=(4, 6), fontsize=7, zorder=7
        )
    ax.set_title(title or "chained run (colour = active area, | = hand-over)", fontsize=9)
    return save(fig, path)
