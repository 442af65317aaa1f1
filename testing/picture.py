"""A picture of one moment of a recorded run (the moment a check failed): the layout, every courier's footprint where
it was, the areas it held then (tinted in its colour), the couriers involved in red."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

__all__ = ["moment_picture"]


def moment_picture(recording: str | Path, layout_path: str | Path, t: float, out: str | Path, *,
                   couriers: Iterable[str] = (), title: str = "") -> Path:
    """Draw the run of ``recording`` (a merged recording) at time ``t`` on the layout at ``layout_path`` into the
    PNG ``out``; the couriers named in ``couriers`` are drawn red. Returns ``out``."""
    import numpy as np
    from matplotlib.patches import Polygon as PolygonPatch

    from minifab.agents.monitor.auditor import AuditGeometry, Auditor, load_audit_layout
    from minifab.agents.recording import Header, merge_recordings
    from minifab.agents.viz.layouts import draw_layout
    from minifab.agents.viz.plots import plt, save
    from minifab.layouts.geometry import footprint_corners

    layout = load_audit_layout(layout_path)
    auditor = Auditor(AuditGeometry.from_layout(layout))
    for record in merge_recordings([str(recording)]):
        if not isinstance(record, Header) and record.t > t:
            break
        auditor.feed(record)
    marked = set(couriers)
    poses, held = auditor.poses(), auditor.held()
    x0, y0, x1, y1 = layout.platen.bounds
    width = max(4.0, min(12.0, 5.0 * (x1 - x0) + 1.5))
    fig, ax = plt.subplots(figsize=(width, max(3.0, min(10.0, width * (y1 - y0) / (x1 - x0) + 1.2))))
    draw_layout(ax, layout, labels=True, domains=False)
    cmap = plt.get_cmap("tab10")
    areas = {area.id: area for area in layout.areas}
    for index, name in enumerate(sorted(poses)):
        colour = "red" if name in marked else cmap(index % 10)
        for area_id in sorted(held.get(name, ())):
            if area_id in areas:
                ax.add_patch(PolygonPatch(np.asarray(areas[area_id].polygon), closed=True, facecolor=colour,
                                          alpha=0.15, edgecolor=colour, lw=1.2, zorder=3))
        x, y, theta = poses[name]
        corners = footprint_corners(x, y, theta, tuple(layout.courier.footprint))
        ax.add_patch(PolygonPatch(np.asarray(corners), closed=True, facecolor=colour, edgecolor="black", lw=0.8,
                                  alpha=0.85, zorder=5))
        label = f"{name} holds {', '.join(sorted(held.get(name, ()))) or 'nothing'}"
        ax.annotate(label, (x, y), xytext=(4, 6), textcoords="offset points", fontsize=7, zorder=6)
    ax.set_title(title or f"t = {t:.3f} s", fontsize=9)
    return save(fig, out)
