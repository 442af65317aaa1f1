"""Geometry of layouts: footprint erosion over a θ range, polygon checks, transition goal points.

The courier's footprint F is a rectangle [−w/2, w/2] × [−d/2, d/2] about its reference point p, rotated by its angle
θ. For the whole footprint to stay in an area {q : n·q ≥ c} (n the inward unit normal of an edge), the reference
point must satisfy n·p ≥ c + max_{θ∈[θ0,θ1]} h_{R(θ)F}(−n), with h the support function. Eroding every edge of a
convex area this way is exact (erosion distributes over intersections of half-spaces), and the resulting
half-spaces together with [θ0, θ1] are the faces l_i, c_i of the controller domain 𝒫 (eqs. 5–7 of the paper).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPoint, Point, Polygon, box

__all__ = [
    "GOAL_DEPTH",
    "VERTEX_TOLERANCE",
    "HalfPlane",
    "ccw_points",
    "edge_half_planes",
    "eroded_half_planes",
    "footprint_corners",
    "inscribed_circle",
    "intersect_half_planes",
    "max_rotated_support",
    "polygon_problem",
    "rectangle_support",
    "rectangles_separated",
    "simplify_convex",
    "tiles_union",
    "transition_goal",
]

#: Vertices closer than this (m) are merged, and edges shorter than this dropped, after clipping.
VERTEX_TOLERANCE = 1e-9


def rectangle_support(width: float, depth: float, psi: float) -> float:
    """h_F(u) for the axis-aligned rectangle F (width × depth, centred) and the unit direction u at angle psi.

    Parameters
    ----------
    width : float
        The rectangle's extent along x (m).
    depth : float
        Its extent along y (m).
    psi : float
        The angle (rad) of the unit direction u = (cos ψ, sin ψ).

    Returns
    -------
    float
        h_F(u) = (w/2)|cos ψ| + (d/2)|sin ψ| (m).
    """
    return 0.5 * width * abs(math.cos(psi)) + 0.5 * depth * abs(math.sin(psi))


def max_rotated_support(width: float, depth: float, phi: float, theta: Sequence[float]) -> float:
    """max over θ ∈ [θ0, θ1] of h_{R(θ)F}(u) with u = (cos φ, sin φ), computed exactly.

    h_{R(θ)F}(u) = h_F(R(θ)ᵀu) = h_F at angle ψ = φ − θ, and g(ψ) = (w/2)|cos ψ| + (d/2)|sin ψ| is smooth between
    its kinks at multiples of π/2 (local minima), with interior maxima where tan|ψ| = d/w: the corners of F. So the
    maximum over the interval is taken at an endpoint or at one of the angles ±atan2(d, w) + kπ inside it.

    Parameters
    ----------
    width : float
        The footprint's width w along x (m).
    depth : float
        Its depth d along y (m).
    phi : float
        The angle φ (rad) of the unit direction u.
    theta : sequence of float
        The θ range [θ0, θ1] (rad).

    Returns
    -------
    float
        max over θ ∈ [θ0, θ1] of h_{R(θ)F}(u) (m).
    """
    lo, hi = phi - float(theta[1]), phi - float(theta[0])
    candidates = [lo, hi]
    corner = math.atan2(depth, width)
    for base in (corner, -corner):
        k = math.ceil((lo - base) / math.pi)
        while base + k * math.pi <= hi:
            candidates.append(base + k * math.pi)
            k += 1
    return max(rectangle_support(width, depth, psi) for psi in candidates)


@dataclass(frozen=True)
class HalfPlane:
    """{p ∈ R² : normal · p ≥ offset} with a unit inward normal.

    Parameters
    ----------
    normal : tuple of (float, float)
        The unit inward normal n.
    offset : float
        The offset c (m): the half-plane is n · p ≥ c.
    """

    normal: tuple[float, float]
    offset: float


def edge_half_planes(polygon_ccw: Sequence[Sequence[float]]) -> list[HalfPlane]:
    """The inward half-planes of a convex counter-clockwise polygon, one per edge.

    Parameters
    ----------
    polygon_ccw : sequence of (float, float)
        The vertices (m) of a convex polygon, counter-clockwise, not closed.

    Returns
    -------
    list of HalfPlane
        One half-plane per edge (vertex i to vertex i + 1), in vertex order; their intersection is the polygon.
    """
    planes = []
    n = len(polygon_ccw)
    for i in range(n):
        p, q = np.asarray(polygon_ccw[i], float), np.asarray(polygon_ccw[(i + 1) % n], float)
        edge = q - p
        inward = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        planes.append(HalfPlane((float(inward[0]), float(inward[1])), float(inward @ p)))
    return planes


def eroded_half_planes(
    polygon_ccw: Sequence[Sequence[float]], footprint: Sequence[float], theta: Sequence[float]
) -> list[HalfPlane]:
    """Each edge half-plane n·q ≥ c moved inward to n·p ≥ c + max_θ h_{R(θ)F}(−n) (F symmetric: h(−n) = h(n)).

    These are the translation faces l_i, c_i of the controller domain 𝒫 (eqs. 5–7): the reference point satisfies
    them exactly when the whole footprint stays in the polygon over the θ range (module docstring).

    Parameters
    ----------
    polygon_ccw : sequence of (float, float)
        The vertices (m) of the area's convex polygon, counter-clockwise, not closed.
    footprint : sequence of float
        The footprint's width along x and depth along y (m).
    theta : sequence of float
        The θ range [θ0, θ1] (rad).

    Returns
    -------
    list of HalfPlane
        The eroded half-planes, one per edge, in the order of `edge_half_planes`.
    """
    width, depth = float(footprint[0]), float(footprint[1])
    eroded = []
    for plane in edge_half_planes(polygon_ccw):
        phi = math.atan2(-plane.normal[1], -plane.normal[0])
        eroded.append(HalfPlane(plane.normal, plane.offset + max_rotated_support(width, depth, phi, theta)))
    return eroded


def intersect_half_planes(planes: Sequence[HalfPlane], bounds: Sequence[float]) -> Polygon:
    """The convex polygon ∩ planes, clipped to the box `bounds` (x0, y0, x1, y1) that must contain it.

    Parameters
    ----------
    planes : sequence of HalfPlane
        The half-planes to intersect.
    bounds : sequence of float
        A box (x0, y0, x1, y1) (m) containing the intersection; the planes clip that box widened on every side by
        1 m plus its larger side.

    Returns
    -------
    Polygon
        The intersection, simplified (`simplify_convex`); an empty polygon if it has fewer than 3 vertices.
    """
    x0, y0, x1, y1 = bounds
    pad = 1.0 + max(x1 - x0, y1 - y0)
    region = [(x0 - pad, y0 - pad), (x1 + pad, y0 - pad), (x1 + pad, y1 + pad), (x0 - pad, y1 + pad)]
    for plane in planes:
        region = _clip(region, plane)
        if len(region) < 3:
            return Polygon()
    return Polygon(simplify_convex(region))


def _clip(points: list[tuple[float, float]], plane: HalfPlane) -> list[tuple[float, float]]:
    """Sutherland–Hodgman clip of a convex polygon by one half-plane."""
    n = np.asarray(plane.normal)
    out: list[tuple[float, float]] = []
    count = len(points)
    for i in range(count):
        a, b = np.asarray(points[i]), np.asarray(points[(i + 1) % count])
        da, db = float(n @ a) - plane.offset, float(n @ b) - plane.offset
        if da >= 0.0:
            out.append((float(a[0]), float(a[1])))
        if (da >= 0.0) != (db >= 0.0):
            s = da / (da - db)
            c = a + s * (b - a)
            out.append((float(c[0]), float(c[1])))
    return out


def simplify_convex(points: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    """Drop repeated and collinear vertices of a convex polygon (so every face has a distinct normal).

    Vertices closer than `VERTEX_TOLERANCE` merge; collinearity is judged relative to the edge lengths.

    Parameters
    ----------
    points : sequence of (float, float)
        The polygon's vertices (m), not closed.

    Returns
    -------
    list of (float, float)
        The remaining vertices, in the original order.
    """
    pts = [(float(p[0]), float(p[1])) for p in points]
    changed = True
    while changed and len(pts) >= 3:
        changed = False
        for i in range(len(pts)):
            a, b, c = np.asarray(pts[i - 1]), np.asarray(pts[i]), np.asarray(pts[(i + 1) % len(pts)])
            ab, bc = b - a, c - b
            if np.linalg.norm(ab) <= VERTEX_TOLERANCE or np.linalg.norm(bc) <= VERTEX_TOLERANCE:
                del pts[i]
                changed = True
                break
            if abs(float(ab[0] * bc[1] - ab[1] * bc[0])) <= 1e-9 * np.linalg.norm(ab) * np.linalg.norm(bc):
                del pts[i]
                changed = True
                break
    return pts


def polygon_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why `points` is not a usable convex polygon (None if it is): degenerate, self-intersecting, non-convex.

    Parameters
    ----------
    points : sequence of (float, float)
        The polygon's vertices (m), either orientation, not closed.

    Returns
    -------
    str or None
        The problem, phrased for a layout error, or None if the polygon is convex with distinct, non-collinear
        vertices.
    """
    if len(points) < 3:
        return f"degenerate polygon: needs at least 3 vertices, got {len(points)}"
    scale = max(1e-12, max(abs(c) for p in points for c in p))
    if MultiPoint(points).convex_hull.area <= 1e-9 * scale * scale:
        return "degenerate polygon (zero area: its vertices are collinear)"
    poly = Polygon(points)
    if not poly.is_valid:
        return f"self-intersecting polygon ({shapely.is_valid_reason(poly)})"
    if poly.area <= 1e-9 * scale * scale:
        return "degenerate polygon (zero area)"
    if poly.convex_hull.area - poly.area > 1e-9 * poly.area:
        return "polygon is not convex"
    ccw = list(points) if shapely.is_ccw(poly.exterior) else list(points)[::-1]
    if len(simplify_convex(ccw)) != len(ccw):
        return "degenerate polygon (repeated or collinear vertices)"
    return None


def ccw_points(points: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    """The polygon's vertices as floats, counter-clockwise (reversed if they were clockwise).

    Parameters
    ----------
    points : sequence of (float, float)
        The polygon's vertices (m), either orientation, not closed.

    Returns
    -------
    tuple of (float, float)
        The same vertices, counter-clockwise.
    """
    pts = [(float(p[0]), float(p[1])) for p in points]
    return tuple(pts) if shapely.is_ccw(Polygon(pts).exterior) else tuple(pts[::-1])


def inscribed_circle(poly: Polygon) -> tuple[tuple[float, float], float]:
    """Centre and radius of the largest circle inside a polygon (exact for convex polygons up to 1e-7 of size).

    Parameters
    ----------
    poly : Polygon
        The polygon (m).

    Returns
    -------
    centre : tuple of (float, float)
        The circle's centre (m); (nan, nan) for an empty or zero-area polygon.
    radius : float
        Its radius (m): the centre's distance to the polygon's boundary; 0 for an empty or zero-area polygon.
    """
    if poly.is_empty or poly.area <= 0.0:
        return ((math.nan, math.nan), 0.0)
    size = math.sqrt(poly.area)
    line = shapely.maximum_inscribed_circle(poly, tolerance=1e-7 * size)
    centre = line.coords[0]
    radius = float(poly.exterior.distance(Point(centre)))
    return ((float(centre[0]), float(centre[1])), radius)


#: The transition goal is the centroid of the overlap shrunk by this fraction of its inscribed radius.
GOAL_DEPTH = 0.9


def transition_goal(
    polygon_a: Sequence[Sequence[float]], polygon_b: Sequence[Sequence[float]]
) -> tuple[tuple[float, float], float, Polygon]:
    """The goal point of a transition between two convex domains, its clearance, and their overlap.

    Rule: let r be the radius of the largest circle inscribed in the overlap O of the two domains; the goal is the
    centroid of O shrunk by GOAL_DEPTH · r (every face moved inward by that much). It is unique (unlike the
    inscribed circle's centre, which slides along the middle of an elongated overlap), lies on the overlap's axis of
    symmetry when there is one, and keeps a clearance ≥ GOAL_DEPTH · r from every face of both domains.

    Parameters
    ----------
    polygon_a : sequence of (float, float)
        The translation part of the first domain (its faces l_i, c_i, eq. 7), counter-clockwise, not closed.
    polygon_b : sequence of (float, float)
        The translation part of the second domain, counter-clockwise, not closed.

    Returns
    -------
    goal : tuple of (float, float)
        The goal point (m); (nan, nan) if the domains do not overlap.
    clearance : float
        The goal's least distance (m) to a face of either domain; 0 if they do not overlap.
    overlap : Polygon
        The overlap O of the two domains (possibly empty).
    """
    planes = edge_half_planes(polygon_a) + edge_half_planes(polygon_b)  # the faces l_i, c_i (eq. 7) of both
    pts = [*polygon_a, *polygon_b]
    bounds = (min(p[0] for p in pts), min(p[1] for p in pts), max(p[0] for p in pts), max(p[1] for p in pts))
    overlap = intersect_half_planes(planes, bounds)
    _, radius = inscribed_circle(overlap)
    if radius <= 0.0:
        return ((math.nan, math.nan), 0.0, overlap)
    depth = GOAL_DEPTH * radius
    core = intersect_half_planes([HalfPlane(p.normal, p.offset + depth) for p in planes], bounds)
    centre = core.centroid if not core.is_empty and core.area > 0 else overlap.centroid
    goal = (float(centre.x), float(centre.y))
    clearance = min(float(np.dot(p.normal, goal)) - p.offset for p in planes)
    return goal, clearance, overlap


def tiles_union(tiles: Sequence[Sequence[float]]):
    """The platen: the union of its tiles.

    Parameters
    ----------
    tiles : sequence of (float, float, float, float)
        The tiles, each [x0, y0, x1, y1] (m).

    Returns
    -------
    shapely geometry
        The union of the tile rectangles (a `Polygon` or `MultiPolygon`).
    """
    return shapely.union_all([box(*tile) for tile in tiles])


def footprint_corners(x: float, y: float, theta: float, footprint: tuple[float, float]) -> list[tuple[float, float]]:
    """Corners (ccw) of the footprint rectangle rotated by θ about the reference point (x, y).

    Parameters
    ----------
    x : float
        The reference point's x (m).
    y : float
        The reference point's y (m).
    theta : float
        The courier's angle θ (rad).
    footprint : tuple of (float, float)
        The footprint's width along x and depth along y (m), centred on the reference point.

    Returns
    -------
    list of (float, float)
        The four corners (m), counter-clockwise, starting at the rotated (−w/2, −d/2).
    """
    hw, hd = 0.5 * footprint[0], 0.5 * footprint[1]
    c, s = math.cos(theta), math.sin(theta)
    return [(x + c * px - s * py, y + s * px + c * py) for px, py in ((-hw, -hd), (hw, -hd), (hw, hd), (-hw, hd))]


def rectangles_separated(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> bool:
    """Separating-axis test of two rectangles (corner lists, ccw): True if an edge normal separates them.

    Rectangles that only touch count as separated.

    Parameters
    ----------
    a : list of (float, float)
        The first rectangle's four corners, counter-clockwise (as `footprint_corners` gives them).
    b : list of (float, float)
        The second rectangle's four corners, counter-clockwise.

    Returns
    -------
    bool
        True if the rectangles' interiors are disjoint.
    """
    for corners in (a, b):
        for i in (0, 1):
            (px, py), (qx, qy) = corners[i], corners[i + 1]
            nx, ny = py - qy, qx - px
            pa = [nx * x + ny * y for x, y in a]
            pb = [nx * x + ny * y for x, y in b]
            if max(pa) <= min(pb) or max(pb) <= min(pa):
                return True
    return False
