"""The hybrid controller of §3: join Φ_J (22)–(31) then velocity Φ_V (11), sequenced monotonically.

Modes: ``s`` (stop Φ_S, `minifab.control.stop`), ``j`` (join), ``vw`` (Φ_V with the state in 𝒩_w but not 𝒩_v),
``v`` (Φ_V in 𝒩_v). Activation takes Φ_V if the state is in its domain, else Φ_J if `join_accepts` (the join domain
with the stop all but over or no face pressing: Σδ < 1 alone is not invariant under Φ_J beside an acute corner),
else Φ_S if a stop plan exists (docs/control-stop.md), else the start is unsavable (`StartError`); `classify` and
`in_domain` (the chaining hand-over test) say the same. A controller, once active, is never left for a lower one
(no backwards transitions): s → j → v. Φ_S's plan is fixed at activation, and every stop step hands over to Φ_V as
soon as the state enters its domain, and to Φ_J once `join_accepts`.

Interpretations (docs/control.md): ζ = v̂ᵀẋ/v̂ᵀv̂ and w = ẋ − ζv̂ with ζ := 0, w := ẋ where v̂ᵀv̂ ≤ `ZERO_FIELD`
(at the goal); the feed-forward of (11) uses ζ clipped to [0, 1] (on 𝒩_w and 𝒱 this is ζ itself); Φ_V's domain
adds the clearance condition min_i β_i(x) ≥ ‖w‖/λ_w certified in `minifab.control.certify`; σ is the largest value
in (0, 1] with Υ(u) ≤ 1, solved exactly from the 12 linear faces. A final saturation u ← u/Υ(u) guards (2) and is
counted, never expected.

The hot path uses plain floats on 3-tuples: a control step costs a few microseconds in CPython. A separable field
gives per-axis (v̂_j, ∂v̂_j/∂x_j) (`axis_pair`); a non-separable one (`separable = False`, the direct field of
`minifab.control.direct_field`) gives v̂ and the full product Dv̂ ẋ (`flow`) for the feed-forward of (11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from minifab.control.certify import Certificate
from minifab.control.envelope import symmetric_half
from minifab.control.errors import StartError
from minifab.control.stop import StopController, StopPlan

__all__ = [
    "AVOID_MARGIN", "HANDOVER_DELTA", "HANDOVER_SPEED", "MODE_RANK", "ZERO_FIELD", "ControlOutput", "HybridController",
]

#: v̂ᵀv̂ at or below which the field counts as zero (the goal) in ζ and w.
ZERO_FIELD = 1e-24

MODE_RANK = {"s": 0, "j": 1, "vw": 2, "v": 2}
#: ‖ẋ‖_V at or below which Φ_S hands over to Φ_J (Φ_V takes over as soon as the state enters its domain).
HANDOVER_SPEED = 1e-3
#: Σδ at or below which Φ_S hands over to Φ_J at any speed.
HANDOVER_DELTA = 0.01
#: κ of the avoidance law: δ_i = (1 + κ)·max(−l_iᵀẋ, 0)²/(2 a_i β_i). The paper's δ (κ = 0) decelerates exactly enough
#: to stop *on* face i (d/dt(ẋ²/β) = 0), so sampling creeps across it; with κ > 0, ẋ²/β strictly decreases and the
#: stop ends ≥ κ/(1 + κ)·β₀ short of the face. The join domain Σδ_i < 1 shrinks by the factor 1/(1 + κ).
AVOID_MARGIN = 0.05


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control step: acceleration command, mode code, and the scalings used.

    Parameters
    ----------
    u : tuple of 3 float
        The acceleration command.
    mode : str
        The mode code: "s", "j", "vw" or "v".
    upsilon : float
        Υ(u) of eq. (4).
    sigma : float, optional
        σ of (11), Φ_V only.
    sigma_a : float, optional
        σ_a = Σδ_i of (25).
    sigma_b : float, optional
        σ_b of (27).
    sigma_s : float, optional
        σ_s of (31).
    zeta : float, optional
        ζ of (13).
    saturated : bool, optional
        Whether the final saturation guard u ← u/Υ(u) fired.
    """

    u: tuple[float, float, float]
    mode: str
    upsilon: float
    sigma: float = 1.0  # σ of (11), Φ_V only
    sigma_a: float = 0.0  # (25): Σδ_i
    sigma_b: float = 0.0  # (27)
    sigma_s: float = 0.0  # (31)
    zeta: float = 0.0
    saturated: bool = False


class HybridController:
    """Φ_J → Φ_V for one certified area and goal. Not thread-safe; one instance per courier and area.

    Parameters
    ----------
    certificate : Certificate
        The certified area, goal and parameters.
    control_period : float or None, optional
        The control period dt (s), when known: it caps Φ_J's braking and steering gains at 1/dt (dead-beat), so one
        zero-order-hold period never reverses ẋ or overshoots w = 0, which would chatter at 1 kHz. The caps only
        shrink terms, so (2), (23) and (24) still hold. None: no cap.
    """

    def __init__(self, certificate: Certificate, control_period: float | None = None) -> None:
        self.certificate = certificate
        self.control_period = control_period
        self.deadbeat_gain = math.inf if not control_period else 1.0 / control_period
        c = certificate
        p = c.params
        field = c.field
        self.field = field
        self.goal = c.goal
        self.k = p.k
        self.eps_v = c.eps_v
        self.eps_w = c.eps_w
        self.eps_s = p.eps_s
        self.clearance_rate = c.clearance_rate
        self.V = p.velocity_norm
        self.faces = [tuple(map(float, q)) for q in p.envelope.q]
        # A centrally symmetric envelope (Table 1's is): Υ(u) = max over one face of each pair ±q of |q·u|, exact
        # in floating point (negating q negates every product and the sum).
        self._half_faces = symmetric_half(self.faces)
        # A separable field gives per-axis (v̂_j, ∂v̂_j/∂x_j); a non-separable one (the direct field) v̂ and Dv̂ ẋ.
        self.separable = getattr(field, "separable", True)
        if self.separable:
            self._pair = getattr(field, "axis_pair", None) or (
                lambda j, e, v=field.axis_velocity, s=field.axis_slope: (v(j, e), s(j, e)))
        self.normals = [tuple(map(float, n)) for n in c.domain.normals]
        self.offsets = [float(o) for o in c.domain.offsets]
        upsilon = self.upsilon
        # u_{l,i} = l_i/Υ(l_i): the largest acceleration along face i's normal; a_i = 1/Υ(l_i) its size (25).
        self.normal_accel = [1.0 / upsilon(n) for n in self.normals]
        self.stopper = StopController.from_certificate(certificate)
        self.stop_plan: StopPlan | None = None
        self.mode: str | None = None
        self.saturations = 0

    # --- envelope and norms ---------------------------------------------------------------------------------
    def upsilon(self, u) -> float:
        """Υ(u) of eq. (4).

        Parameters
        ----------
        u : sequence of 3 float
            An acceleration.

        Returns
        -------
        float
            Υ(u).
        """
        u0, u1, u2 = u
        half = self._half_faces
        if half is not None:
            return max([abs(a * u0 + b * u1 + c * u2) for a, b, c in half])
        return max([a * u0 + b * u1 + c * u2 for a, b, c in self.faces])

    def velocity_norm(self, v) -> float:
        """‖ẋ‖_V of eq. (3).

        Parameters
        ----------
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        float
            √(ẋᵀVẋ) with V diagonal.
        """
        V = self.V
        return math.sqrt(V[0] * v[0] * v[0] + V[1] * v[1] * v[1] + V[2] * v[2] * v[2])

    def betas(self, x) -> list[float]:
        """β_i(x) of eq. (7) for every face of the certified area.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).

        Returns
        -------
        list of float
            β_i(x) = l_iᵀx − c_i, all ≥ 0 inside 𝒫.
        """
        x0, x1, x2 = x
        return [a * x0 + b * x1 + c * x2 - o for (a, b, c), o in zip(self.normals, self.offsets, strict=True)]

    # --- field decomposition --------------------------------------------------------------------------------
    def _field(self, x):
        """(v̂(x), diagonal of Dv̂(x)); the diagonal is None for a non-separable field."""
        if not self.separable:
            return self.field.point_velocity(x), None
        g = self.goal
        pair = self._pair
        v0, s0 = pair(0, x[0] - g[0])
        v1, s1 = pair(1, x[1] - g[1])
        v2, s2 = pair(2, x[2] - g[2])
        return (v0, v1, v2), (s0, s1, s2)

    @staticmethod
    def _decompose(vh, v):
        """ζ and w of (13): ẋ = ζ v̂ + w; at v̂ = 0, ζ := 0 and w := ẋ."""
        nn = vh[0] * vh[0] + vh[1] * vh[1] + vh[2] * vh[2]
        if nn <= ZERO_FIELD:
            return 0.0, (v[0], v[1], v[2]), nn
        zeta = (vh[0] * v[0] + vh[1] * v[1] + vh[2] * v[2]) / nn
        return zeta, (v[0] - zeta * vh[0], v[1] - zeta * vh[1], v[2] - zeta * vh[2]), nn

    # --- domains --------------------------------------------------------------------------------------------
    def delta_sum(self, x, v, betas=None) -> float:
        """Σ_i δ_i of (25): stopping distance over distance, summed over the faces approached.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.
        betas : list of float or None, optional
            β_i(x) if already computed (see `betas`).

        Returns
        -------
        float
            Σ_i δ_i (with the margin `AVOID_MARGIN`), inf if a face is approached at β_i ≤ 0.
        """
        betas = betas if betas is not None else self.betas(x)
        total = 0.0
        for (a, b, c), beta, acc in zip(self.normals, betas, self.normal_accel, strict=True):
            s = -(a * v[0] + b * v[1] + c * v[2])
            if s > 0.0:
                if beta <= 0.0:
                    return math.inf
                total += (1.0 + AVOID_MARGIN) * s * s / (2.0 * acc) / beta
        return total

    def in_velocity_neighbourhood(self, x, v) -> bool:
        """(x, ẋ) ∈ 𝒩_v (12).

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        bool
            Whether ½‖ẋ − v̂(x)‖² < ε_v.
        """
        vh, _ = self._field(x)
        d0, d1, d2 = v[0] - vh[0], v[1] - vh[1], v[2] - vh[2]
        return 0.5 * (d0 * d0 + d1 * d1 + d2 * d2) < self.eps_v

    def velocity_domain_code(self, x, v, betas=None) -> str | None:
        """'v' in 𝒩_v, 'vw' in 𝒩_w only, None outside Φ_V's domain (incl. (3), (5) and the clearance rule).

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.
        betas : list of float or None, optional
            β_i(x) if already computed (see `betas`).

        Returns
        -------
        str or None
            "v", "vw" or None.
        """
        betas = betas if betas is not None else self.betas(x)
        margin = min(betas)
        if margin < 0.0 or self.velocity_norm(v) > 1.0:
            return None
        vh, _ = self._field(x)
        zeta, w, _ = self._decompose(vh, v)
        wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if margin < wn / self.clearance_rate:
            return None
        d0, d1, d2 = v[0] - vh[0], v[1] - vh[1], v[2] - vh[2]
        if 0.5 * (d0 * d0 + d1 * d1 + d2 * d2) < self.eps_v:
            return "v"
        if 0.0 <= zeta <= 1.0 and wn < self.eps_w:
            return "vw"
        return None

    def in_join_domain(self, x, v, betas=None) -> bool:
        """Φ_J's domain: (3), (5) and Σδ_i < 1.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.
        betas : list of float or None, optional
            β_i(x) if already computed (see `betas`).

        Returns
        -------
        bool
            Whether (x, ẋ) lies in Φ_J's domain.
        """
        betas = betas if betas is not None else self.betas(x)
        if min(betas) < 0.0 or self.velocity_norm(v) > 1.0:
            return False
        return self.delta_sum(x, v, betas) < 1.0

    def join_accepts(self, x, v, betas) -> bool:
        """Whether Φ_J may take over (from Φ_S, or at activation): the join domain, once the stop is all but over
        (‖ẋ‖_V ≤ `HANDOVER_SPEED`) or no face is pressing (Σδ ≤ `HANDOVER_DELTA`).

        Φ_J's avoidance (25) brakes toward each face exactly enough to stop *on* it, so from a state whose stop is
        tight, or beside an acute corner (where Σδ < 1 is not invariant under Φ_J), it can run into the face under
        sampling; Φ_S's plan is proven to stop inside (docs/control-stop.md). Φ_V still takes over at once.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.
        betas : list of float
            β_i(x) (see `betas`).

        Returns
        -------
        bool
            Whether Φ_S hands over to Φ_J at (x, ẋ).
        """
        if not self.in_join_domain(x, v, betas):
            return False
        return self.velocity_norm(v) <= HANDOVER_SPEED or self.delta_sum(x, v, betas) <= HANDOVER_DELTA

    def in_stop_domain(self, x, v) -> bool:
        """Φ_S's domain 𝒟_S: (3), (5) and a straight or per-axis stop plan inside 𝒫 (an inner approximation of 𝒮).

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        bool
            Whether a stop plan exists from (x, ẋ).
        """
        return self.stopper.plan(x, v) is not None

    def classify(self, x, v) -> str | None:
        """The controller `step` activates at the state: 'v', 'vw', 'j' (only where `join_accepts`), 's' or None.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        str or None
            "v", "vw", "j", "s" or None.
        """
        betas = self.betas(x)
        code = self.velocity_domain_code(x, v, betas)
        if code is not None:
            return code
        if self.join_accepts(x, v, betas):
            return "j"
        return "s" if self.in_stop_domain(x, v) else None

    def in_domain(self, x, v) -> bool:
        """Whether this controller may take over at state (x, ẋ) (used for chaining).

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        bool
            Whether `classify` is not None.
        """
        return self.classify(x, v) is not None

    def reset(self) -> None:
        """Forget the mode and the stop plan: the next `step` activates afresh."""
        self.mode = None
        self.stop_plan = None

    # --- control --------------------------------------------------------------------------------------------
    def step(self, x, v) -> ControlOutput:
        """One control step at state (x, ẋ): the sequenced hybrid law.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        ControlOutput
            The command, the mode and the scalings used.

        Raises
        ------
        StartError
            If the first step's state lies outside every controller's domain (unsavable).
        """
        mode = self.mode
        if mode is None or mode == "j" or mode == "s":
            betas = self.betas(x)
            code = self.velocity_domain_code(x, v, betas)
            if code is None:
                # at activation as from Φ_S: Φ_J only where `join_accepts` (Σδ < 1 alone is not invariant beside
                # an acute corner), else Φ_S's proven stop
                stopping = mode != "j" and not self.join_accepts(x, v, betas)
                if stopping:
                    if mode is None:
                        self.stop_plan = self.stopper.plan(x, v)
                        if self.stop_plan is None:
                            raise StartError(
                                f"start x={tuple(x)}, v={tuple(v)} is unsavable: outside every controller's domain "
                                f"(Σδ={self.delta_sum(x, v, betas):.3g}, ‖ẋ‖_V={self.velocity_norm(v):.3g}, "
                                f"min β={min(betas):.3g}, and no straight or per-axis stop stays inside 𝒫)"
                            )
                    self.mode = "s"
                    return self._finish(self.stopper.command(self.stop_plan, v), "s")
                self.mode = "j"
                return self._join(x, v, betas)
            mode = code
        out = self._velocity(x, v)
        self.mode = out.mode
        return out

    def _finish(self, u, mode, **scalings) -> ControlOutput:
        ups = self.upsilon(u)
        saturated = False
        if ups > 1.0 + 1e-12:
            u = (u[0] / ups, u[1] / ups, u[2] / ups)
            ups, saturated = 1.0, True
            self.saturations += 1
        return ControlOutput(u, mode, ups, saturated=saturated, **scalings)

    def _velocity(self, x, v) -> ControlOutput:
        """Φ_V, eq. (11): u = −kσ(ẋ − v̂) + ζ Dv̂ ẋ, σ = the largest value in (0, 1] with Υ(u) ≤ 1."""
        if self.separable:
            vh, dv = self._field(x)
        else:
            vh, jv = self.field.flow(x, v)
        zeta, _, _ = self._decompose(vh, v)
        d = (v[0] - vh[0], v[1] - vh[1], v[2] - vh[2])
        in_nv = 0.5 * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) < self.eps_v
        zc = 0.0 if zeta < 0.0 else (1.0 if zeta > 1.0 else zeta)
        if self.separable:
            f = (zc * dv[0] * v[0], zc * dv[1] * v[1], zc * dv[2] * v[2])
        else:
            f = (zc * jv[0], zc * jv[1], zc * jv[2])
        k = self.k
        sigma = 1.0
        half = self._half_faces
        if half is not None:  # faces ±q: the one with (±q)·d < 0 limits σ (the same numbers as the full loop)
            for a, b, c in half:
                qd = a * d[0] + b * d[1] + c * d[2]
                if qd < 0.0:
                    limit = (1.0 - (a * f[0] + b * f[1] + c * f[2])) / (-k * qd)
                elif qd > 0.0:
                    limit = (1.0 + (a * f[0] + b * f[1] + c * f[2])) / (k * qd)
                else:
                    continue
                if limit < sigma:
                    sigma = limit
        else:
            for a, b, c in self.faces:
                qd = a * d[0] + b * d[1] + c * d[2]
                if qd < 0.0:  # this face's value grows with σ: q·f − σ k q·d ≤ 1
                    limit = (1.0 - (a * f[0] + b * f[1] + c * f[2])) / (-k * qd)
                    if limit < sigma:
                        sigma = limit
        if sigma < 0.0:
            sigma = 0.0
        ks = k * sigma
        u = (f[0] - ks * d[0], f[1] - ks * d[1], f[2] - ks * d[2])
        return self._finish(u, "v" if in_nv else "vw", sigma=sigma, zeta=zeta)

    @property
    def rolls_out(self) -> bool:
        """Whether `rollout_velocity` can run this controller's Φ_V: a separable field and faces in ±q pairs."""
        return self.separable and self._half_faces is not None

    def rollout_velocity(self, x, v, dt: float, done, limit: int):
        """Φ_V steps (eq. 11) under the zero-order hold of eq. (1), ẋ⁺ = ẋ + dt·u, x⁺ = x + dt·ẋ + dt²/2·u, from
        (x, ẋ) until ``done(x, ẋ)`` or ``limit`` steps: the same numbers as `step` and that update in a loop, for
        a controller already in Φ_V (mode ``"v"`` or ``"vw"``), which the sequencing never leaves. A fused loop (no
        per-step objects): the fleet simulation spends most of its time here.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ) at the first step.
        v : sequence of 3 float
            The velocity ẋ at the first step.
        dt : float
            The control period (s): u is held over it.
        done : callable
            ``done(x, ẋ)`` ends the rollout before the step from that state (e.g. `chain.settled`).
        limit : int
            The most steps taken.

        Returns
        -------
        tuple of (list, list, list)
            ``(xs, vs, modes)``: the states after each step (3-tuples) and the mode of each step taken.

        Raises
        ------
        ValueError
            If the controller is not in Φ_V, or its field is not separable, or its faces are not ±q pairs."""
        if self.mode not in ("v", "vw") or not self.rolls_out:
            raise ValueError("rollout_velocity needs a controller in Φ_V with a separable field and ±q faces")
        half = self._half_faces
        pair = self._pair
        g0, g1, g2 = self.goal
        k, eps_v = self.k, self.eps_v
        hdt = 0.5 * dt * dt
        x0, x1, x2 = (float(c) for c in x)
        v0, v1, v2 = (float(c) for c in v)
        xs: list[tuple[float, float, float]] = []
        vs: list[tuple[float, float, float]] = []
        modes: list[str] = []
        mode = self.mode
        saturations = 0
        while len(modes) < limit and not done((x0, x1, x2), (v0, v1, v2)):
            h0, s0 = pair(0, x0 - g0)
            h1, s1 = pair(1, x1 - g1)
            h2, s2 = pair(2, x2 - g2)
            nn = h0 * h0 + h1 * h1 + h2 * h2
            zeta = 0.0 if nn <= ZERO_FIELD else (h0 * v0 + h1 * v1 + h2 * v2) / nn
            d0, d1, d2 = v0 - h0, v1 - h1, v2 - h2
            in_nv = 0.5 * (d0 * d0 + d1 * d1 + d2 * d2) < eps_v
            zc = 0.0 if zeta < 0.0 else (1.0 if zeta > 1.0 else zeta)
            f0, f1, f2 = zc * s0 * v0, zc * s1 * v1, zc * s2 * v2
            sigma = 1.0
            for a, b, c in half:
                qd = a * d0 + b * d1 + c * d2
                if qd < 0.0:
                    limit_s = (1.0 - (a * f0 + b * f1 + c * f2)) / (-k * qd)
                elif qd > 0.0:
                    limit_s = (1.0 + (a * f0 + b * f1 + c * f2)) / (k * qd)
                else:
                    continue
                if limit_s < sigma:
                    sigma = limit_s
            if sigma < 0.0:
                sigma = 0.0
            ks = k * sigma
            u0, u1, u2 = f0 - ks * d0, f1 - ks * d1, f2 - ks * d2
            ups = 0.0  # Υ(u) = max |±q·u| (≥ 0, so the same maximum as `upsilon`)
            for a, b, c in half:
                qu = abs(a * u0 + b * u1 + c * u2)
                if qu > ups:
                    ups = qu
            if ups > 1.0 + 1e-12:
                u0, u1, u2 = u0 / ups, u1 / ups, u2 / ups
                saturations += 1
            mode = "v" if in_nv else "vw"
            modes.append(mode)
            x0, x1, x2 = x0 + v0 * dt + hdt * u0, x1 + v1 * dt + hdt * u1, x2 + v2 * dt + hdt * u2
            v0, v1, v2 = v0 + dt * u0, v1 + dt * u1, v2 + dt * u2
            xs.append((x0, x1, x2))
            vs.append((v0, v1, v2))
        self.mode = mode
        self.saturations += saturations
        return xs, vs, modes

    def _push_back(self, v, betas) -> tuple[float, float, float]:
        """The mean of u_{l,i} over the faces approached at β_i ≤ 0 (Υ ≤ 1 by subadditivity)."""
        u = [0.0, 0.0, 0.0]
        count = 0
        for (a, b, c), beta, acc in zip(self.normals, betas, self.normal_accel, strict=True):
            if beta <= 0.0 and a * v[0] + b * v[1] + c * v[2] < 0.0:
                u[0] += a * acc
                u[1] += b * acc
                u[2] += c * acc
                count += 1
        return (u[0] / count, u[1] / count, u[2] / count)

    def _join(self, x, v, betas) -> ControlOutput:
        """Φ_J, eq. (22): u = σ_a u_a + σ_b u_b + σ_s u_s with avoidance > braking > steering."""
        # Avoidance (25): Σ δ_i u_{l,i}, with Υ ≤ Σ δ_i = σ_a by sublinearity.
        ua = [0.0, 0.0, 0.0]
        sigma_a = 0.0
        for (a, b, c), beta, acc in zip(self.normals, betas, self.normal_accel, strict=True):
            s = -(a * v[0] + b * v[1] + c * v[2])
            if s > 0.0:
                delta = (1.0 + AVOID_MARGIN) * s * s / (2.0 * acc) / beta if beta > 0.0 else math.inf
                sigma_a += delta
                ua[0] += delta * a * acc
                ua[1] += delta * b * acc
                ua[2] += delta * c * acc
        if sigma_a >= 1.0:  # outside the join domain: all capacity to avoidance (never expected inside 𝒮_J)
            if math.isinf(sigma_a):
                # On or past a face while approaching it: all capacity to pushing back along the normals of the
                # faces approached at β ≤ 0 (never u = 0, which would let the courier drift out).
                return self._finish(self._push_back(v, betas), "j", sigma_a=sigma_a)
            u = (ua[0] / sigma_a, ua[1] / sigma_a, ua[2] / sigma_a)
            return self._finish(u, "j", sigma_a=sigma_a)
        vh, _ = self._field(x)
        zeta, w, nn = self._decompose(vh, v)
        u = ua
        sigma_b = sigma_s = 0.0
        if not 0.0 <= zeta <= 1.0:
            # Braking (26)–(27): −ẋ/Υ(ẋ) with all remaining capacity.
            # −ẋ/Υ(ẋ) computed on ẋ/‖ẋ‖∞, so a tiny (even subnormal) ẋ cannot overflow 1/Υ(ẋ) into inf·0 = NaN.
            m = max(abs(v[0]), abs(v[1]), abs(v[2]))
            if m > 0.0:
                vn = (v[0] / m, v[1] / m, v[2] / m)
                ups_n = self.upsilon(vn)
                sigma_b = 1.0 - sigma_a
                g = sigma_b / ups_n
                if g > self.deadbeat_gain * m:  # one control period would reverse ẋ: brake to rest, no further
                    g = self.deadbeat_gain * m
                    sigma_b = g * ups_n
                u = [u[0] - g * vn[0], u[1] - g * vn[1], u[2] - g * vn[2]]
        else:
            # Steering (28)–(31): reduce the velocity normal to v̂ (Euclidean, or in the V metric).
            us = (-w[0], -w[1], -w[2])
            V = self.V
            if V[0] * v[0] * us[0] + V[1] * v[1] * us[1] + V[2] * v[2] * us[2] >= 0.0 and nn > ZERO_FIELD:
                vv = V[0] * vh[0] * vh[0] + V[1] * vh[1] * vh[1] + V[2] * vh[2] * vh[2]
                r = (V[0] * vh[0] * v[0] + V[1] * vh[1] * v[1] + V[2] * vh[2] * v[2]) / vv
                us = (r * vh[0] - v[0], r * vh[1] - v[1], r * vh[2] - v[2])
            ups_s = self.upsilon(us)
            rest = 1.0 - sigma_a
            if ups_s > self.eps_s:
                sigma_s = rest / ups_s
            else:
                sigma_s = ups_s / (self.eps_s * self.eps_s) * rest
            if sigma_s > self.deadbeat_gain:  # one control period would overshoot w = 0 (chattering at 1 kHz)
                sigma_s = self.deadbeat_gain
            u = [u[0] + sigma_s * us[0], u[1] + sigma_s * us[1], u[2] + sigma_s * us[2]]
        return self._finish((u[0], u[1], u[2]), "j", sigma_a=sigma_a, sigma_b=sigma_b, sigma_s=sigma_s, zeta=zeta)
