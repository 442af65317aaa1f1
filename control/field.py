"""Velocity fields v̂ = −V* Dγᵀ (eq. 10) from separable distance functions γ (eq. 9).

A field here is separable per axis: v̂_j depends only on e_j = x_j − x*_j, so Dv̂ is diagonal. Each field gives its
per-axis speed profile `axis_velocity(j, e)` = v̂_j and slope `axis_slope(j, e)` = ∂v̂_j/∂x_j (both plain floats, the
controller's hot path), numpy versions for certification and plots, and the critical points of the
feed-forward product v̂_j ∂v̂_j/∂x_j (where it peaks), so certificates take exact one-dimensional maxima.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["FIELD_KINDS", "PAPER_FF_PEAK", "PaperField", "design_field", "make_field"]

#: s = 1 + t peaks t(t+2)/(1+t)^5 at s² = 5/3: the |e|/α where |v̂_j ∂v̂_j/∂x_j| of eq. (9) is largest.
PAPER_FF_PEAK = math.sqrt(5.0 / 3.0) - 1.0


@dataclass(frozen=True)
class PaperField:
    """γ(x) = Σ_j e_j² / (|e_j| + α_j) (eq. 9) and v̂ = −V* Dγᵀ (eq. 10) with diagonal V*.

    Per axis: ∂γ/∂e = e(|e| + 2α)/(|e| + α)² (bounded by 1), ∂²γ/∂e² = 2α²/(|e| + α)³ > 0.

    Parameters
    ----------
    goal : tuple of 3 float
        The goal x* = (x, y, θ).
    alpha : tuple of 3 float
        α_j of eq. (9) (m, m, rad).
    vstar : tuple of 3 float
        The diagonal of V* of eq. (10).
    """

    goal: tuple[float, float, float]
    alpha: tuple[float, float, float]
    vstar: tuple[float, float, float]

    name = "paper"
    separable = True  # v̂_j depends on e_j alone: Dv̂ is diagonal

    # --- distance function (eq. 9) -------------------------------------------------------------------------
    def gamma(self, x) -> float:
        """γ(x) of eq. (9).

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).

        Returns
        -------
        float
            γ(x) = Σ_j e_j²/(|e_j| + α_j).
        """
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        a = np.asarray(self.alpha)
        return float(np.sum(e * e / (np.abs(e) + a)))

    def gamma_gradient(self, x) -> np.ndarray:
        """Dγ(x)ᵀ, per axis e_j(|e_j| + 2α_j)/(|e_j| + α_j)².

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            One state (x, y, θ) or n of them.

        Returns
        -------
        ndarray, shape of x
            ∂γ/∂x_j per axis.
        """
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        a = np.asarray(self.alpha)
        return e * (np.abs(e) + 2 * a) / (np.abs(e) + a) ** 2

    def gamma_hessian(self, x) -> np.ndarray:
        """D²γ(x), diagonal with entries 2α_j²/(|e_j| + α_j)³.

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).

        Returns
        -------
        ndarray, shape (3, 3)
            The Hessian of γ at x.
        """
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        a = np.asarray(self.alpha)
        return np.diag(2 * a * a / (np.abs(e) + a) ** 3)

    # --- hot path: plain floats ------------------------------------------------------------------------------
    def axis_velocity(self, j: int, e: float) -> float:
        """v̂_j of eq. (10) at error e on axis j (plain floats, the controller's hot path).

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).
        e : float
            The error e_j = x_j − x*_j.

        Returns
        -------
        float
            v̂_j = −V*_j e(|e| + 2α_j)/(|e| + α_j)².
        """
        a = self.alpha[j]
        m = abs(e) + a
        return -self.vstar[j] * e * (m + a) / (m * m)

    def axis_slope(self, j: int, e: float) -> float:
        """∂v̂_j/∂x_j at error e on axis j (plain floats, the controller's hot path).

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).
        e : float
            The error e_j = x_j − x*_j.

        Returns
        -------
        float
            ∂v̂_j/∂x_j = −2 V*_j α_j²/(|e| + α_j)³.
        """
        a = self.alpha[j]
        m = abs(e) + a
        return -self.vstar[j] * 2.0 * a * a / (m * m * m)

    def axis_pair(self, j: int, e: float) -> tuple[float, float]:
        """(`axis_velocity`, `axis_slope`) at once, with the same arithmetic as each.

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).
        e : float
            The error e_j = x_j − x*_j.

        Returns
        -------
        tuple of (float, float)
            (v̂_j, ∂v̂_j/∂x_j).
        """
        a = self.alpha[j]
        m = abs(e) + a
        vs = self.vstar[j]
        return -vs * e * (m + a) / (m * m), -vs * 2.0 * a * a / (m * m * m)

    # --- numpy versions ------------------------------------------------------------------------------------
    def velocity(self, x) -> np.ndarray:
        """v̂(x) of eq. (10); x may be (3,) or (n, 3).

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            One state (x, y, θ) or n of them.

        Returns
        -------
        ndarray, shape of x
            v̂(x) = −V* Dγ(x)ᵀ.
        """
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        a = np.asarray(self.alpha)
        m = np.abs(e) + a
        return -np.asarray(self.vstar) * e * (m + a) / (m * m)

    def slope(self, x) -> np.ndarray:
        """Diagonal of Dv̂(x); x may be (3,) or (n, 3).

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            One state (x, y, θ) or n of them.

        Returns
        -------
        ndarray, shape of x
            ∂v̂_j/∂x_j per axis.
        """
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        a = np.asarray(self.alpha)
        m = np.abs(e) + a
        return -np.asarray(self.vstar) * 2.0 * a * a / (m * m * m)

    def jacobian(self, x) -> np.ndarray:
        """Dv̂(x) = −V* D²γ(x).

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).

        Returns
        -------
        ndarray, shape (3, 3)
            The (diagonal) Jacobian of v̂ at x.
        """
        return np.diag(self.slope(x))

    def max_abs_slope(self) -> np.ndarray:
        """sup_x |∂v̂_j/∂x_j| per axis (at e_j = 0): 2 V*_j / α_j. Also the Lipschitz constant of v̂_j.

        Returns
        -------
        ndarray, shape (3,)
            2 V*_j / α_j per axis.
        """
        return 2.0 * np.asarray(self.vstar) / np.asarray(self.alpha)

    def feedforward_critical_errors(self, j: int) -> tuple[float, ...]:
        """Errors e_j where v̂_j ∂v̂_j/∂x_j has its extrema (it is odd, monotone between them).

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).

        Returns
        -------
        tuple of float
            (−e_peak, 0, e_peak) with e_peak = `PAPER_FF_PEAK` · α_j.
        """
        peak = PAPER_FF_PEAK * self.alpha[j]
        return (-peak, 0.0, peak)

    def scaled(self, factor: float) -> PaperField:
        """The same field with V* multiplied by `factor`.

        Parameters
        ----------
        factor : float
            The scale of V*.

        Returns
        -------
        PaperField
            The scaled field (same goal and α).
        """
        return PaperField(self.goal, self.alpha, tuple(v * factor for v in self.vstar))


#: Field families selectable with a scenario's `[controller] field`.
FIELD_KINDS = ("paper", "fast")


def make_field(kind: str, goal, alpha, vstar, params=None):
    """The field family named in a scenario's `[controller] field`, with (certified) V* `vstar`.

    "paper": eq. (9) with `alpha`. "fast": `minifab.control.fast_field.FastField` with cruise speeds `vstar`, its
    braking curve and gain designed from `params` (envelope, k; Table 1 defaults if None); `alpha` is unused.

    Parameters
    ----------
    kind : str
        The family, one of `FIELD_KINDS`.
    goal : sequence of 3 float
        The goal x* = (x, y, θ).
    alpha : sequence of 3 float
        α_j of eq. (9) ("paper" only).
    vstar : sequence of 3 float
        V* of eq. (10) ("paper"), or the cruise speeds ("fast").
    params : ControllerParams or None, optional
        Parameters the fast field's braking curve and gain are designed from (None: `DEFAULT_PARAMS`).

    Returns
    -------
    PaperField or FastField
        The field.

    Raises
    ------
    ControlError
        If `kind` is not a known family.
    """
    if kind == "paper":
        return PaperField(tuple(map(float, goal)), tuple(map(float, alpha)), tuple(map(float, vstar)))
    if kind == "fast":
        from minifab.control.fast_field import FastField

        base = _design(goal, params)
        return FastField(base.goal, tuple(map(float, vstar)), base.accel, base.gain)
    from minifab.control.errors import ControlError

    raise ControlError(f"unknown velocity field family {kind!r} (known: {', '.join(map(repr, FIELD_KINDS))})")


def design_field(params, goal, domain=None):
    """The unscaled field `certify` starts from: eq. (9) with the scenario's V*, or the fast field designed for the
    area (its cruise speeds from the area's extent, capped by V*).

    Parameters
    ----------
    params : ControllerParams
        The scenario's parameters (field family, α, V*, envelope, k).
    goal : sequence of 3 float
        The goal x* = (x, y, θ).
    domain : ConvexDomain or None, optional
        The area, whose extent from the goal sets the fast field's cruise speeds (None: the caps V*).

    Returns
    -------
    PaperField or FastField
        The unscaled field.
    """
    if params.field == "paper":
        return make_field("paper", goal, params.alpha, params.vstar)
    if params.field == "fast":
        return _design(goal, params, domain)
    return make_field(params.field, goal, params.alpha, params.vstar)


def _design(goal, params, domain=None):
    from minifab.control.fast_field import FastField
    from minifab.control.params import DEFAULT_PARAMS

    return FastField.design(goal, params if params is not None else DEFAULT_PARAMS, domain)
