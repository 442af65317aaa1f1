"""Hypothesis strategies shared by the control tests: random convex areas, goals and starts."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st
from shapely.geometry import MultiPoint

from minifab.control.domain import ConvexDomain


@st.composite
def convex_polygons(draw, min_radius: float = 0.06, max_radius: float = 0.25):
    """A random convex polygon (3–8 vertices) around the origin, roughly `min_radius`…`max_radius` across."""
    n = draw(st.integers(min_value=3, max_value=8))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi), min_size=n, max_size=n, unique=True)))
    radii = draw(st.lists(st.floats(min_radius, max_radius), min_size=n, max_size=n))
    pts = [(r * math.cos(a), r * math.sin(a)) for a, r in zip(angles, radii, strict=True)]
    hull = MultiPoint(pts).convex_hull
    coords = list(hull.exterior.coords)[:-1] if hull.geom_type == "Polygon" else []
    if len(coords) < 3 or hull.area < 0.004:
        coords = [(-min_radius, -min_radius), (min_radius, -min_radius), (min_radius, min_radius),
                  (-min_radius, min_radius)]
    # drop nearly collinear vertices
    clean = []
    for i, p in enumerate(coords):
        a, c = np.array(coords[i - 1]), np.array(coords[(i + 1) % len(coords)])
        b = np.array(p)
        if abs((b - a)[0] * (c - b)[1] - (b - a)[1] * (c - b)[0]) > 1e-6:
            clean.append(p)
    if len(clean) < 3:
        clean = [(-min_radius, -min_radius), (min_radius, -min_radius), (0.0, min_radius)]
    return clean


@st.composite
def areas(draw):
    """(domain, goal): a convex area with θ bounds and a goal well inside it."""
    polygon = draw(convex_polygons())
    half = draw(st.floats(0.01, 0.03))
    domain = ConvexDomain.from_polygon(polygon, (-half, half))
    poly = domain.shapely_polygon()
    centre = poly.centroid
    u = draw(st.floats(-0.5, 0.5))
    w = draw(st.floats(-0.5, 0.5))
    minx, miny, maxx, maxy = poly.bounds
    gx = centre.x + u * (maxx - minx) * 0.5
    gy = centre.y + w * (maxy - miny) * 0.5
    gt = draw(st.floats(-0.5, 0.5)) * half
    goal = (gx, gy, gt)
    if domain.margin(goal) < 0.02 * min(1.0, domain.inradius_xy() / 0.05) or domain.margin((*goal[:2], 0.0)) < 0.01:
        goal = (centre.x, centre.y, 0.0)
    return domain, goal


@st.composite
def states_in(draw, domain: ConvexDomain, speed: float = 1.0):
    """A position inside `domain` and a velocity with ‖ẋ‖_V < speed (V = diag(1, 1, 4))."""
    minx, miny, maxx, maxy = domain.shapely_polygon().bounds
    lo, hi = domain.theta
    for _ in range(50):
        x = (draw(st.floats(minx, maxx)), draw(st.floats(miny, maxy)), draw(st.floats(lo, hi)))
        if domain.margin(x) > 1e-6:
            break
    else:
        c = domain.shapely_polygon().representative_point()
        x = (c.x, c.y, 0.0)
    direction = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    norm = math.sqrt(direction[0] ** 2 + direction[1] ** 2 + 4 * direction[2] ** 2)
    magnitude = draw(st.floats(0.0, 0.999)) * speed
    v = tuple(float(c) for c in (direction / norm * magnitude if norm > 1e-9 else np.zeros(3)))
    return x, v
