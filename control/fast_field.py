"""A time-efficient separable velocity field: per-axis braking curves, smoothed at the goal and at cruise speed.

Per axis (error e = x_j − x*_j, m = |e|) the speed profile is built from three pieces (docs/control-stop.md):

- a braking curve b(m) = √(2a(m − e₀/2)) for m ≥ e₀: on 𝒱 the feed-forward v̂ ∂v̂/∂x is exactly the braking
  deceleration a (the courier brakes at a constant rate, the time-optimal profile),
- a linear zone b(m) = K m for m ≤ e₀ = a/K² (C¹ join: b(e₀) = a/K, b'(e₀) = K), so the slope stays bounded by K
  and the goal is approached exponentially with rate K (K < k/2 keeps 𝒩_v invariant, see `certify`),
- a smooth saturation f = b·(1 + (b/v_c)⁴)^(−1/4) < v_c at the cruise speed v_c (the field's V*).

v̂_j = −sign(e)·f(m) is odd, strictly decreasing in e (∂v̂_j/∂x_j = −b'(m)·g⁵ < 0 with g = (1 + (b/v_c)⁴)^(−1/4)),
bounded by v_c, so it is the gradient field of a positive definite γ with bounded gradient and positive definite
Hessian (γ_j(e) = ∫₀^|e| f/V*_j), which is all §3 asks of γ (eq. 9, "other choices are possible").
|v̂_j ∂v̂_j/∂x_j| = b b' g⁶ ≤ a, with its maximum at m = e₀ (or inside the linear zone, see
`feedforward_critical_errors`).

Design from the envelope and velocity limit (`FastField.design`): cruise speeds proportional to the area's extent
from the goal (equal crossing times, capped by the scenario's V*), braking decelerations proportional to the cruise
speeds (equal braking times) and scaled so that all three axes braking at once use `BRAKE_SHARE` of Υ, and
K = `GAIN_FRACTION`·k. `certify` then scales the cruise speeds until sup_𝒫 ‖v̂‖_V meets its margin.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BRAKE_SHARE", "GAIN_FRACTION", "SHARPNESS", "FastField"]

#: Υ of the braking decelerations of all axes at once (footnote 1's U₁ for this field); the rest is for feedback.
BRAKE_SHARE = 0.8
#: K_j = GAIN_FRACTION · k: the slope at the goal (certify requires k > 2 K; 0.45 let a sampled run re-exit 𝒩_v).
GAIN_FRACTION = 0.4
#: Exponent of the cruise saturation f = b (1 + (b/v_c)^4)^(-1/4) (fixed: two square roots on the hot path).
SHARPNESS = 4


@dataclass(frozen=True)
class FastField:
    """Separable braking-curve field (see the module doc).

    Parameters
    ----------
    goal : tuple of 3 float
        The goal x* = (x, y, θ).
    vstar : tuple of 3 float
        The cruise speeds v_c per axis (the field's V*), > 0.
    accel : tuple of 3 float
        The braking decelerations a per axis, > 0.
    gain : tuple of 3 float
        The slope K per axis at the goal, > 0.

    Raises
    ------
    ControlError
        If vstar, accel or gain are not 3 positive finite numbers.
    """

    goal: tuple[float, float, float]
    vstar: tuple[float, float, float]
    accel: tuple[float, float, float]
    gain: tuple[float, float, float]

    name = "fast"
    separable = True  # v̂_j depends on e_j alone: Dv̂ is diagonal

    def __post_init__(self) -> None:
        for label, triple in (("vstar", self.vstar), ("accel", self.accel), ("gain", self.gain)):
            if len(triple) != 3 or not all(math.isfinite(c) and c > 0 for c in triple):
                from minifab.control.errors import ControlError

                raise ControlError(f"fast field {label} must be 3 positive finite numbers, got {triple!r}")
        object.__setattr__(self, "goal", tuple(float(c) for c in self.goal))
        object.__setattr__(self, "vstar", tuple(float(c) for c in self.vstar))
        object.__setattr__(self, "accel", tuple(float(c) for c in self.accel))
        object.__setattr__(self, "gain", tuple(float(c) for c in self.gain))
        object.__setattr__(self, "_e0", tuple(a / (k * k) for a, k in zip(self.accel, self.gain, strict=True)))
        object.__setattr__(self, "_inv_vc", tuple(1.0 / c for c in self.vstar))

    # --- design ---------------------------------------------------------------------------------------------
    @classmethod
    def design(cls, goal, params, domain=None) -> FastField:
        """The field for `params` (envelope, V, k, V* as caps) and, if given, the area's extent from the goal.

        Parameters
        ----------
        goal : sequence of 3 float
            The goal x* = (x, y, θ).
        params : ControllerParams
            Envelope, velocity norm V, gain k and the cruise speed caps V*.
        domain : ConvexDomain or None, optional
            The area; if given, the cruise speeds are proportional to its extent from the goal.

        Returns
        -------
        FastField
            The unscaled field (`certify` scales its cruise speeds).
        """
        goal = tuple(float(c) for c in goal)
        V = np.asarray(params.velocity_norm, dtype=float)
        cap = np.minimum(np.asarray(params.vstar, dtype=float), 1.0 / np.sqrt(V))
        if domain is not None:
            poly = np.asarray(domain.polygon)
            lo = np.array([poly[:, 0].min(), poly[:, 1].min(), domain.theta[0]])
            hi = np.array([poly[:, 0].max(), poly[:, 1].max(), domain.theta[1]])
            extent = np.maximum(np.abs(hi - goal), np.abs(goal - lo))
            # equal crossing times: cruise ∝ extent, the largest such vector with ‖·‖_V ≤ 1, each capped.
            scale = 1.0 / math.sqrt(float(np.sum(V * extent * extent)))
            cruise = np.minimum(cap, scale * extent)
        else:
            cruise = cap
        A = np.asarray(params.envelope.axis_limits())
        worst = max(params.envelope.upsilon(np.array(s) * cruise) for s in itertools.product((1, -1), repeat=3))
        accel = np.minimum(BRAKE_SHARE * cruise / worst, BRAKE_SHARE * A)
        gain = (GAIN_FRACTION * params.k,) * 3
        return cls(goal, tuple(cruise), tuple(accel), gain)

    @property
    def alpha(self) -> tuple[float, float, float]:
        """e₀ per axis: the half-width of the linear zone at the goal (the analogue of eq. (9)'s α)."""
        return self._e0

    def scaled(self, factor: float) -> FastField:
        """The same field with the cruise speeds multiplied by `factor` (braking curve and gain unchanged).

        Parameters
        ----------
        factor : float
            The scale of the cruise speeds.

        Returns
        -------
        FastField
            The scaled field.
        """
        return FastField(self.goal, tuple(v * factor for v in self.vstar), self.accel, self.gain)

    # --- hot path: plain floats ------------------------------------------------------------------------------
    def axis_velocity(self, j: int, e: float) -> float:
        """v̂_j at error e on axis j (plain floats, the controller's hot path).

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).
        e : float
            The error e_j = x_j − x*_j.

        Returns
        -------
        float
            v̂_j = −sign(e)·f(|e|).
        """
        m = e if e >= 0.0 else -e
        e0 = self._e0[j]
        b = self.gain[j] * m if m <= e0 else math.sqrt(2.0 * self.accel[j] * (m - 0.5 * e0))
        z = b * self._inv_vc[j]
        z2 = z * z
        f = b / math.sqrt(math.sqrt(1.0 + z2 * z2))
        return -f if e >= 0.0 else f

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
        m = e if e >= 0.0 else -e
        e0 = self._e0[j]
        if m <= e0:
            b = self.gain[j] * m
            db = self.gain[j]
        else:
            b = math.sqrt(2.0 * self.accel[j] * (m - 0.5 * e0))
            db = self.accel[j] / b
        z = b * self._inv_vc[j]
        z2 = z * z
        s = 1.0 + z2 * z2
        root = math.sqrt(math.sqrt(s))
        f = b / root
        return (-f if e >= 0.0 else f), -db / (s * root)

    def axis_slope(self, j: int, e: float) -> float:
        """∂v̂_j/∂x_j = −db/(s · s^(1/4)) with s = 1 + z⁴ (g⁵ = s^(−5/4)).

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).
        e : float
            The error e_j = x_j − x*_j.

        Returns
        -------
        float
            ∂v̂_j/∂x_j.
        """
        return self.axis_pair(j, e)[1]

    # --- numpy versions ------------------------------------------------------------------------------------
    def _profile(self, x):
        e = np.asarray(x, dtype=float) - np.asarray(self.goal)
        m = np.abs(e)
        a, K, e0 = np.asarray(self.accel), np.asarray(self.gain), np.asarray(self._e0)
        lin = m <= e0
        b = np.where(lin, K * m, np.sqrt(2.0 * a * np.maximum(m - 0.5 * e0, 0.5 * e0)))
        db = np.where(lin, K, a / np.where(b > 0, b, 1.0))
        s = 1.0 + (b / np.asarray(self.vstar)) ** 4
        return e, b, db, s

    def velocity(self, x) -> np.ndarray:
        """v̂(x); x may be (3,) or (n, 3).

        Parameters
        ----------
        x : array_like, shape (3,) or (n, 3)
            One state (x, y, θ) or n of them.

        Returns
        -------
        ndarray, shape of x
            v̂(x).
        """
        e, b, _, s = self._profile(x)
        return -np.sign(e) * b * s**-0.25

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
        _, _, db, s = self._profile(x)
        return -db * s**-1.25

    def jacobian(self, x) -> np.ndarray:
        """Dv̂(x), diagonal (the field is separable).

        Parameters
        ----------
        x : array_like, shape (3,)
            The state (x, y, θ).

        Returns
        -------
        ndarray, shape (3, 3)
            The Jacobian of v̂ at x.
        """
        return np.diag(self.slope(x))

    def max_abs_slope(self) -> np.ndarray:
        """sup |∂v̂_j/∂x_j| = K_j (at the goal: b' ≤ K and g ≤ 1 everywhere).

        Returns
        -------
        ndarray, shape (3,)
            K_j per axis.
        """
        return np.asarray(self.gain, dtype=float)

    def feedforward_critical_errors(self, j: int) -> tuple[float, ...]:
        """Errors where v̂_j ∂v̂_j/∂x_j peaks: |v̂ v̂'| = K²m·g⁶ on the linear zone (rising while (b/v_c)⁴ < 1/5),
        a·g⁶ beyond it (falling), so the peak is at e₀ or, if the saturation already bites there, at
        b = v_c·5^(−1/4) inside the linear zone.

        Parameters
        ----------
        j : int
            The axis: 0 (x), 1 (y) or 2 (θ).

        Returns
        -------
        tuple of float
            (−e_peak, 0, e_peak).
        """
        e0 = self._e0[j]
        z0 = self.gain[j] * e0 / self.vstar[j]
        peak = e0 if z0**SHARPNESS <= 1.0 / (SHARPNESS + 1) else self.vstar[j] * (SHARPNESS + 1) ** -0.25 / self.gain[j]
        return (-peak, 0.0, peak)
