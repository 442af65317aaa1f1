"""A rigorous lower bound of l_iᵀv̂ over the slabs of (21) for separable fields with monotone axis profiles.

For a separable field (v̂_j depends on e_j = x_j − x*_j only) whose every v̂_j is decreasing in e_j, l_iᵀv̂ =
Σ_j l_ij v̂_j(e_j) is a sum of monotone one-dimensional functions. Over any box of errors [e_lo, e_hi] each term is
therefore smallest at one end of its interval, so Σ_j min(l_ij v̂_j(e_lo,j), l_ij v̂_j(e_hi,j)) bounds l_iᵀv̂ from
below on the box, exactly up to the box's size and with no Lipschitz constant. The slab {x ∈ 𝒫 : 0 ≤ β_i(x) ≤ b}
of a translation face is a convex polygon; it is covered by rectangular cells in the face's frame (u along the edge,
s = β_i across it), each cell kept if it meets the slab (separating axes), and cells whose bound is not positive are
split 2 × 2 and checked again, so the bound converges to the true infimum where it is close to zero. The θ faces are
exact: l_iᵀv̂ = ±v̂_θ(θ), monotone in θ.

This is the (21) check `minifab.control.certify` uses for non-paper fields (docs/control.md, "The fast field").
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "INITIAL_CELLS", "MAX_CELLS", "REFINEMENTS", "ROWS", "clip_halfplane", "monotone_inward_infimum",
    "theta_face_infimum",
]

#: Cells along each edge before refinement.
INITIAL_CELLS = 512
#: Rows of cells across a slab (the face itself, b = 0, is one row of segments).
ROWS = 8
#: Times a cell whose bound is not positive is split 2 × 2 before the bound is reported.
REFINEMENTS = 10
#: Cells at most in one refinement round (more: the bound is reported as it stands).
MAX_CELLS = 65536


def clip_halfplane(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The convex polygon `points` ∩ {p : normalᵀp ≥ offset} (Sutherland–Hodgman for one half-plane).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        A convex polygon's vertices in order (not closed).
    normal : ndarray, shape (2,)
        The half-plane's normal (pointing into the kept side).
    offset : float
        The half-plane's offset.

    Returns
    -------
    ndarray, shape (m, 2)
        The clipped polygon's vertices in order (m = 0 if empty).
    """
    out = []
    n = len(points)
    for k in range(n):
        p, q = points[k], points[(k + 1) % n]
        sp, sq = float(normal @ p) - offset, float(normal @ q) - offset
        if sp >= 0.0:
            out.append(p)
        if (sp >= 0.0) != (sq >= 0.0):
            out.append(p + (q - p) * (sp / (sp - sq)))
    return np.asarray(out, dtype=float).reshape(-1, 2)


def _meets(lo: np.ndarray, hi: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Which axis-aligned boxes [lo, hi] (rows of (c, 2)) meet the convex `polygon` (separating axes)."""
    if len(polygon) == 0:
        return np.zeros(len(lo), dtype=bool)
    keep = np.all(hi >= polygon.min(axis=0) - 1e-15, axis=1) & np.all(lo <= polygon.max(axis=0) + 1e-15, axis=1)
    m = len(polygon)
    for k in range(m):
        edge = polygon[(k + 1) % m] - polygon[k]
        axis = np.array([-edge[1], edge[0]])
        if not np.any(axis):
            continue
        proj = polygon @ axis
        pmin, pmax = proj.min(), proj.max()
        # the box's projection: centre ± half-extent
        centre = 0.5 * (lo + hi) @ axis
        half = 0.5 * ((hi - lo) @ np.abs(axis))
        tol = 1e-12 * float(np.abs(axis).sum())
        keep &= (centre + half >= pmin - tol) & (centre - half <= pmax + tol)
    return keep


def _box_bound(field, goal: np.ndarray, normal: np.ndarray, e_lo: np.ndarray, e_hi: np.ndarray) -> np.ndarray:
    """Σ_j min over the ends of [e_lo,j, e_hi,j] of l_j v̂_j (translation axes): a lower bound of l_iᵀv̂ per box."""
    count = len(e_lo)
    X_lo = np.empty((count, 3))
    X_hi = np.empty((count, 3))
    X_lo[:, :2] = e_lo + goal[:2]
    X_hi[:, :2] = e_hi + goal[:2]
    X_lo[:, 2] = X_hi[:, 2] = goal[2]
    v_lo = field.velocity(X_lo)[:, :2] * normal
    v_hi = field.velocity(X_hi)[:, :2] * normal
    return np.minimum(v_lo, v_hi).sum(axis=1)


def _face_infimum(domain, field, face: int, slab: float) -> tuple[float, tuple[float, ...], float]:
    """Lower bound of l_iᵀv̂ on the slab of translation face `face`, the cell centre where it is smallest, and
    the value of l_iᵀv̂ sampled there."""
    poly = np.asarray(domain.polygon, dtype=float)
    goal = np.asarray(field.goal, dtype=float)
    a, b = poly[face], poly[(face + 1) % len(poly)]
    length = float(np.linalg.norm(b - a))
    t = (b - a) / length
    n = np.asarray(domain.normals[face][:2], dtype=float)
    # the slab polygon in the face frame (u, s)
    rel = poly - a
    frame = np.column_stack([rel @ t, rel @ n])
    frame[face] = (0.0, 0.0)  # the face's own ends exactly on s = 0 (rounding must not clip the face away)
    frame[(face + 1) % len(poly)] = (length, 0.0)
    frame[:, 1] = np.maximum(frame[:, 1], 0.0)
    region = clip_halfplane(frame, np.array([0.0, -1.0]), -slab * (1.0 + 1e-12) - 1e-15)
    if len(region) == 0:
        return math.inf, (), math.inf
    u_min, u_max = float(region[:, 0].min()), float(region[:, 0].max())
    rows = ROWS if slab > 0.0 else 1
    s_edges = np.linspace(0.0, slab, rows + 1)
    u_edges = np.linspace(u_min, u_max, INITIAL_CELLS + 1)
    lo = np.column_stack([np.tile(u_edges[:-1], rows), np.repeat(s_edges[:-1], INITIAL_CELLS)])
    hi = np.column_stack([np.tile(u_edges[1:], rows), np.repeat(s_edges[1:], INITIAL_CELLS)])
    corners_uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=float)

    def bounds(lo, hi):
        keep = _meets(lo, hi, region)
        lo, hi = lo[keep], hi[keep]
        pts = lo[:, None, :] + corners_uv[None, :, :] * (hi - lo)[:, None, :]  # (c, 4, 2) in (u, s)
        xy = a + pts[..., :1] * t + pts[..., 1:] * n - goal[:2]  # errors at the corners
        return lo, hi, _box_bound(field, goal, n, xy.min(axis=1), xy.max(axis=1))

    def centres(lo_c, hi_c) -> np.ndarray:
        mid = 0.5 * (lo_c + hi_c)
        return a + mid[..., :1] * t + mid[..., 1:] * n

    def centre(lo_c, hi_c) -> tuple[float, float, float]:
        xy = centres(lo_c, hi_c)
        return (float(xy[0]), float(xy[1]), float(goal[2]))

    splits = ((False, False), (True, False), (False, True), (True, True)) if slab > 0.0 else ((False, False),
                                                                                            (True, False))
    lo, hi, value = bounds(lo, hi)
    proven, proven_point = math.inf, ()  # the smallest bound among the cells shown positive, and where
    for _ in range(REFINEMENTS + 1):
        bad = value <= 0.0
        if np.any(~bad):
            k = int(np.argmin(np.where(bad, math.inf, value)))
            if value[k] < proven:
                proven, proven_point = float(value[k]), centre(lo[k], hi[k])
        if not np.any(bad):
            return proven, proven_point, proven
        lo, hi, value = lo[bad], hi[bad], value[bad]
        X = np.column_stack([centres(lo, hi), np.full(len(lo), goal[2])])
        beta = domain.beta(X)
        inside = np.all(beta >= -1e-12, axis=1) & (beta[:, face] <= slab + 1e-12)
        sampled = np.where(inside, field.velocity(X)[:, :2] @ n, math.inf)
        if _ == REFINEMENTS or sampled.min() <= 0.0 or len(lo) > MAX_CELLS // len(splits):
            break  # refined enough, a real counterexample, or too many cells: report the worst
        mid = 0.5 * (lo + hi)
        if slab <= 0.0:
            mid[:, 1] = hi[:, 1]
        parts_lo = [np.where(np.array(sel), mid, lo) for sel in splits]
        parts_hi = [np.where(np.array(sel), hi, mid) for sel in splits]
        lo, hi, value = bounds(np.concatenate(parts_lo), np.concatenate(parts_hi))
        if not len(value):
            return proven, proven_point, proven
    if sampled.min() <= 0.0:  # a real counterexample inside the slab
        i = int(np.argmin(sampled))
        return float(sampled[i]), centre(lo[i], hi[i]), float(sampled[i])
    i = int(np.argmin(value))
    return float(value[i]), centre(lo[i], hi[i]), float(sampled.min())


def monotone_inward_infimum(domain, field, slab: float) -> tuple[float, int, tuple[float, ...]]:
    """Lower bound of l_iᵀv̂ over {x ∈ 𝒫 : 0 ≤ β_i(x) ≤ slab} for every face (21), with the face and point.

    Sound for separable fields whose every v̂_j is decreasing in e_j (the fast field's profiles are), see the module
    doc. Where the bound is not positive, the point reported is where l_iᵀv̂ was sampled smallest, and the value is
    that sample if it is negative (a real counterexample), else the bound.

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    field : FastField
        A separable field with monotone axis profiles (`velocity`, `axis_velocity`, `goal`).
    slab : float
        b of the slab (21) condition, ≥ 0 (0: the faces only).

    Returns
    -------
    value : float
        The smallest lower bound over the faces (> 0: (21) holds on every slab).
    face : int
        The face where it was found.
    point : tuple of 3 float
        The state where it was found.
    """
    worst, worst_face, worst_point = math.inf, -1, ()
    nface = len(domain.polygon)
    for i in range(nface):
        value, point, sampled = _face_infimum(domain, field, i, slab)
        if value <= 0.0 and sampled < value:
            value = sampled
        if value < worst:
            worst, worst_face, worst_point = value, i, point
    value, face, point = theta_face_infimum(domain, field, slab)
    if value < worst:
        return value, face, point
    return worst, worst_face, worst_point


def theta_face_infimum(domain, field, slab: float) -> tuple[float, int, tuple[float, ...]]:
    """Exact minimum of l_iᵀv̂ over the slabs of the two θ faces of (21): v̂_θ is monotone in θ, so the ends of each
    slab bound it.

    Parameters
    ----------
    domain : ConvexDomain
        The domain 𝒫; its θ faces are the last two faces.
    field : object
        A separable field with ``goal`` and ``axis_velocity(j, e)``.
    slab : float
        The slab width b (rad on the θ faces).

    Returns
    -------
    tuple of (float, int, tuple of float)
        The minimum, its face index and a point where it is reached (x, y of the goal).
    """
    goal = field.goal
    nface = len(domain.polygon)
    lo, hi = domain.theta
    worst, worst_face, worst_point = math.inf, -1, ()
    for face, theta_edge in ((nface, lo), (nface + 1, hi)):
        inner = theta_edge + slab if face == nface else theta_edge - slab
        vals = [domain.normals[face][2] * field.axis_velocity(2, th - goal[2]) for th in (theta_edge, inner)]
        if min(vals) < worst:
            worst, worst_face = min(vals), face
            worst_point = (float(goal[0]), float(goal[1]), float(theta_edge if vals[0] <= vals[1] else inner))
    return worst, worst_face, worst_point
