"""Hypothesis strategies for the stop-controller tests: convex areas and savable starts outside the join domain."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st
from shapely.geometry import MultiPoint

from minifab.control.domain import ConvexDomain


@st.composite
def areas(draw, rectangles_only: bool = False):
    """(domain, goal): an axis-aligned rectangle or a random convex polygon, θ bounds, the goal at the centroid."""
    if rectangles_only or draw(st.booleans()):
        w, h = draw(st.floats(0.08, 0.3)), draw(st.floats(0.08, 0.3))
        polygon = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    else:
        n = draw(st.integers(4, 8))
        angles = [2 * math.pi * (i + draw(st.floats(0.0, 0.6))) / n for i in range(n)]
        radii = [draw(st.floats(0.08, 0.2)) for _ in range(n)]
        hull = MultiPoint([(r * math.cos(a), r * math.sin(a)) for a, r in zip(angles, radii, strict=True)]).convex_hull
        polygon = list(hull.exterior.coords)[:-1]
    half = draw(st.floats(0.01, 0.03))
    domain = ConvexDomain.from_polygon(polygon, (-half, half))
    c = domain.shapely_polygon().centroid
    return domain, (c.x, c.y, 0.0)


@st.composite
def rays(draw, domain: ConvexDomain, min_speed: float = 0.3):
    """(base, ẋ, reach, pick): a point near the centroid, a velocity with min_speed ≤ ‖ẋ‖_V < 1, the distance
    factor to the boundary along ẋ, and a number in [0, 1) the test uses to pick one of the ray's 's' points."""
    c = domain.shapely_polygon().centroid
    lo, hi = domain.theta
    base = np.array([c.x + draw(st.floats(-0.02, 0.02)), c.y + draw(st.floats(-0.02, 0.02)),
                     draw(st.floats(lo * 0.8, hi * 0.8))])
    d = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(-0.5, 0.5))])
    norm = math.sqrt(d[0] ** 2 + d[1] ** 2 + 4 * d[2] ** 2)
    if norm < 1e-3:
        d, norm = np.array([1.0, 0.0, 0.0]), 1.0
    v = d / norm * draw(st.floats(min_speed, 0.999))
    rates = domain.normals @ v
    reach = min(b / -r for b, r in zip(domain.beta(base), rates, strict=True) if r < -1e-12)
    return tuple(float(c) for c in base), tuple(float(c) for c in v), float(reach), draw(st.floats(0.0, 0.999))


def points_on_ray(ray, samples: int = 150):
    """States (base + t·reach·ẋ, ẋ) for t in [0.5, 1), geometrically denser toward the boundary (t → 1)."""
    base, v, reach, _ = ray
    for t in 1.0 - np.logspace(-0.3, -4.0, samples):
        yield tuple(b + t * reach * c for b, c in zip(base, v, strict=True)), v
