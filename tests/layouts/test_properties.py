"""Property tests over random valid layouts (staircase corridors of overlapping rectangles) and their routes.

Invariants: the footprint never leaves the union of the area being left and the area being entered (here even:
never leaves the area whose controller is active), hand-overs happen only inside the next controller's domain, the
chain never goes back, and the courier arrives.
"""

from __future__ import annotations

import math
import re

import numpy as np
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from minifab.agents.planning.route_sim import simulate_route
from minifab.agents.planning.routing import shortest_route
from minifab.control.hybrid import HybridController
from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import bundled_layout, parse_layout

DT = 1e-3


@st.composite
def staircase_layouts(draw):
    """(TOML text, jitter) of a corridor of 2–4 rectangles turning east/north, each overlapping only the previous
    one, with corners moved by up to `jitter` (slanted edges) in some cases."""
    count = draw(st.integers(2, 4))
    w, d = draw(st.floats(0.08, 0.13)), draw(st.floats(0.08, 0.13))
    half = draw(st.floats(0.003, 0.01))
    jitter = draw(st.sampled_from([0.0, 0.0, 0.01, 0.02]))  # corner displacement: slanted, non-rectangular areas
    rects, direction = [], draw(st.sampled_from("EN"))
    length, width = draw(st.floats(0.65, 0.85)), draw(st.floats(0.26, 0.36))
    rects.append((0.0, 0.0, length, width) if direction == "E" else (0.0, 0.0, width, length))
    for _ in range(count - 1):
        new = draw(st.sampled_from("EN"))
        length, width = draw(st.floats(0.65, 0.85)), draw(st.floats(0.26, 0.36))
        x0, y0, x1, y1 = rects[-1]
        if new == direction == "E":
            ov = draw(st.floats(0.18, 0.24))
            rect = (x1 - ov, y0, x1 - ov + length, y0 + width)
        elif new == direction == "N":
            ov = draw(st.floats(0.18, 0.24))
            rect = (x0, y1 - ov, x0 + width, y1 - ov + length)
        elif new == "N":  # turn from east to north at the east end
            ov = draw(st.floats(0.18, min(0.24, y1 - y0)))
            rect = (x1 - width, y1 - ov, x1, y1 - ov + length)
        else:  # turn from north to east at the north end
            ov = draw(st.floats(0.18, min(0.24, x1 - x0)))
            rect = (x1 - ov, y1 - width, x1 - ov + length, y1)
        rects.append(tuple(round(c, 6) for c in rect))
        direction = new
    pad = 0.03
    lines = [
        'name = "random"',
        "[platen]",
        "tiles = [" + ", ".join(f"[{a - pad}, {b - pad}, {c + pad}, {e + pad}]" for a, b, c, e in rects) + "]",
        "[courier]",
        f"footprint = [{w}, {d}]",
        f"theta = [{-half}, {half}]",
    ]
    for i, (a, b, c, e) in enumerate(rects):
        moves = [draw(st.floats(-jitter, jitter)) for _ in range(8)] if jitter else [0.0] * 8
        corners = [(a, b), (c, b), (c, e), (a, e)]
        polygon = ", ".join(f"[{x + moves[2 * k]}, {y + moves[2 * k + 1]}]" for k, (x, y) in enumerate(corners))
        lines += ["[[area]]", f'id = "R{i}"', f"polygon = [{polygon}]"]
    for name, index in (("start", 0), ("end", count - 1)):
        a, b, c, e = rects[index]
        ex, ey = w / 2 + 0.01 + 2 * jitter, d / 2 + 0.01 + 2 * jitter  # stay inside the domain
        fx, fy = draw(st.floats(0.1, 0.9)), draw(st.floats(0.1, 0.9))
        x, y = a + ex + fx * (c - a - 2 * ex), b + ey + fy * (e - b - 2 * ey)
        theta = draw(st.floats(-0.5 * half, 0.5 * half))
        lines += ["[[station]]", f'id = "{name}"', f"pose = [{x}, {y}, {theta}]", f'area = "R{index}"']
    return "\n".join(lines) + "\n", jitter


def footprint_corners(poses: np.ndarray, footprint) -> np.ndarray:
    """(n, 4, 2) corners of the footprint rectangles at poses (n, 3)."""
    w, d = footprint
    local = np.array([[w / 2, d / 2], [-w / 2, d / 2], [-w / 2, -d / 2], [w / 2, -d / 2]])
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    x = poses[:, None, 0] + c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
    y = poses[:, None, 1] + s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
    return np.stack([x, y], axis=-1)


def inside_polygon_margin(points: np.ndarray, polygon) -> np.ndarray:
    """min over the edges of a ccw convex polygon of the signed distance of each point (≥ 0 inside)."""
    poly = np.asarray(polygon)
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.column_stack([-edges[:, 1], edges[:, 0]]) / np.linalg.norm(edges, axis=1)[:, None]
    offsets = np.sum(normals * poly, axis=1)
    return np.min(points @ normals.T - offsets, axis=-1)


@settings(max_examples=30, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(case=staircase_layouts(), stop=st.booleans())
def test_random_layout_routes_keep_the_footprint_inside_and_arrive(case, stop):
    text, jitter = case
    try:
        layout = parse_layout(text, "random.toml")
    except LayoutError:
        if not jitter:
            raise  # rectangular staircases are valid by construction
        reject()  # a jittered corridor may be refused (e.g. an overlap too thin): only valid layouts count
    route = shortest_route(layout, "start", "end")
    run = simulate_route(route, control_period=DT, stop_at_transitions=stop)

    assert run.arrived_at is not None, "the courier must arrive"
    legs = run.legs
    steps = np.diff(np.concatenate([[0], legs]))  # leg 0 may hand over at once if the start is in the next domain
    assert np.all(steps >= 0) and np.all(steps <= 1), "never backwards, never skipping a leg"
    assert legs[-1] == len(route.areas) - 1

    poses = np.vstack([run.trace.x, run.trace.final_x])
    all_legs = np.append(legs, legs[-1])
    corners = footprint_corners(poses, layout.courier.footprint)
    for leg, area_id in enumerate(route.areas):
        mask = all_legs == leg
        if not mask.any():  # a leg handed over at its first step
            continue
        area = layout.area(area_id)
        margin = inside_polygon_margin(corners[mask].reshape(-1, 2), area.polygon)
        # the active area holds the whole footprint, hence so does the union of the left and entered areas
        assert margin.min() >= -1e-9, (area_id, margin.min())
        assert np.all((poses[mask, 2] >= area.theta[0] - 1e-9) & (poses[mask, 2] <= area.theta[1] + 1e-9))

    for t, leg in run.handovers[1:]:
        step = round(t / DT)
        cert = run.certificates[leg]
        x, v = run.trace.x[step], run.trace.v[step]
        assert cert.domain.contains(x), "hand-over outside the next domain"
        assert HybridController(cert).in_domain(x, v)
    assert math.isfinite(run.trace.upsilon.max()) and run.trace.upsilon.max() <= 1.0 + 1e-9


GRID_TEXT = re.sub(r"\[\[station\]\]\n(?:\w+ = .*\n)+\n?", "", bundled_layout("grid").read_text(encoding="utf-8"))
GRID_CELLS = [f"C{i}{j}" for i in range(4) for j in range(4)]


@st.composite
def grid_routes(draw):
    """The shipped grid with two stations at random poses in random cells (one-ways kept)."""
    grid = parse_layout(GRID_TEXT + '[[station]]\nid = "x"\npose = [0.6, 0.6, 0.0]\narea = "C11"\n', "grid",
                        certify_goals=False)
    lines = [GRID_TEXT]
    for name in ("a", "b"):
        cell = draw(st.sampled_from(GRID_CELLS))
        x0, y0, x1, y1 = grid.area(cell).domain.shapely_polygon().bounds
        fx, fy = draw(st.floats(0.05, 0.95)), draw(st.floats(0.05, 0.95))
        theta = draw(st.floats(-0.008, 0.008))
        lines.append(f'[[station]]\nid = "{name}"\npose = [{x0 + fx * (x1 - x0)}, {y0 + fy * (y1 - y0)}, {theta}]\n'
                     f'area = "{cell}"\n')
    return "\n".join(lines)


@settings(max_examples=15, suppress_health_check=[HealthCheck.too_slow])
@given(text=grid_routes())
def test_random_routes_through_the_grid_honour_oneways_and_arrive(text):
    layout = parse_layout(text, "grid-random.toml")
    route = shortest_route(layout, "a", "b")
    for t in route.transitions:
        assert (t.target, t.source) not in layout.oneways
    run = simulate_route(route, control_period=DT)
    assert run.arrived_at is not None
    steps = np.diff(np.concatenate([[0], run.legs]))
    assert np.all(steps >= 0) and np.all(steps <= 1)
    margins = run.boundary_margins()
    assert margins.min() >= -1e-9  # in the active domain throughout: the footprint stays in the active area
    for t, leg in run.handovers[1:]:
        step = round(t / DT)
        assert HybridController(run.certificates[leg]).in_domain(run.trace.x[step], run.trace.v[step])
