"""Stop controller Φ_S for the 12-face envelope (§3.1, which the paper leaves open): bring ẋ to zero inside 𝒫.

A *stop plan* is a per-axis deceleration program: axis j decelerates with u_j = −clip(K ẋ_j, −a_j, a_j), i.e. at a
constant a_j until |ẋ_j| = a_j/K, then exponentially with rate K (K = the controller gain k; a finite tail gain is
what makes the stop exact under a zero-order hold: no velocity reversal while K·dt ≤ 1). Two families:

- ``straight``: a_j = |ẋ_j|/Υ(ẋ): u = −ẋ·min(K, 1/Υ(ẋ)), the full-capacity straight-line stop. The path is the
  segment from x to the stopping point p = x + c(Υ(ẋ))·ẋ, so it stays in the convex 𝒫 iff p does.
- ``axes``: a curved stop, per axis of a frame (the xy axes, or e₁ along the normal of a face approached; θ is
  always the third axis). Each axis gets the smallest deceleration ρ_j that stops it within its room d_j (a
  frame-aligned box [x, x + Σ s_j d_j e_j] inside 𝒫), then all are scaled to full capacity, a = ρ/U with
  U = max over the 8 sub-patterns of Υ(−Σ s_j ρ_j e_j) ≤ 1, and what capacity is left goes to the slowest axes.
  The path stays in the box [x, p] ⊂ 𝒫 (each frame
  coordinate moves monotonically toward p's). Rotated frames need V_x = V_y, which (8) already imposes on any
  area with a slanted face.

The stop domain 𝒟_S (docs/control-stop.md proves each claim) is {x ∈ 𝒫, ‖ẋ‖_V ≤ 1, one of the two plans exists};
along a plan: (2) Υ(u) ≤ 1, (3) every |ẋ_j| and so ‖ẋ‖_V (V diagonal) never increases, (5) x stays in the plan's
segment/box ⊂ 𝒫, and the per-axis stopping point never moves outward, also under a zero-order hold.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from minifab.control.envelope import symmetric_half

__all__ = ["StopController", "StopPlan", "required_deceleration", "stop_distance"]

#: Sign patterns of the three axes (the vertices of the command box of an axes plan).
_MASKS = tuple(itertools.product((0.0, 1.0), repeat=3))


@dataclass(frozen=True, slots=True)
class StopPlan:
    """A stop program: its family, per-axis decelerations a_j (straight: implied), stopping point and clearance.

    Parameters
    ----------
    kind : str
        The family: "straight" or "axes".
    accel : tuple of 3 float
        The per-axis decelerations a_j (in the plan's frame; for "straight" |ẋ_j|/Υ(ẋ), implied by the law).
    stop_point : tuple of 3 float
        The stopping point p.
    margin : float
        min β_i over the plan's stopping point (for "axes", the box corners at the final θ).
    frame : tuple of (float, float), optional
        For "axes": (cos φ, sin φ) of the frame's first translation axis.
    """

    kind: str  # "straight" or "axes"
    accel: tuple[float, float, float]
    stop_point: tuple[float, float, float]
    margin: float  # min β_i over the plan's stopping point (for `axes`, the box corners at the final θ)
    frame: tuple[float, float] = (1.0, 0.0)  # `axes`: (cos φ, sin φ) of the frame's first translation axis


def stop_distance(speed: float, accel: float, gain: float) -> float:
    """Distance a single axis travels under u = −clip(K ẋ, ±a) from |ẋ| = speed: ẋ²/(2a) + a/(2K²), or ẋ/K.

    Parameters
    ----------
    speed : float
        The initial speed |ẋ|.
    accel : float
        The deceleration bound a.
    gain : float
        The tail gain K.

    Returns
    -------
    float
        The stopping distance (0 at rest, inf if a ≤ 0 while moving).
    """
    if speed <= 0.0:
        return 0.0
    if accel <= 0.0:
        return math.inf
    if accel <= gain * speed:
        return speed * speed / (2.0 * accel) + accel / (2.0 * gain * gain)
    return speed / gain


def required_deceleration(speed: float, room: float, gain: float) -> float:
    """Smallest a with stop_distance(speed, a, K) ≤ room (K v²/(dK + √(d²K² − v²))), inf if even a → ∞ fails.

    Parameters
    ----------
    speed : float
        The initial speed v = |ẋ|.
    room : float
        The distance d available.
    gain : float
        The tail gain K.

    Returns
    -------
    float
        The smallest deceleration a (0 at rest, inf if d K ≤ v).
    """
    if speed <= 0.0:
        return 0.0
    dk = room * gain
    if dk <= speed:
        return math.inf
    return gain * speed * speed / (dk + math.sqrt(dk * dk - speed * speed))


class StopController:
    """Plans and executes Φ_S in one convex domain (plain floats: it runs inside the control loop).

    Parameters
    ----------
    normals : sequence of (float, float, float)
        The face normals l_i of 𝒫, translation faces first (`ConvexDomain.normals`).
    offsets : sequence of float
        The offsets c_i.
    polygon_faces : int
        How many of the faces are translation faces (no θ component); the rest are θ faces.
    faces : sequence of (float, float, float)
        The envelope's face vectors q_i of eq. (4).
    velocity_norm : sequence of 3 float
        The diagonal of V in ‖ẋ‖_V of eq. (3).
    gain : float
        The tail gain K (the controller gain k).
    """

    def __init__(self, normals, offsets, polygon_faces: int, faces, velocity_norm, gain: float) -> None:
        self.normals = [tuple(map(float, n)) for n in normals]
        self.offsets = [float(o) for o in offsets]
        self.xy_faces = list(range(polygon_faces))  # faces with no θ component
        self.theta_faces = list(range(polygon_faces, len(self.offsets)))
        self.faces = [tuple(map(float, q)) for q in faces]
        self._half_faces = symmetric_half(self.faces)  # Υ as max |q·u| over one face of each pair ±q (exact)
        self.V = tuple(map(float, velocity_norm))
        self.gain = float(gain)

    @classmethod
    def from_certificate(cls, certificate) -> StopController:
        """The stop controller of a certified area.

        Parameters
        ----------
        certificate : Certificate
            The certified area, envelope, velocity norm and gain k.

        Returns
        -------
        StopController
            Φ_S for that area.
        """
        c = certificate
        return cls(c.domain.normals, c.domain.offsets, len(c.domain.polygon), c.params.envelope.q,
                   c.params.velocity_norm, c.params.k)

    # --- geometry -------------------------------------------------------------------------------------------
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

    def _margin(self, p) -> float:
        return min(a * p[0] + b * p[1] + c * p[2] - o for (a, b, c), o in zip(self.normals, self.offsets, strict=True))

    def _ray(self, x, d) -> float:
        """Distance factor t ≥ 0 to the boundary along x + t d (inf if the ray never leaves 𝒫)."""
        best = math.inf
        for (a, b, c), o in zip(self.normals, self.offsets, strict=True):
            rate = a * d[0] + b * d[1] + c * d[2]
            if rate < 0.0:
                t = (a * x[0] + b * x[1] + c * x[2] - o) / -rate
                if t < best:
                    best = t
        return max(best, 0.0)

    # --- planning -------------------------------------------------------------------------------------------
    def straight_plan(self, x, v) -> StopPlan | None:
        """The straight-line full-capacity stop, if its stopping point lies in 𝒫.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        StopPlan or None
            The "straight" plan, or None if its stopping point lies outside 𝒫.
        """
        ups = self.upsilon(v)
        K = self.gain
        scale = 1.0 / K if ups * K < 1.0 else 0.5 * ups + 1.0 / (2.0 * K * K * ups)
        p = (x[0] + scale * v[0], x[1] + scale * v[1], x[2] + scale * v[2])
        margin = self._margin(p)
        if margin < 0.0:
            return None
        accel = tuple(abs(c) / ups if ups > 0.0 else 0.0 for c in v)
        return StopPlan("straight", accel, p, margin)

    def axes_plan(self, x, v, frame: tuple[float, float] = (1.0, 0.0)) -> StopPlan | None:
        """The curved per-axis stop in the translation frame (e₁, e₂) = ((c, s), (−s, c)) (θ is its third axis):
        room per axis in a frame-aligned box inside 𝒫, then full capacity.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.
        frame : tuple of (float, float), optional
            (c, s) = (cos φ, sin φ) of the frame's first translation axis.

        Returns
        -------
        StopPlan or None
            The "axes" plan, or None if some axis cannot stop within its room or the box needs Υ > 1.
        """
        K = self.gain
        c, sn = frame
        axes = ((c, sn, 0.0), (-sn, c, 0.0), (0.0, 0.0, 1.0))
        w = [e[0] * v[0] + e[1] * v[1] + e[2] * v[2] for e in axes]  # ẋ in the frame
        s = tuple(0.0 if K * c_ == 0.0 else (1.0 if c_ > 0.0 else -1.0) for c_ in w)
        room = [self._ray(x, tuple(s[j] * a for a in axes[j])) if s[j] else 0.0 for j in range(3)]
        diag = tuple(s[0] * room[0] * axes[0][i] + s[1] * room[1] * axes[1][i] for i in range(3))
        mu = min(1.0, self._ray(x, diag)) if (s[0] and s[1]) else 1.0
        room[0] *= mu
        room[1] *= mu
        rho = [required_deceleration(abs(w[j]), room[j], K) if s[j] else 0.0 for j in range(3)]
        if any(math.isinf(r) for r in rho):
            return None
        # a speed so small that ρ underflows: go straight to the linear tail (distance |ẋ_j|/K ≤ room_j)
        rho = [K * abs(w[j]) if s[j] and r == 0.0 else r for j, r in enumerate(rho)]
        worst = 0.0
        for mask in _MASKS:
            b = [-s[j] * rho[j] * mask[j] for j in range(3)]
            u = tuple(b[0] * axes[0][i] + b[1] * axes[1][i] + b[2] * axes[2][i] for i in range(3))
            worst = max(worst, self.upsilon(u))
        if worst > 1.0:
            return None
        accel = self._fill([r / worst for r in rho] if worst > 0.0 else [0.0, 0.0, 0.0], s, w, axes)
        dist = [s[j] * stop_distance(abs(w[j]), accel[j], K) if s[j] else 0.0 for j in range(3)]
        p = tuple(x[i] + dist[0] * axes[0][i] + dist[1] * axes[1][i] + dist[2] * axes[2][i] for i in range(3))
        margin = min(
            self._margin((x[0] + f0 * dist[0] * axes[0][0] + f1 * dist[1] * axes[1][0],
                          x[1] + f0 * dist[0] * axes[0][1] + f1 * dist[1] * axes[1][1], p[2]))
            for f0 in (0.0, 1.0) for f1 in (0.0, 1.0)
        )
        if margin < 0.0:  # rounding only: the box was built inside 𝒫
            return None
        return StopPlan("axes", accel, p, margin, (c, sn))

    def _fill(self, accel: list[float], s, w, axes) -> tuple[float, float, float]:
        """Give the capacity left after uniform scaling to the axes, slowest stop first: raise each a_j to the
        largest value with every sub-pattern still inside Υ ≤ 1 (more deceleration only shortens a stop)."""
        order = sorted((j for j in range(3) if s[j] and accel[j] > 0.0), key=lambda j: -abs(w[j]) / accel[j])
        for j in order:
            room = math.inf
            for mask in _MASKS:
                if not mask[j]:
                    continue
                b = [-s[k] * accel[k] * mask[k] for k in range(3)]
                u = tuple(b[0] * axes[0][i] + b[1] * axes[1][i] + b[2] * axes[2][i] for i in range(3))
                e = axes[j]
                for qa, qb, qc in self.faces:
                    rate = -s[j] * (qa * e[0] + qb * e[1] + qc * e[2])
                    if rate > 0.0:
                        room = min(room, (1.0 - (qa * u[0] + qb * u[1] + qc * u[2])) / rate)
            if math.isfinite(room) and room > 0.0:
                accel[j] += room
        return (accel[0], accel[1], accel[2])

    def frames(self, v) -> list[tuple[float, float]]:
        """Translation frames tried for per-axis stops: the xy axes and one aligned with each face approached.

        Parameters
        ----------
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        list of (float, float)
            (cos φ, sin φ) of each frame, the xy axes first.
        """
        out = [(1.0, 0.0)]
        for i in self.xy_faces:
            a, b, _ = self.normals[i]
            if a * v[0] + b * v[1] < 0.0 and abs(a * b) > 1e-12:
                out.append((a, b))
        return out

    def plan(self, x, v) -> StopPlan | None:
        """The best stop plan from (x, ẋ) (largest clearance), or None if the state is outside 𝒟_S.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        StopPlan or None
            The plan with the largest margin, or None.
        """
        if self._margin(x) < 0.0:
            return None
        V = self.V
        if V[0] * v[0] * v[0] + V[1] * v[1] * v[1] + V[2] * v[2] * v[2] > 1.0:
            return None
        candidates = [self.straight_plan(x, v)] + [self.axes_plan(x, v, f) for f in self.frames(v)]
        plans = [p for p in candidates if p is not None]
        if not plans:
            return None
        return max(plans, key=lambda p: p.margin)

    # --- control --------------------------------------------------------------------------------------------
    def command(self, plan: StopPlan, v) -> tuple[float, float, float]:
        """u of the plan at velocity ẋ: straight −ẋ·min(K, 1/Υ(ẋ)); axes −clip(K ẋ_j, ±a_j).

        Parameters
        ----------
        plan : StopPlan
            The plan fixed at activation.
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        tuple of 3 float
            The acceleration command u.
        """
        K = self.gain
        if plan.kind == "straight":
            ups = self.upsilon(v)
            g = K if ups * K <= 1.0 else 1.0 / ups
            return (-g * v[0], -g * v[1], -g * v[2])
        a = plan.accel
        c, sn = plan.frame
        w0, w1 = c * v[0] + sn * v[1], -sn * v[0] + c * v[1]
        b0, b1, b2 = K * w0, K * w1, K * v[2]
        b0 = a[0] if b0 > a[0] else (-a[0] if b0 < -a[0] else b0)
        b1 = a[1] if b1 > a[1] else (-a[1] if b1 < -a[1] else b1)
        b2 = a[2] if b2 > a[2] else (-a[2] if b2 < -a[2] else b2)
        return (-(c * b0 - sn * b1), -(sn * b0 + c * b1), -b2)
