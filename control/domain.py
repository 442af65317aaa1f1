"""Convex domain 𝒫 of eqs. (5)–(7) in (x, y, θ): half-spaces β_i(x) = l_iᵀx − c_i ≥ 0 with ‖l_i‖ = 1.

Built from a convex polygon in the plane (the domain of the courier's reference point) and θ bounds; translation
faces have l_i = (n_x, n_y, 0) with n the polygon edge's inward normal, the two angle faces l = (0, 0, ±1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from minifab.control.errors import DomainError

__all__ = ["COLLINEAR_TOLERANCE", "ConvexDomain"]

#: Relative tolerance below which two faces count as parallel (and vertices as collinear).
COLLINEAR_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ConvexDomain:
    """𝒫 = {x ∈ R³ : l_iᵀx − c_i ≥ 0 ∀i} (eq. 6, 7); `polygon` is the translation part, counter-clockwise.

    Parameters
    ----------
    polygon : tuple of (float, float)
        Vertices of the convex translation polygon (m), not closed; stored counter-clockwise.
    theta : tuple of (float, float)
        The bounds [θ_min, θ_max] (rad), θ_min < θ_max.

    Attributes
    ----------
    normals : ndarray, shape (N, 3)
        The unit normals l_i: one per polygon edge (inward, θ component 0), then (0, 0, 1) and (0, 0, −1).
    offsets : ndarray, shape (N,)
        The offsets c_i, in the order of `normals`.

    Raises
    ------
    DomainError
        If the polygon is not convex, degenerate, has collinear vertices, or the θ bounds are invalid.
    """

    polygon: tuple[tuple[float, float], ...]
    theta: tuple[float, float]
    normals: np.ndarray = field(init=False, repr=False, compare=False)
    offsets: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        vertices = _checked_convex_ccw(self.polygon)
        lo, hi = (float(self.theta[0]), float(self.theta[1]))
        if not (np.isfinite(lo) and np.isfinite(hi)) or not lo < hi:
            raise DomainError(f"θ bounds must be finite with θ_min < θ_max, got [{lo}, {hi}]")
        normals, offsets = [], []
        n = len(vertices)
        for i in range(n):
            p, q = np.array(vertices[i]), np.array(vertices[(i + 1) % n])
            edge = q - p
            inward = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)  # left normal of a ccw edge
            normals.append([inward[0], inward[1], 0.0])
            offsets.append(float(inward @ p))
        normals += [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
        offsets += [lo, -hi]
        object.__setattr__(self, "polygon", tuple(vertices))
        object.__setattr__(self, "theta", (lo, hi))
        object.__setattr__(self, "normals", np.array(normals))
        object.__setattr__(self, "offsets", np.array(offsets))

    @classmethod
    def from_polygon(cls, points: Sequence[Sequence[float]], theta: Sequence[float]) -> ConvexDomain:
        """A domain from a convex polygon (either orientation, not closed) and [θ_min, θ_max].

        Parameters
        ----------
        points : sequence of (float, float)
            The polygon's vertices (m), clockwise or counter-clockwise, not closed.
        theta : sequence of float
            The bounds [θ_min, θ_max] (rad).

        Returns
        -------
        ConvexDomain
            The domain 𝒫 (polygon × θ bounds).
        """
        return cls(tuple((float(p[0]), float(p[1])) for p in points), (float(theta[0]), float(theta[1])))

    @property
    def face_count(self) -> int:
        """Number N of faces: the polygon's edges plus the two θ faces."""
        return len(self.offsets)

    def beta(self, x) -> np.ndarray:
        """β_i(x) = l_iᵀx − c_i for every face (eq. 7); all ≥ 0 inside 𝒫.

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            One state (x, y, θ) or n of them.

        Returns
        -------
        ndarray, shape (N,) or (n, N)
            β_i(x) for every face.
        """
        return np.asarray(x, dtype=float) @ self.normals.T - self.offsets

    def margin(self, x) -> float:
        """min_i β_i(x): the distance to the nearest face (negative outside).

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).

        Returns
        -------
        float
            min_i β_i(x).
        """
        return float(np.min(self.beta(x)))

    def contains(self, x, tolerance: float = 0.0) -> bool:
        """Whether x ∈ 𝒫, up to `tolerance`.

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).
        tolerance : float, optional
            How far outside a face (min_i β_i ≥ −tolerance) still counts as inside.

        Returns
        -------
        bool
            True if min_i β_i(x) ≥ −tolerance.
        """
        return self.margin(x) >= -tolerance

    def shapely_polygon(self) -> Polygon:
        """The translation polygon as a shapely geometry.

        Returns
        -------
        shapely.geometry.Polygon
            The polygon of `polygon`.
        """
        return Polygon(self.polygon)

    def vertices3(self) -> np.ndarray:
        """The 2·n vertices of the prism 𝒫 (polygon × θ bounds).

        Returns
        -------
        ndarray, shape (2n, 3)
            The polygon's vertices at θ_min, then at θ_max.
        """
        return np.array([[px, py, t] for t in self.theta for (px, py) in self.polygon])

    def inradius_xy(self) -> float:
        """Radius of the largest disc inside the translation polygon (a size measure for tolerances).

        Returns
        -------
        float
            The inradius (m); where shapely lacks ``maximum_inscribed_circle``, 2·area/perimeter.
        """
        poly = self.shapely_polygon()
        return float(shapely.maximum_inscribed_circle(poly).length) if hasattr(shapely, "maximum_inscribed_circle") \
            else float(poly.area / poly.length * 2.0)


def _checked_convex_ccw(points: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    """Validate a convex polygon; return its vertices counter-clockwise with collinear vertices rejected."""
    try:
        pts = [(float(p[0]), float(p[1])) for p in points]
    except (TypeError, ValueError, IndexError) as error:
        raise DomainError(f"polygon must be a list of [x, y] pairs: {error}") from None
    if len(pts) >= 2 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(pts) < 3:
        raise DomainError(f"polygon needs at least 3 vertices, got {len(pts)}")
    if not all(np.isfinite(c) for p in pts for c in p):
        raise DomainError("polygon vertices must be finite numbers")
    poly = Polygon(pts)
    if not poly.is_valid:
        raise DomainError(f"polygon is self-intersecting or invalid ({shapely.is_valid_reason(poly)})")
    scale = max(max(abs(c) for p in pts for c in p), 1e-12)
    if poly.area <= COLLINEAR_TOLERANCE * scale * scale:
        raise DomainError("polygon is degenerate (zero area)")
    if poly.convex_hull.area - poly.area > 1e-9 * poly.area:
        raise DomainError("polygon is not convex")
    if not shapely.is_ccw(poly.exterior):
        pts = pts[::-1]
    n = len(pts)
    for i in range(n):
        a, b, c = np.array(pts[i - 1]), np.array(pts[i]), np.array(pts[(i + 1) % n])
        cross = float((b - a)[0] * (c - b)[1] - (b - a)[1] * (c - b)[0])
        if abs(cross) <= COLLINEAR_TOLERANCE * np.linalg.norm(b - a) * np.linalg.norm(c - b):
            raise DomainError(
                f"polygon vertex {i} at ({b[0]:g}, {b[1]:g}) is collinear with its neighbours: faces must have "
                "distinct normals (eq. 6–7)"
            )
        if np.linalg.norm(b - a) == 0.0:
            raise DomainError(f"polygon vertex {i} repeats the previous vertex")
    return pts
