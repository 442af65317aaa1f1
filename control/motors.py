"""Motors of the planar (Sawyer) plant (§2, docs/plant.md): the four-motor geometry whose zonotope is the 12-face
envelope of eq. (4), and the force derating with skew |θ| (zero at θ₀ = 1.8°)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from minifab.control.envelope import Envelope
from minifab.control.errors import ControlError

__all__ = ["DERATING_LAWS", "SKEW_ZERO", "MotorGeometry", "SkewDerating", "zonotope_faces"]

#: The angle at which a Sawyer motor's force capability reaches zero (§2): 1.8°.
SKEW_ZERO = math.radians(1.8)


DERATING_LAWS = ("cos", "linear", "sinc")


# --- motors and the acceleration envelope ------------------------------------------------------------------------
@dataclass(frozen=True)
class MotorGeometry:
    """Four linear motors in the body frame (default: reproduces Table 1).

    Parameters
    ----------
    force_limits : tuple of 4 float, optional
        F_k in N for (x-motor at +d_y, x-motor at −d_y, y-motor at +d_x, y-motor at −d_x).
    offsets : tuple of 2 float, optional
        (d_y, d_x) in m, the lever arms of the x-motors and of the y-motors.
    mass : float, optional
        The mass in kg.
    inertia : float, optional
        The inertia about the reference point (the centre of mass) in kg·m².

    Raises
    ------
    ControlError
        If a limit, lever arm, the mass or the inertia is not positive and finite.
    """

    force_limits: tuple[float, float, float, float] = (25.0, 25.0, 25.0, 25.0)
    offsets: tuple[float, float] = (0.05, 0.05)
    mass: float = 1.35
    inertia: float = 4.465e-3

    def __post_init__(self) -> None:
        limits = tuple(float(f) for f in self.force_limits)
        offsets = tuple(float(d) for d in self.offsets)
        if len(limits) != 4 or not all(math.isfinite(f) and f > 0 for f in limits):
            raise ControlError(f"motor force_limits must be 4 positive finite numbers (N), got {self.force_limits!r}")
        if len(offsets) != 2 or not all(math.isfinite(d) and d > 0 for d in offsets):
            raise ControlError(f"motor offsets must be 2 positive finite lever arms (m), got {self.offsets!r}")
        for name in ("mass", "inertia"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ControlError(f"{name} must be a positive finite number, got {value!r}")
        object.__setattr__(self, "force_limits", limits)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "inertia", float(self.inertia))

    def wrench_matrix(self) -> np.ndarray:
        """W (3×4): the body wrench (F_x, F_y, τ) of unit motor forces; τ = x F_y − y F_x about the centre.

        Returns
        -------
        ndarray, shape (3, 4)
            W, one column per motor.
        """
        dy, dx = self.offsets
        return np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [-dy, dy, dx, -dx]])

    def accel_matrix(self) -> np.ndarray:
        """A (3×4): body acceleration (ẍ, ÿ, θ̈) per unit motor force, diag(1/m, 1/m, 1/J) W.

        Returns
        -------
        ndarray, shape (3, 4)
            A, one column per motor.
        """
        return np.diag([1.0 / self.mass, 1.0 / self.mass, 1.0 / self.inertia]) @ self.wrench_matrix()

    def generators(self) -> np.ndarray:
        """g_k (4×3): the acceleration of motor k alone at full force; the envelope is Σ_k [−1, 1] g_k.

        Returns
        -------
        ndarray, shape (4, 3)
            g_k, one row per motor.
        """
        return (self.accel_matrix() * np.asarray(self.force_limits)).T

    def envelope(self) -> Envelope:
        """The 12-face envelope of eq. (4) for the box |f_k| ≤ F_k: the zonotope's faces ±n/h, n = g_i × g_j.

        Returns
        -------
        Envelope
            The motors' acceleration envelope (undrated).
        """
        return Envelope(tuple(map(tuple, zonotope_faces(self.generators()))))

    def vertex_accelerations(self) -> np.ndarray:
        """All 16 corner accelerations Σ_k ±g_k (the zonotope's vertices are among them).

        Returns
        -------
        ndarray, shape (16, 3)
            One corner per sign pattern.
        """
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=4)))
        return signs @ self.generators()


def zonotope_faces(generators: np.ndarray) -> np.ndarray:
    """The 12 face vectors q (Υ = max qᵀu) of the zonotope Σ_k [−1, 1] g_k for 4 generators in general position.

    Each pair (i, j) spans a pair of opposite faces with normal n = g_i × g_j; the support of the zonotope along n is
    h = Σ_k |nᵀg_k| (the pair's own terms vanish), so the face is nᵀu ≤ h, i.e. q = n/h (and −q opposite).

    Parameters
    ----------
    generators : ndarray, shape (4, 3)
        The generators g_k.

    Returns
    -------
    ndarray, shape (12, 3)
        The face vectors, q and −q for each pair (i, j) in turn.

    Raises
    ------
    ControlError
        If two generators are parallel or the generators do not span (x, y, θ).
    """
    g = np.asarray(generators, dtype=float)
    faces = []
    for i, j in itertools.combinations(range(len(g)), 2):
        n = np.cross(g[i], g[j])
        h = float(np.sum(np.abs(g @ n)))
        if np.linalg.norm(n) <= 1e-12 * np.linalg.norm(g[i]) * np.linalg.norm(g[j]) or h <= 0.0:
            raise ControlError(
                f"motors {i} and {j} are parallel or the motors do not span (x, y, θ): no 12-face envelope"
            )
        faces += [n / h, -n / h]
    return np.array(faces)


# --- skew derating -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkewDerating:
    """Force capability factor f(θ) ∈ [0, 1], even, non-increasing in |θ|, f(0) = 1, f(±θ₀) = 0 (§2).

    cos: f = cos(π/2 · r); linear: f = 1 − r; sinc: f = sin(πr)/(πr) (the tooth phase averaged over a motor of
    length L = pitch/θ₀); r = |θ|/θ₀.

    Parameters
    ----------
    law : str, optional
        The derating law, one of `DERATING_LAWS`.
    zero_angle : float, optional
        θ₀ (rad), where the force capability reaches zero (`SKEW_ZERO`).

    Raises
    ------
    ControlError
        If the law is unknown or θ₀ is not positive and finite.
    """

    law: str = "cos"
    zero_angle: float = SKEW_ZERO

    def __post_init__(self) -> None:
        if self.law not in DERATING_LAWS:
            raise ControlError(f"unknown skew derating law {self.law!r} (known: {', '.join(DERATING_LAWS)})")
        if not (math.isfinite(self.zero_angle) and self.zero_angle > 0):
            raise ControlError(f"skew zero angle must be positive and finite, got {self.zero_angle!r}")

    def factor(self, theta: float) -> float:
        """The capability factor f(θ).

        Parameters
        ----------
        theta : float
            The skew θ (rad).

        Returns
        -------
        float
            f(θ) ∈ [0, 1] (0 for |θ| ≥ θ₀).
        """
        r = abs(float(theta)) / self.zero_angle
        if r >= 1.0:
            return 0.0
        if self.law == "cos":
            return math.cos(0.5 * math.pi * r)
        if self.law == "linear":
            return 1.0 - r
        return 1.0 if r == 0.0 else math.sin(math.pi * r) / (math.pi * r)
