"""Replays of recordings: frames sampled on a fixed time grid, the animation (GIF/MP4) and the path plot.

Used by `minifab replay` and `minifab demo`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from minifab.agents.errors import InputError
from minifab.agents.monitor.auditor import AuditGeometry, Auditor
from minifab.agents.recording import Header, State, merge_recordings
from minifab.layouts.geometry import footprint_corners
from minifab.layouts.model import Layout

#: Resolution and width of animations: 1050 px wide, labels readable (issue 15).
GIF_DPI = 100.0
GIF_WIDTH_IN = 10.5
#: Seconds of path drawn behind each courier in an animation.
TRAIL_S = 2.0


@dataclass(frozen=True)
class Frame:
    t: float
    poses: dict[str, tuple[float, float, float]]
    held: dict[str, frozenset[str]]
    flagged: frozenset[str]
    missions: int
    violations: int


@dataclass
class Replay:
    header: Header
    frames: list[Frame]
    paths: dict[str, list[tuple[float, float]]]
    marks: list[tuple[float, float, str]]  # x, y, label of first offending events
    summary: dict


def sample(files: list[str], layout: Layout, *, fps: float, speed: float, max_frames: int,
           path_step: float = 0.002) -> Replay:
    """Replay ``files`` through an Auditor, taking a `Frame` every ``speed / fps`` seconds of run."""
    t0, t1 = math.inf, -math.inf
    first_state: dict[str, float] = {}
    for record in merge_recordings(files):  # first pass: the time span (two passes keep memory bounded)
        if not isinstance(record, Header):
            t0, t1 = min(t0, record.t), max(t1, record.t)
            if isinstance(record, State):
                first_state.setdefault(record.courier, record.t)
    if first_state:
        t0 = max(first_state.values())  # frames start once every courier has a state: no empty first frame
    if t0 > t1:
        raise InputError(f"{files[0]}: the recording has no records after its header: nothing to replay")
    records = merge_recordings(files)
    header = next(records)
    assert isinstance(header, Header)
    auditor = Auditor(AuditGeometry.from_layout(layout))
    auditor.feed(header)
    step = speed / fps
    count = max(2, math.floor((t1 - t0) / step) + 1)
    if count > max_frames:
        step = (t1 - t0) / (max_frames - 1)
        count = max_frames
    frames: list[Frame] = []
    paths: dict[str, list[tuple[float, float]]] = {name: [] for name in header.couriers}
    next_t = t0

    def snap(t: float) -> None:
        flagged = frozenset(auditor.colliding() | auditor.violating())
        frames.append(Frame(t, auditor.poses(), auditor.held(), flagged, auditor.counts["missions_completed"],
                            auditor.violations))

    for record in records:
        while record.t > next_t and len(frames) < count:
            snap(next_t)
            next_t = t0 + len(frames) * step
        auditor.feed(record)
        if isinstance(record, State):
            trail = paths.setdefault(record.courier, [])
            x, y = record.x[0], record.x[1]
            if not trail or math.hypot(x - trail[-1][0], y - trail[-1][1]) >= path_step:
                trail.append((x, y))
    while len(frames) < count:
        snap(next_t)
        next_t = t0 + len(frames) * step
    summary = auditor.summary()
    marks = []
    for check, label in (("collisions", "collision"), ("area_violations", "area"), ("stuck", "stuck")):
        for event in summary["first_events"].get(check, [])[:3]:
            if "x" in event:
                marks.append((event["x"][0], event["x"][1], label))
            else:
                for state in event.get("states", {}).values():
                    marks.append((state["x"][0], state["x"][1], label))
    return Replay(header, frames, paths, marks, summary)


def _colours(names):
    from minifab.agents.viz.plots import plt

    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    return {name: cmap(i % cmap.N) for i, name in enumerate(names)}


def _figure(layout: Layout, dpi: float, width_in: float):
    from minifab.agents.viz.plots import plt

    x0, y0, x1, y1 = layout.platen.bounds
    height_in = max(2.0, min(10.0, width_in * (y1 - y0) / (x1 - x0) + 0.8))
    return plt.subplots(figsize=(width_in, height_in), dpi=dpi)


def _draw_platen(ax, layout: Layout, *, labels: bool = False, scale: float = 1.0) -> dict:
    from matplotlib.patches import Polygon as PolygonPatch
    from matplotlib.patches import Rectangle

    for x0, y0, x1, y1 in layout.tiles:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.93", edgecolor="0.65", lw=0.6, zorder=0))
    tints = {}
    for area in layout.areas:
        ax.add_patch(PolygonPatch(np.asarray(area.polygon), closed=True, facecolor="none", edgecolor="0.55",
                                  lw=0.5, ls=":", zorder=1))
        tint = PolygonPatch(np.asarray(area.polygon), closed=True, facecolor="none", edgecolor="none", alpha=0.22,
                            zorder=1)
        ax.add_patch(tint)
        tints[area.id] = tint
    for station in layout.stations:
        ax.plot(station.pose[0], station.pose[1], "s", color="0.3", ms=2.5 * scale, zorder=2)
        if labels:
            ax.annotate(station.id, (station.pose[0], station.pose[1]), textcoords="offset points",
                        xytext=(0, -4 * scale), ha="center", va="top", fontsize=5.5 * scale, color="0.25", zorder=2)
    x0, y0, x1, y1 = layout.platen.bounds
    pad = 0.02 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    return tints


def write_animation(replay: Replay, layout: Layout, out: str | Path, *, fps: float, dpi: float = GIF_DPI,
                    width_in: float = GIF_WIDTH_IN, progress=None) -> Path:
    """Write the GIF; ``progress(done, total)`` is called after each frame."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Polygon as PolygonPatch

    from minifab.agents.viz.plots import plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = list(replay.header.couriers) or sorted({n for f in replay.frames for n in f.poses})
    colours = _colours(names)
    fig, ax = _figure(layout, dpi, width_in)
    scale = max(1.0, width_in / 6.0)  # text and lines grow with the picture
    tints = _draw_platen(ax, layout, labels=scale > 1.0, scale=scale)
    footprint = layout.courier.footprint
    label_dy = 0.5 * math.hypot(*footprint) + 0.005
    bodies, trails, labels = {}, {}, {}
    for name in names:
        bodies[name] = ax.add_patch(PolygonPatch(np.zeros((4, 2)), closed=True, facecolor=colours[name],
                                                 edgecolor="k", lw=0.8, zorder=4, visible=False))
        # paths: thick, solid, in the courier's colour (area outlines are thin, grey and dotted)
        (trails[name],) = ax.plot([], [], "-", color=colours[name], lw=2.2 * scale, alpha=0.75, zorder=3,
                                  solid_capstyle="round")
        labels[name] = ax.text(0, 0, name, fontsize=7 * scale, fontweight="bold", ha="center", va="bottom",
                               zorder=5, visible=False, color=colours[name],
                               bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
    title = ax.set_title("", fontsize=8 * scale)
    history: dict[str, list[tuple[float, float, float]]] = {name: [] for name in names}
    trail_frames = max(1, round(TRAIL_S * fps))

    def draw(index: int):
        frame = replay.frames[index]
        holders: dict[str, list[str]] = {}
        for name, held in frame.held.items():
            for area in held:
                holders.setdefault(area, []).append(name)
        for area_id, tint in tints.items():
            who = holders.get(area_id, [])
            tint.set_facecolor("none" if not who else ("red" if len(who) > 1 else colours.get(who[0], "0.5")))
        for name in names:
            pose = frame.poses.get(name)
            if pose is None:
                continue
            corners = footprint_corners(pose[0], pose[1], pose[2], footprint)
            body = bodies[name]
            body.set_xy(np.asarray(corners))
            body.set_visible(True)
            flagged = name in frame.flagged
            body.set_edgecolor("red" if flagged else "k")
            body.set_linewidth(2.0 if flagged else 0.8)
            labels[name].set_position((pose[0], pose[1] + label_dy))
            labels[name].set_visible(True)
            points = history[name]
            points.append(pose)
            del points[:-trail_frames]
            trails[name].set_data([p[0] for p in points], [p[1] for p in points])
        title.set_text(f"{layout.name}  t = {frame.t - replay.frames[0].t:6.2f} s   missions done {frame.missions}"
                       f"   violations {frame.violations}")
        return []

    animation = FuncAnimation(fig, draw, frames=len(replay.frames), blit=False, repeat=False)
    animation.save(str(out), writer=PillowWriter(fps=fps), dpi=dpi,
                   progress_callback=(lambda i, n: progress(i + 1, n)) if progress is not None else None)
    plt.close(fig)
    return out


def write_path_plot(replay: Replay, layout: Layout, out: str | Path) -> Path:
    from minifab.agents.viz.layouts import draw_layout
    from minifab.agents.viz.plots import plt, save

    names = list(replay.paths)
    colours = _colours(names)
    x0, y0, x1, y1 = layout.platen.bounds
    width = max(5.0, min(14.0, 5.0 * (x1 - x0) + 1.5))
    fig, ax = plt.subplots(figsize=(width, max(3.0, min(12.0, width * (y1 - y0) / (x1 - x0) + 1.2))))
    draw_layout(ax, layout, labels=True, domains=False)
    for name, points in replay.paths.items():
        if not points:
            continue
        xy = np.asarray(points)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colours[name], lw=1.2, label=name, zorder=6)
        ax.plot(*xy[0], "o", color=colours[name], ms=5, zorder=7)
        ax.plot(*xy[-1], "x", color=colours[name], ms=6, mew=1.5, zorder=7)
    for x, y, label in replay.marks:
        ax.plot(x, y, "X", color="red", ms=9, zorder=8)
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, 5), color="red", fontsize=7, zorder=8)
    s = replay.summary
    ax.set_title(f"paths ({s['couriers']} couriers, {s['duration_s']:.1f} s): {s['missions_completed']} missions, "
                 f"{s['collisions']} collisions, {s['area_violations']} area violations, "
                 f"{s['reservation_overlaps']} overlaps (o start, x end)", fontsize=8)
    ax.legend(fontsize=7, loc="upper right", ncol=min(len(names), 8) or 1)
    return save(fig, out)


