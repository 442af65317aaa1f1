"""Convex acceleration envelope Υ of eq. (4): a rhombic dodecahedron with 12 faces q_i.

Υ(u) = max_i q_iᵀu is positively homogeneous and subadditive (a gauge), so u/Υ(u) is the largest achievable
acceleration in the direction of u, and Υ(Σ w_j u_j) ≤ Σ w_j Υ(u_j) for w_j ≥ 0 (used by the join controller).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from minifab.control.errors import ControlError

__all__ = ["TABLE1_ENVELOPE", "TABLE1_FACES", "Envelope", "symmetric_half"]

#: Table 1 of the paper: L_{1,2} = ±0.027 x, L_{3,4} = ±0.027 y, L_{5-12} = (±0.014, ±0.014, ±8.93e-4); s²/m, s²/rad.
TABLE1_FACES: tuple[tuple[float, float, float], ...] = (
    (0.027, 0.0, 0.0),
    (-0.027, 0.0, 0.0),
    (0.0, 0.027, 0.0),
    (0.0, -0.027, 0.0),
    *(
        (sx * 0.014, sy * 0.014, st * 8.93e-4)
        for sx, sy, st in itertools.product((1.0, -1.0), repeat=3)
    ),
)


@dataclass(frozen=True)
class Envelope:
    """The 12-face acceleration envelope {u : Υ(u) ≤ 1} of eq. (2), (4).

    Parameters
    ----------
    faces : tuple of (float, float, float), optional
        The 12 face vectors q_i of Υ(u) = max_i q_iᵀu (s²/m, s²/m, s²/rad); Table 1's by default.

    Attributes
    ----------
    q : ndarray, shape (12, 3)
        `faces` as an array.

    Raises
    ------
    ControlError
        If there are not 12 finite faces of 3 components, or the origin is not interior (Υ unbounded).
    """

    faces: tuple[tuple[float, float, float], ...] = TABLE1_FACES
    q: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        q = np.asarray(self.faces, dtype=float)
        if q.shape != (12, 3):
            raise ControlError(f"envelope needs 12 faces of 3 components (eq. 4), got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ControlError("envelope faces must be finite numbers")
        # The origin must be interior: Υ(u) > 0 for every u ≠ 0, i.e. the q_i positively span R³.
        for axis in np.vstack([np.eye(3), -np.eye(3)]):
            if np.max(q @ axis) <= 0.0:
                raise ControlError(f"envelope is unbounded along {axis.tolist()}: no face q_i has q_iᵀu > 0 there")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "faces", tuple(tuple(float(c) for c in row) for row in q))

    def upsilon(self, u) -> float:
        """Υ(u) of eq. (4).

        Parameters
        ----------
        u : array_like, shape (3,)
            An acceleration (ẍ, ÿ, θ̈).

        Returns
        -------
        float
            Υ(u) = max_i q_iᵀu; u is achievable iff Υ(u) ≤ 1 (2).
        """
        return float(np.max(self.q @ np.asarray(u, dtype=float)))

    def max_acceleration(self, direction) -> np.ndarray:
        """u/Υ(u): the largest achievable acceleration in the direction of u.

        Parameters
        ----------
        direction : array_like, shape (3,)
            The direction u (any non-zero length).

        Returns
        -------
        ndarray, shape (3,)
            u/Υ(u).
        """
        d = np.asarray(direction, dtype=float)
        return d / self.upsilon(d)

    def axis_limits(self) -> np.ndarray:
        """Largest pure acceleration along each axis, max(1/Υ(e_j), 1/Υ(−e_j)) conservatively the smaller one.

        Returns
        -------
        ndarray, shape (3,)
            1/max(Υ(e_j), Υ(−e_j)) per axis j.
        """
        eye = np.eye(3)
        return np.array([1.0 / max(self.upsilon(e), self.upsilon(-e)) for e in eye])

    def dual_norms(self) -> np.ndarray:
        """‖q_i‖ for each face: Υ(u) ≤ max_i ‖q_i‖ · ‖u‖ (Cauchy–Schwarz).

        Returns
        -------
        ndarray, shape (12,)
            The Euclidean norm of each face vector q_i.
        """
        return np.linalg.norm(self.q, axis=1)


TABLE1_ENVELOPE = Envelope()


def symmetric_half(faces: list[tuple[float, float, float]]) -> list[tuple[float, float, float]] | None:
    """One face of each pair (q, −q) if the faces come in such pairs exactly, else None.

    Parameters
    ----------
    faces : list of (float, float, float)
        Face vectors q_i.

    Returns
    -------
    list of (float, float, float) or None
        One face of each pair (q, −q), in order of first appearance, or None if some face has no exact opposite.
    """
    remaining = list(faces)
    half = []
    while remaining:
        q = remaining.pop(0)
        minus = (-q[0], -q[1], -q[2])
        if minus not in remaining:
            return None
        remaining.remove(minus)
        half.append(q)
    return half
