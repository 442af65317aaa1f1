"""A time-efficient non-separable velocity field: a braking curve along the straight line to the goal.

With e = x − x*, the metric P = V of (3) and r = ‖e‖_P = √(eᵀPe), the field is v̂(x) = −φ(r) e/r, so ‖v̂‖_V = φ(r)
in every direction: an axis move cruises at the full speed budget, where a separable field must share it between
the axes (c_x² + c_y² + 4c_θ² ≤ ρ²). φ is the fast field's profile (`minifab.control.fast_field`) in r: a linear
zone K r up to e₀ = a/K², the braking curve √(2a(r − e₀/2)) beyond, smoothly saturated at the cruise speed v_c,
f = b (1 + (b/v_c)ⁿ)^(−1/n) with n = `SHARPNESS`. φ is increasing and concave with φ(0) = 0, 0 ≤ φ′ ≤ K, φφ′ ≤ a.

Along the flow of v̂ the direction ê = e/r is constant and ṙ = −φ, so Dv̂ v̂ = φφ′(r) ê: footnote 1's U₁ ≤ a·Υ_max
with Υ_max = max over ‖ê‖_P = 1 of Υ(ê) = max_i ‖P^(−1/2) q_i‖. The Jacobian is
Dv̂ = −h I − (φ′ − h) ê (Pê)ᵀ with h = φ/r ∈ [φ′, K]: eigenvalue −φ′ along ê and −h on the P-orthogonal plane, so
‖Dv̂‖₂ ≤ h·max(1, ‖ê‖‖Pê‖) ≤ K·(κ + 1)/(2√κ), κ = max P/min P (Kantorovich) — the D of `max_slope_norm`. On face i,
l_iᵀv̂ = h (β_i(x*) − β_i(x)) > 0 wherever β_i(x) < β_i(x*): (21) holds on every convex area by construction.
v̂ = −P⁻¹∇Ψ(r(x)) with Ψ′ = φ, Ψ∘r convex, so v̂ is monotone in the P inner product (the clearance argument,
docs/control.md "The direct field").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SHARPNESS", "DirectField", "kantorovich"]

#: Grid points of r in `DirectField.max_slope_norm`.
_SLOPE_GRID = 4000
#: Exponent n of the cruise saturation f = b (1 + (b/v_c)ⁿ)^(−1/n) (three square roots on the hot path).
SHARPNESS = 8


def kantorovich(metric) -> float:
    """max over ‖ê‖_P = 1 of ‖ê‖‖Pê‖ = (κ + 1)/(2√κ) with κ = max P / min P (P diagonal, positive).

    Parameters
    ----------
    metric : sequence of 3 float
        The diagonal of P.

    Returns
    -------
    float
        The factor (≥ 1) by which ‖Dv̂‖₂ may exceed the profile's slope bound K.
    """
    kappa = max(metric) / min(metric)
    return (kappa + 1.0) / (2.0 * math.sqrt(kappa))


@dataclass(frozen=True)
class DirectField:
    """v̂ = −φ(‖e‖_P) e/‖e‖_P (see the module doc).

    Parameters
    ----------
    goal : tuple of 3 float
        The goal x* = (x, y, θ).
    cruise : float
        The cruise speed v_c of the saturation (φ < v_c), > 0.
    accel : float
        The braking deceleration a of φ (in ‖·‖_P per second), > 0.
    gain : float
        The slope K of φ at the goal, > 0.
    metric : tuple of 3 float
        The diagonal of P (the velocity norm V of (3)).
    radius : float
        r_max: the bounds (`max_slope_norm`) hold for ‖x − x*‖_P ≤ radius (the area's farthest vertex), > 0.

    Raises
    ------
    ControlError
        If cruise, accel, gain or the metric are not positive finite numbers.
    """

    goal: tuple[float, float, float]
    cruise: float
    accel: float
    gain: float
    metric: tuple[float, float, float]
    radius: float

    name = "direct"
    separable = False

    def __post_init__(self) -> None:
        values = (self.cruise, self.accel, self.gain, self.radius, *self.metric)
        if len(self.metric) != 3 or not all(math.isfinite(c) and c > 0 for c in values):
            from minifab.control.errors import ControlError

            raise ControlError(f"direct field needs positive finite cruise, accel, gain, radius and metric, got "
                               f"{values!r}")
        object.__setattr__(self, "goal", tuple(float(c) for c in self.goal))
        object.__setattr__(self, "metric", tuple(float(c) for c in self.metric))
        for label in ("cruise", "accel", "gain", "radius"):
            object.__setattr__(self, label, float(getattr(self, label)))
        object.__setattr__(self, "_e0", self.accel / (self.gain * self.gain))
        object.__setattr__(self, "_inv_vc", 1.0 / self.cruise)

    # --- the profile φ(r) -------------------------------------------------------------------------------------
    def profile(self, r: float) -> tuple[float, float, float]:
        """(φ(r), φ′(r), h = φ(r)/r) at r = ‖e‖_P ≥ 0 (h = K at r = 0), plain floats.

        Parameters
        ----------
        r : float
            The distance ‖x − x*‖_P.

        Returns
        -------
        tuple of 3 float
            φ, φ′ and φ/r.
        """
        K = self.gain
        if r <= self._e0:
            b, db = K * r, K
        else:
            b = math.sqrt(2.0 * self.accel * (r - 0.5 * self._e0))
            db = self.accel / b
        z = b * self._inv_vc
        z2 = z * z
        z4 = z2 * z2
        s = 1.0 + z4 * z4
        root = math.sqrt(math.sqrt(math.sqrt(s)))
        f = b / root
        h = K / root if r <= self._e0 else f / r
        return f, db / (s * root), h

    def _profile_np(self, r: np.ndarray):
        K, e0 = self.gain, self._e0
        lin = r <= e0
        b = np.where(lin, K * r, np.sqrt(2.0 * self.accel * np.maximum(r - 0.5 * e0, 0.5 * e0)))
        db = np.where(lin, K, self.accel / np.where(b > 0, b, 1.0))
        s = 1.0 + (b * self._inv_vc) ** SHARPNESS
        root = s ** (1.0 / SHARPNESS)
        f = b / root
        h = np.where(lin, K / root, f / np.where(r > 0, r, 1.0))
        return f, db / (s * root), h

    # --- hot path: plain floats ------------------------------------------------------------------------------
    def point_velocity(self, x) -> tuple[float, float, float]:
        """v̂(x) as plain floats (the controller's hot path).

        Parameters
        ----------
        x : sequence of 3 float
            The state (x, y, θ).

        Returns
        -------
        tuple of 3 float
            v̂(x) = −h(r) e.
        """
        g, P = self.goal, self.metric
        e0, e1, e2 = x[0] - g[0], x[1] - g[1], x[2] - g[2]
        h = self.profile(math.sqrt(P[0] * e0 * e0 + P[1] * e1 * e1 + P[2] * e2 * e2))[2]
        return -h * e0, -h * e1, -h * e2

    def flow(self, x, v) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(v̂(x), Dv̂(x) v) as plain floats: Dv̂ v = −h v − (φ′ − h)(eᵀPv/r²) e.

        Parameters
        ----------
        x : sequence of 3 float
            The state (x, y, θ).
        v : sequence of 3 float
            A velocity.

        Returns
        -------
        tuple of (tuple of 3 float, tuple of 3 float)
            v̂(x) and Dv̂(x) v.
        """
        g, P = self.goal, self.metric
        e0, e1, e2 = x[0] - g[0], x[1] - g[1], x[2] - g[2]
        r2 = P[0] * e0 * e0 + P[1] * e1 * e1 + P[2] * e2 * e2
        _, dphi, h = self.profile(math.sqrt(r2))
        c = (dphi - h) * (P[0] * e0 * v[0] + P[1] * e1 * v[1] + P[2] * e2 * v[2]) / r2 if r2 > 0.0 else 0.0
        return (-h * e0, -h * e1, -h * e2), (-h * v[0] - c * e0, -h * v[1] - c * e1, -h * v[2] - c * e2)

    # --- numpy versions ------------------------------------------------------------------------------------
    def _errors(self, x):
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        r = np.sqrt(np.sum(np.asarray(self.metric) * e * e, axis=-1))
        return e, r

    def velocity(self, x) -> np.ndarray:
        """v̂(x); x may be (3,) or (n, 3).

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            One state (x, y, θ) or n of them.

        Returns
        -------
        ndarray, shape of x
            v̂(x) = −φ(r) e/r.
        """
        e, r = self._errors(x)
        h = self._profile_np(r)[2]
        return -np.asarray(h)[..., None] * e

    def jacobian_product(self, x, v) -> np.ndarray:
        """Dv̂(x) v row by row; x and v may be (3,) or (n, 3).

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            States (x, y, θ).
        v : array_like, shape of x
            Velocities.

        Returns
        -------
        ndarray, shape of x
            Dv̂(x) v = −h v − (φ′ − h)(eᵀPv/r²) e.
        """
        e, r = self._errors(x)
        v = np.asarray(v, dtype=float)
        _, dphi, h = self._profile_np(r)
        r2 = r * r
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.where(r2 > 0.0, (dphi - h) * np.sum(np.asarray(self.metric) * e * v, axis=-1) / r2, 0.0)
        return -np.asarray(h)[..., None] * v - np.asarray(c)[..., None] * e

    def jacobian(self, x) -> np.ndarray:
        """Dv̂(x) = −h I − (φ′ − h) ê (Pê)ᵀ.

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).

        Returns
        -------
        ndarray, shape (3, 3)
            The Jacobian of v̂ at x.
        """
        e, r = self._errors(x)
        _, dphi, h = self._profile_np(np.asarray(r))
        out = -float(h) * np.eye(3)
        if r > 0.0:
            out -= float(dphi - h) * np.outer(e, np.asarray(self.metric) * e) / float(r * r)
        return out

    # --- certified constants ---------------------------------------------------------------------------------
    def max_slope_norm(self) -> float:
        """D ≥ sup ‖Dv̂(x)‖₂ over ‖x − x*‖_P ≤ `radius`.

        With λ = 1 − φ′/h ∈ [0, 1], Dv̂ = −h(I − λ ê(Pê)ᵀ) and I − ê(Pê)ᵀ is an oblique projection of norm
        ‖ê‖‖Pê‖ ≤ κ′ = `kantorovich`(P), so by convexity in λ, ‖Dv̂‖₂ ≤ φ′ + κ′(h − φ′) = (1 − κ′)φ′ + κ′h. φ′ and h
        both decrease in r, so on each interval [r_k, r_(k+1)] of a grid this is at most
        (1 − κ′)φ′(r_(k+1)) + κ′h(r_k): the largest such value is D (≈ 1.02 K for P = diag(1, 1, 4), where the
        crude bound κ′K is 1.25 K).

        Returns
        -------
        float
            The bound D.
        """
        kappa = kantorovich(self.metric)
        grid = np.concatenate([[0.0], np.geomspace(1e-6 * min(self._e0, self.radius), self.radius, _SLOPE_GRID)])
        _, dphi, h = self._profile_np(grid)
        h = np.where(grid > 0, h, self.gain)
        return float(np.max((1.0 - kappa) * dphi[1:] + kappa * h[:-1]))

    def max_dissipation(self) -> float:
        """Λ ≥ sup λ_max(−(Dv̂ + Dv̂ᵀ)/2) over ‖x − x*‖_P ≤ `radius`: the rate of the 𝒩_v invariance condition k > Λ.

        −Dv̂ = h I − (h − φ′) ê(Pê)ᵀ; the symmetric part of ê(Pê)ᵀ has least eigenvalue (1 − ‖ê‖‖Pê‖)/2 ≥
        (1 − κ′)/2, so λ_max ≤ h + c(h − φ′) = (1 + c)h − cφ′ with c = (κ′ − 1)/2; on each grid interval this is at most
        (1 + c)h(r_k) − cφ′(r_(k+1)) (both decrease in r). Λ ≈ 1.007 K for P = diag(1, 1, 4).

        Returns
        -------
        float
            The bound Λ.
        """
        c = 0.5 * (kantorovich(self.metric) - 1.0)
        grid = np.concatenate([[0.0], np.geomspace(1e-6 * min(self._e0, self.radius), self.radius, _SLOPE_GRID)])
        _, dphi, h = self._profile_np(grid)
        h = np.where(grid > 0, h, self.gain)
        return float(np.max((1.0 + c) * h[:-1] - c * dphi[1:]))

    def max_abs_slope(self) -> np.ndarray:
        """D per axis (each axis' Lipschitz constant is at most ‖Dv̂‖₂ ≤ D), for code written for separable fields.

        Returns
        -------
        ndarray, shape (3,)
            (D, D, D).
        """
        return np.full(3, self.max_slope_norm())

    def max_feedforward_factor(self) -> float:
        """sup_r φ(r)φ′(r) ≤ a: b b′ ≤ a (K² r ≤ K² e₀ = a on the linear zone, a beyond) and the saturation's
        factor g^(n+2) ≤ 1.

        Returns
        -------
        float
            The deceleration a.
        """
        return self.accel
