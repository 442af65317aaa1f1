"""Footprint erosion (exact support-function maximum over a θ range) and the transition goal rule."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPoint, Polygon

from minifab.layouts import geometry as geo


def footprint_corners(pose, footprint) -> np.ndarray:
    x, y, theta = pose
    w, d = footprint
    c, s = math.cos(theta), math.sin(theta)
    local = np.array([[w / 2, d / 2], [-w / 2, d / 2], [-w / 2, -d / 2], [w / 2, -d / 2]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


@settings(max_examples=200)
@given(
    width=st.floats(0.01, 0.3), depth=st.floats(0.01, 0.3), phi=st.floats(-math.pi, math.pi),
    lo=st.floats(-1.0, 1.0), span=st.floats(0.0, 2.0),
)
def test_max_rotated_support_matches_dense_sampling(width, depth, phi, lo, span):
    exact = geo.max_rotated_support(width, depth, phi, (lo, lo + span))
    thetas = np.linspace(lo, lo + span, 4001)
    sampled = max(geo.rectangle_support(width, depth, phi - t) for t in thetas)
    assert exact >= sampled - 1e-12
    # the sampled maximum converges from below: the gap is at most the slope times half a sample step
    assert exact - sampled <= math.hypot(width, depth) / 2 * (span / 4000) + 1e-12


def test_max_rotated_support_known_values():
    # Normal along x, square 0.12: h = 0.06 (|cos θ| + |sin θ|), max over [−0.01, 0.01] at the ends.
    assert math.isclose(geo.max_rotated_support(0.12, 0.12, 0.0, (-0.01, 0.01)),
                        0.06 * (math.cos(0.01) + math.sin(0.01)))
    # A range containing the corner direction reaches the half-diagonal.
    assert math.isclose(geo.max_rotated_support(0.12, 0.12, 0.0, (-1.0, 1.0)), math.hypot(0.06, 0.06))


@st.composite
def convex_polygons(draw):
    n = draw(st.integers(3, 8))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi), min_size=n, max_size=n, unique=True)))
    radius = draw(st.floats(0.2, 0.6))
    pts = [(radius * math.cos(a), radius * math.sin(a)) for a in angles]
    hull = MultiPoint(pts).convex_hull
    if hull.geom_type != "Polygon" or hull.area < 0.01:
        return [(-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3)]
    return geo.simplify_convex(geo.ccw_points(list(hull.exterior.coords)[:-1]))


@settings(max_examples=60)
@given(polygon=convex_polygons(), w=st.floats(0.05, 0.15), d=st.floats(0.05, 0.15),
       lo=st.floats(-0.05, 0.0), span=st.floats(0.001, 0.1), data=st.data())
def test_erosion_keeps_the_whole_footprint_inside_and_is_tight(polygon, w, d, lo, span, data):
    theta = (lo, lo + span)
    planes = geo.eroded_half_planes(polygon, (w, d), theta)
    eroded = geo.intersect_half_planes(planes, Polygon(polygon).bounds)
    area = Polygon(polygon).buffer(1e-9)
    if eroded.is_empty:
        return
    for vertex in list(eroded.exterior.coords)[:-1]:
        for t in np.linspace(theta[0], theta[1], 7):
            assert area.contains(Polygon(footprint_corners((*vertex, t), (w, d))))
    # Tight: every eroded face is touched by the footprint at some θ in the range (the erosion is not overdone).
    for plane, edge_plane in zip(planes, geo.edge_half_planes(polygon), strict=True):
        n = np.asarray(plane.normal)
        p = n * plane.offset  # a point on the eroded face's line
        reach = max(-(footprint_corners((*p, t), (w, d)) @ n).min() + edge_plane.offset
                    for t in np.linspace(theta[0], theta[1], 401))
        assert reach <= 1e-9  # never beyond the area's edge line ...
        assert reach >= -1e-3 * span - 1e-9  # ... but the farthest corner reaches it at some θ


def test_transition_goal_is_centred_in_an_elongated_overlap():
    a = [(0.06, 0.06), (0.64, 0.06), (0.64, 0.24), (0.06, 0.24)]
    b = [(0.56, 0.06), (1.14, 0.06), (1.14, 0.24), (0.56, 0.24)]
    goal, clearance, overlap = geo.transition_goal(a, b)
    assert np.allclose(goal, (0.6, 0.15))
    assert math.isclose(clearance, 0.04)
    assert math.isclose(overlap.area, 0.08 * 0.18)


@settings(max_examples=60)
@given(a=convex_polygons(), dx=st.floats(-0.3, 0.3), dy=st.floats(-0.3, 0.3))
def test_transition_goal_keeps_its_clearance_to_both_domains(a, dx, dy):
    b = [(x + dx, y + dy) for x, y in a]
    goal, clearance, overlap = geo.transition_goal(a, b)
    if clearance <= 0:
        return
    _, radius = geo.inscribed_circle(overlap)
    assert clearance >= geo.GOAL_DEPTH * radius - 1e-6
    for poly in (a, b):
        for plane in geo.edge_half_planes(poly):
            assert np.dot(plane.normal, goal) - plane.offset >= clearance - 1e-12
