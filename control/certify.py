"""Certification of one convex area and goal: the parameters the paper leaves to the designer, computed.

`certify(domain, goal, params)` returns a `Certificate` or raises `CertificationError` naming the condition, the
face and the point found. What it establishes (docs/control.md derives each bound):

- (8): V l_i ∥ l_i for every face (the velocity norm is aligned with the boundaries).
- (3) on the field: V* scaled by s ≤ 1 so that sup_𝒫 ‖v̂‖_V ≤ ρ (`SPEED_MARGIN`), by an upper bound from dense
  sampling of the polygon's edges plus a Lipschitz margin (the maximum lies on the boundary: ‖v̂‖_V grows with
  every |e_j|).
- footnote 1: U₁ = sup_𝒫 Υ(Dv̂ v̂) < 1, exactly over the bounding box, face by face (separable per axis).
- (21) with a slab: l_iᵀv̂ > 0 not only on face i but on the slab {x ∈ 𝒫 : 0 ≤ β_i(x) ≤ b}; the velocity
  controller then provably keeps x ∈ 𝒫 from any state whose clearance min_i β_i exceeds ‖w‖/λ_w (see below).
- ε_w so that Υ(ζ Dv̂ ẋ) ≤ U₁ + ε_w B < 1 on 𝒩_w (13), with B = max_i ‖D ∘ q_i‖, D_j = sup |∂v̂_j/∂x_j|.
- ε_v so that Υ(u) ≤ 1 on 𝒩_v (12) with σ = 1: U₁ + r_v max_i ‖(k + D) ∘ q_i‖ ≤ 1, r_v = √(2 ε_v).
- k > 2 max_j D_j, which makes 𝒩_v invariant under Φ_V (so the mode never returns from `v` to `vw`).
- λ_w, a lower bound on the decay rate of ‖w‖ under Φ_V (Prop. 1), so that ∫‖w‖dt ≤ ‖w₀‖/λ_w ≤ b.
- ρ + 2 √(max V) · max(ε_w, r_v) ≤ 1, so (3) holds on all of 𝒩_v ∪ 𝒩_w.

`field = "fast"` certifies the better (by `figure_of_merit`) of two candidates: the direct field
(`minifab.control.direct_field`, a braking curve along the straight line to the goal, whose bounds
`minifab.control.direct_bounds` gives exactly: D ≥ sup ‖Dv̂‖₂ replaces the per-axis slopes, and λ_w is divided by
its clearance factor), and the first rung of the separable ladder (`minifab.control.fast_ladder`) on which (21)
holds on a slab ≥ b₀/8, checked with the rigorous monotone bound of `minifab.control.inward`. Both the direct field
and the ladder's last rung, the linear field, satisfy (21) on every convex area, so the fast field certifies
wherever the paper's does.
`field = "auto"` certifies both families and keeps the one with the smaller `figure_of_merit`; the certificate
records the family chosen (`params.field`, `as_dict()["field"]`), the request and the rung (`design`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from minifab.control.direct_bounds import SPEED_MARGIN as DIRECT_SPEED_MARGIN
from minifab.control.direct_bounds import design_direct, direct_bounds
from minifab.control.domain import ConvexDomain
from minifab.control.errors import CertificationError
from minifab.control.fast_ladder import fast_rungs, figure_of_merit, linear_field
from minifab.control.field import design_field, make_field
from minifab.control.inward import monotone_inward_infimum, theta_face_infimum
from minifab.control.params import DEFAULT_PARAMS, ControllerParams

__all__ = [
    "EDGE_SAMPLES", "FEEDFORWARD_SHARE", "RUNG_EDGE_SAMPLES", "RUNG_SLAB_HALVINGS", "SLAB_SAMPLES", "SPEED_MARGIN",
    "Certificate", "Check", "certify", "direct_rung",
]

#: sup_𝒫 ‖v̂‖_V after scaling V*: the field's top speed as a fraction of the velocity limit (3).
SPEED_MARGIN = 0.95
#: Fraction of the acceleration capability left for feedback on 𝒩_w (the feed-forward may use the rest).
FEEDFORWARD_SHARE = 0.5
#: Samples per polygon edge for the sampled suprema / infima (plus a Lipschitz margin).
EDGE_SAMPLES = 4001
#: Samples across the slab of (21).
SLAB_SAMPLES = 9
#: Samples per edge for the speed fit of the fast field's braking and linear rungs (the bound is sound for any).
RUNG_EDGE_SAMPLES = 1025
#: Slabs b₀, b₀/2, … tried for a fast-field rung before the next rung is tried (the linear rung: all 12).
RUNG_SLAB_HALVINGS = 4


@dataclass(frozen=True)
class Check:
    """One certified condition: its name, whether it holds, the worst value and where it was found.

    Parameters
    ----------
    name : str
        The condition, citing the paper, e.g. "(8) velocity norm aligned with faces".
    passed : bool
        Whether the condition holds.
    value : float
        The worst value found.
    limit : float
        The bound the value is compared with.
    face : int or None, optional
        The face where the worst value was found, if it belongs to one.
    point : tuple of float or None, optional
        The state (x, y, θ) where the worst value was found, if sampled.
    """

    name: str
    passed: bool
    value: float
    limit: float
    face: int | None = None
    point: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "passed", bool(self.passed))
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "limit", float(self.limit))
        if self.face is not None:
            object.__setattr__(self, "face", int(self.face))
        if self.point is not None:
            object.__setattr__(self, "point", tuple(float(c) for c in self.point))

    def as_dict(self) -> dict:
        """The check as a JSON-ready dict.

        Returns
        -------
        dict
            name, passed, value, limit, face and point (a list or None).
        """
        return {
            "name": self.name,
            "passed": self.passed,
            "value": self.value,
            "limit": self.limit,
            "face": self.face,
            "point": list(self.point) if self.point is not None else None,
        }


@dataclass(frozen=True)
class Certificate:
    """Everything the hybrid controller needs for one area and goal, with the checks that justify it.

    Parameters
    ----------
    domain : ConvexDomain
        The certified area 𝒫.
    goal : tuple of 3 float
        The goal x* = (x, y, θ), strictly inside 𝒫.
    params : ControllerParams
        The controller parameters certified.
    vstar : tuple of 3 float
        V* after scaling, so that sup_𝒫 ‖v̂‖_V meets the speed margin (3).
    vstar_scale : float
        The scale s ≤ 1 applied to the field's V*.
    eps_v : float
        ε_v of 𝒩_v (12).
    eps_w : float
        ε_w of 𝒩_w (13).
    slab : float
        b of the slab (21) condition.
    clearance_rate : float
        λ_w, a lower bound on the decay rate of ‖w‖ under Φ_V.
    feedforward_bound : float
        U₁ = sup Υ(Dv̂ v̂) (footnote 1).
    speed_bound : float
        sup ‖v̂‖_V after scaling.
    checks : tuple of Check
        The conditions established, in order.
    velocity_field : PaperField or FastField or None, optional
        The certified field (None: rebuilt from params and the scaled V*).
    design : str, optional
        Which design of the family was certified: "eq. (9)" for the paper's field, the fast field's rung
        (`minifab.control.fast_ladder`: "design", "braking L m", "isotropic braking L m", "linear").
    requested_field : str, optional
        The family the caller asked for ("auto" picks the fastest that certifies; "" means `params.field`).
    """

    domain: ConvexDomain
    goal: tuple[float, float, float]
    params: ControllerParams
    vstar: tuple[float, float, float]  # scaled V*
    vstar_scale: float
    eps_v: float
    eps_w: float
    slab: float  # b of the slab (21) condition
    clearance_rate: float  # λ_w
    feedforward_bound: float  # U₁ = sup Υ(Dv̂ v̂)
    speed_bound: float  # sup ‖v̂‖_V after scaling
    checks: tuple[Check, ...]
    velocity_field: object = None  # the certified field (None: rebuilt from params and the scaled V*)
    design: str = ""  # the design certified: "eq. (9)", or the fast field's rung
    requested_field: str = ""  # the family asked for ("auto", or "" for params.field)

    @property
    def field(self):
        """The certified velocity field v̂ (rebuilt from params and the scaled V* if not stored)."""
        if self.velocity_field is not None:
            return self.velocity_field
        return make_field(self.params.field, self.goal, self.params.alpha, self.vstar, self.params)

    @property
    def r_v(self) -> float:
        """r_v = √(2 ε_v), the radius of 𝒩_v (12) in ‖ẋ − v̂‖."""
        return math.sqrt(2.0 * self.eps_v)

    def as_dict(self) -> dict:
        """The certificate's numbers and checks as a JSON-ready dict (without the domain and goal).

        Returns
        -------
        dict
            vstar, vstar_scale, eps_v, eps_w, slab, clearance_rate, feedforward_bound, speed_bound, field (the
            family certified), field_requested (as asked, e.g. "auto"), field_design (the rung), checks.
        """
        return {
            "vstar": list(self.vstar),
            "vstar_scale": self.vstar_scale,
            "eps_v": self.eps_v,
            "eps_w": self.eps_w,
            "slab": self.slab,
            "clearance_rate": self.clearance_rate,
            "feedforward_bound": self.feedforward_bound,
            "speed_bound": self.speed_bound,
            "field": self.params.field,
            "field_requested": self.requested_field or self.params.field,
            "field_design": self.design,
            "checks": [c.as_dict() for c in self.checks],
        }


def certify(
    domain: ConvexDomain, goal, params: ControllerParams = DEFAULT_PARAMS, *, speed_margin: float | None = None
) -> Certificate:
    """Certify `domain` and `goal` for the hybrid controller with `params`; raise CertificationError if impossible.

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    goal : sequence of 3 float
        The goal x* = (x, y, θ), strictly inside 𝒫.
    params : ControllerParams, optional
        The controller parameters (Table 1 defaults).
    speed_margin : float or None, optional
        ρ: the bound on sup_𝒫 ‖v̂‖_V that V* is scaled to meet (3). None: `SPEED_MARGIN`, and for the direct field
        `minifab.control.direct_bounds.SPEED_MARGIN` (its ε_w and r_v are small enough for (3) on 𝒩_v ∪ 𝒩_w).

    Returns
    -------
    Certificate
        The certified parameters and the checks that justify them (see the module doc).

    Raises
    ------
    CertificationError
        Naming the condition ((8), (3), footnote 1, (21), the 𝒩_v invariance, the goal), the face and the point.
    """
    if params.field == "auto":
        return _certify_auto(domain, goal, params, speed_margin)
    direct_margin = DIRECT_SPEED_MARGIN if speed_margin is None else speed_margin
    speed_margin = SPEED_MARGIN if speed_margin is None else speed_margin
    goal = tuple(float(g) for g in goal)
    if len(goal) != 3 or not all(math.isfinite(g) for g in goal):
        raise CertificationError("goal", f"goal must be 3 finite numbers (x, y, θ), got {goal!r}")
    checks: list[Check] = []
    q = params.envelope.q
    V = np.asarray(params.velocity_norm)

    goal_margin = domain.margin(goal)
    if goal_margin <= 0.0:
        face = int(np.argmin(domain.beta(goal)))
        raise CertificationError(
            "goal inside 𝒫", f"goal {goal} is not strictly inside the domain (β = {goal_margin:.3g})",
            face=face, point=goal,
        )

    # (8): V l_i must be parallel to l_i.
    worst8, face8 = 0.0, None
    for i, l in enumerate(domain.normals):
        vl = V * l
        residual = float(np.linalg.norm(vl - (l @ vl) * l))
        if residual > worst8:
            worst8, face8 = residual, i
    checks.append(Check("(8) velocity norm aligned with faces", worst8 <= 1e-12, worst8, 1e-12, face8))
    if worst8 > 1e-12:
        raise CertificationError(
            "(8)", f"V = diag{tuple(V)} is not aligned with face {face8} (normal {domain.normals[face8].tolist()}): "
            f"V l_i has a component {worst8:.3g} off l_i", face=face8,
        )

    field = design_field(params, goal, domain)
    speed, speed_point = _sup_speed(domain, field, V)
    inward = None  # (slab, check) of (21), found with the fast field's rung
    if params.field == "paper":  # v̂ is linear in V*: one exact rescaling
        scale = min(1.0, speed_margin / speed)
        vstar = tuple(v * scale for v in params.vstar)
        field = make_field(params.field, goal, params.alpha, vstar)
        speed *= scale
        design = "eq. (9)"
    elif params.field == "fast":  # the first rung of the ladder on which (21) holds (control/fast_ladder.py)
        scale, field, speed, speed_point, inward, design = _fast_ladder(
            domain, goal, params, V, speed_margin, field, speed, speed_point, direct_margin
        )
        if not field.separable:
            speed_margin = direct_margin
        # the direct field's top speed per axis: sup ‖v̂‖_V / √V_j (along axis j)
        vstar = field.vstar if field.separable else tuple(float(speed / math.sqrt(c)) for c in V)
    else:  # nonlinear in the cruise speeds: bisect the largest scale whose sup meets the margin
        scale, field, speed, speed_point = _fit_speed(domain, field, V, speed_margin, speed, speed_point)
        vstar = field.vstar
        design = getattr(field, "name", params.field)
    checks.append(Check("(3) field speed sup ‖v̂‖_V", speed <= speed_margin + 1e-12, speed, speed_margin, None,
                        speed_point))

    D = np.asarray(field.max_abs_slope())  # the direct field: (D, D, D) with D ≥ sup ‖Dv̂‖₂
    direct = None if getattr(field, "separable", True) else direct_bounds(domain, field, params)
    u1, u1_point = (direct.feedforward, direct.speed_point) if direct else _sup_feedforward(domain, field, q)
    checks.append(Check("footnote 1: sup Υ(Dv̂ v̂) on 𝒱", u1 < 1.0, u1, 1.0, None, u1_point))
    if u1 >= 1.0:
        raise CertificationError(
            "footnote 1", f"the feed-forward Dv̂ v̂ needs Υ = {u1:.3g} ≥ 1 near {u1_point}: raise α or lower V*",
            point=u1_point,
        )

    k = params.k
    if direct is None:
        checks.append(Check("k > 2 max|∂v̂/∂x| (𝒩_v invariant)", k > 2 * D.max(), float(2 * D.max()), k))
        if not k > 2 * D.max():
            raise CertificationError(
                "N_v invariance", f"gain k = {k:g} must exceed 2·max|∂v̂_j/∂x_j| = {2 * D.max():.4g} (raise k or α)"
            )
    else:  # v̂ is an eigenvector of Dv̂ (eigenvalue −φ′ ≤ 0): k > Λ suffices (docs/control.md, "The direct field")
        dissipation = field.max_dissipation()
        checks.append(Check("k > sup λ_max(−sym Dv̂) (𝒩_v invariant)", k > dissipation, dissipation, k))
        if not k > dissipation:
            raise CertificationError("N_v invariance", f"gain k = {k:g} must exceed Λ = {dissipation:.4g}")

    qmax = float(params.envelope.dual_norms().max())
    B = float(np.max(np.linalg.norm(q * D, axis=1)))
    BV = float(np.max(np.linalg.norm(q * (k + D), axis=1)))
    vh_max = direct.euclidean_speed if direct else _sup_euclidean_speed(domain, field)
    clearance_factor = direct.clearance_factor if direct else 1.0
    speed_cap = (1.0 - speed_margin) / (2.0 * math.sqrt(V.max()))

    slab, slab_check = _largest_inward_slab(domain, field, goal) if inward is None else inward
    checks.append(slab_check)
    if slab is None:
        raise CertificationError(
            "(21)", f"v̂ does not point into 𝒫 on face {slab_check.face} at {slab_check.point} "
            f"(l_iᵀv̂ = {slab_check.value:.3g}): move the goal or change α",
            face=slab_check.face, point=slab_check.point,
        )

    eps_w = min(FEEDFORWARD_SHARE * (1.0 - u1) / B, speed_cap)
    r_v = min((1.0 - u1) / BV, speed_cap)

    def rate(ew: float) -> float:  # λ_w, divided by the direct field's clearance factor (docs/control.md)
        return min(k, (1.0 - (u1 + ew * B)) / (qmax * (vh_max + ew))) / clearance_factor

    # ∫‖w‖ ≤ ‖w₀‖/λ_w must fit in the slab: shrink ε_w (and r_v) until it does.
    while max(eps_w, r_v) > rate(eps_w) * slab:
        eps_w *= 0.9
        r_v = min(r_v, rate(eps_w) * slab)
    lam = rate(eps_w)
    uff = u1 + eps_w * B
    checks.append(Check("ε_w: sup Υ(ζ Dv̂ ẋ) on 𝒩_w", uff < 1.0, uff, 1.0))
    checks.append(Check("ε_v: sup Υ(u) on 𝒩_v", u1 + r_v * BV <= 1.0 + 1e-12, u1 + r_v * BV, 1.0))
    checks.append(Check("(3) on 𝒩_v ∪ 𝒩_w", speed + 2 * math.sqrt(V.max()) * max(eps_w, r_v) <= 1.0 + 1e-12,
                        speed + 2 * math.sqrt(V.max()) * max(eps_w, r_v), 1.0))
    checks.append(Check("clearance: max(ε_w, r_v)/λ_w ≤ b", max(eps_w, r_v) / lam <= slab * (1 + 1e-9),
                        max(eps_w, r_v) / lam, slab))
    return Certificate(
        domain=domain, goal=goal, params=params, vstar=vstar, vstar_scale=scale, eps_v=0.5 * r_v * r_v,
        eps_w=eps_w, slab=slab, clearance_rate=lam, feedforward_bound=u1, speed_bound=speed, checks=tuple(checks),
        velocity_field=field, design=design,
    )


# --- suprema and infima -------------------------------------------------------------------------------------------
def _edge_points(domain: ConvexDomain, samples: int = EDGE_SAMPLES):
    """Dense points on every polygon edge, with the sample spacing of each edge."""
    poly = np.asarray(domain.polygon)
    t = np.linspace(0.0, 1.0, samples)[:, None]
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        yield i, a + t * (b - a), float(np.linalg.norm(b - a)) / (samples - 1)


def _theta_extremes(domain: ConvexDomain, goal) -> float:
    """The θ in [θ_min, θ_max] farthest from the goal's θ."""
    lo, hi = domain.theta
    return lo if goal[2] - lo >= hi - goal[2] else hi


def _sup_speed(domain: ConvexDomain, field, V: np.ndarray,
               samples: int = EDGE_SAMPLES) -> tuple[float, tuple[float, ...]]:
    """Upper bound of ‖v̂‖_V over 𝒫 (at the boundary, the farthest θ), with the sampled argmax."""
    theta = _theta_extremes(domain, field.goal)
    lipschitz = math.sqrt(V.max()) * float(field.max_abs_slope()[:2].max())
    best, best_point = 0.0, None
    for _, pts, h in _edge_points(domain, samples):
        X = np.column_stack([pts, np.full(len(pts), theta)])
        v2 = V * field.velocity(X) ** 2
        s = np.sqrt(np.sum(v2, axis=1))
        i = int(np.argmax(s))
        if field.name == "paper":
            bound = float(s[i]) + lipschitz * h / 2
        else:  # |v̂_j| grows with |e_j|, and |e_j| is convex along an edge: per axis, a sample pair bounds between
            pair = np.maximum(v2[1:], v2[:-1])
            bound = float(np.sqrt(np.sum(pair, axis=1)).max())
        if bound > best:
            best, best_point = bound, tuple(float(c) for c in X[i])
    return best, best_point


def _fit_speed(domain: ConvexDomain, field, V: np.ndarray, margin: float, speed: float, point,
               samples: int = EDGE_SAMPLES):
    """Largest scale s ≤ 1 of the field's V* with sup_𝒫 ‖v̂‖_V ≤ margin (the speed grows with s), by bisection."""
    return _bisect_scale(field, lambda trial: _sup_speed(domain, trial, V, samples), margin, speed, point, 40)


def _bisect_scale(field, sup, margin: float, speed: float, point, steps: int):
    """(scale, field, sup, argmax) for the largest scale s ≤ 1 of the field's V* whose ``sup(field.scaled(s))`` meets
    ``margin`` (the speed grows with s), by ``steps`` bisection steps; ``speed``/``point`` are the unscaled field's."""
    if speed <= margin:
        return 1.0, field, speed, point
    lo, hi = 0.0, 1.0
    best = None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        trial = field.scaled(mid)
        s, p = sup(trial)
        if s <= margin:
            lo, best = mid, (mid, trial, s, p)
        else:
            hi = mid
    if best is None:
        raise CertificationError("(3)", f"no scale of V* brings sup ‖v̂‖_V below {margin:g} (found {speed:.3g})")
    return best


def _fit_rung_speed(domain: ConvexDomain, field, V: np.ndarray, margin: float):
    """`_fit_speed` for a fast-field rung: the same sound per-axis pair bound of `_sup_speed` on
    `RUNG_EDGE_SAMPLES` points per edge, all edges in one evaluation, 30 bisection steps (scale to 10⁻⁹)."""
    theta = _theta_extremes(domain, field.goal)
    X = np.vstack([np.column_stack([pts, np.full(len(pts), theta)])
                   for _, pts, _ in _edge_points(domain, RUNG_EDGE_SAMPLES)])
    first = np.ones(len(X), dtype=bool)
    first[RUNG_EDGE_SAMPLES - 1::RUNG_EDGE_SAMPLES] = False  # (k, k + 1) pairs within one edge only
    first = first[:-1]

    def sup(trial) -> tuple[float, tuple[float, ...]]:
        v2 = V * trial.velocity(X) ** 2
        pair = np.sqrt(np.sum(np.maximum(v2[1:], v2[:-1]), axis=1))[first]
        i = int(np.argmax(np.sum(v2, axis=1)))
        return float(pair.max()), tuple(float(c) for c in X[i])

    speed, point = sup(field)
    return _bisect_scale(field, sup, margin, speed, point, 30)


def _sup_euclidean_speed(domain: ConvexDomain, field) -> float:
    theta = _theta_extremes(domain, field.goal)
    lipschitz = float(field.max_abs_slope().max())
    best = 0.0
    for _, pts, h in _edge_points(domain, 1001):
        X = np.column_stack([pts, np.full(len(pts), theta)])
        best = max(best, float(np.linalg.norm(field.velocity(X), axis=1).max()) + lipschitz * h)
    return best


def _sup_feedforward(domain: ConvexDomain, field, q: np.ndarray) -> tuple[float, tuple[float, ...]]:
    """sup over the bounding box of 𝒫 of Υ(Dv̂ v̂), exact: per face, per axis, the 1-D maxima of q_ij v̂_j ∂v̂_j."""
    poly = np.asarray(domain.polygon)
    lo = np.array([poly[:, 0].min(), poly[:, 1].min(), domain.theta[0]]) - np.asarray(field.goal)
    hi = np.array([poly[:, 0].max(), poly[:, 1].max(), domain.theta[1]]) - np.asarray(field.goal)
    candidates = []
    for j in range(3):
        es = [lo[j], hi[j]] + [e for e in field.feedforward_critical_errors(j) if lo[j] <= e <= hi[j]]
        es = np.array(es)
        X = np.zeros((len(es), 3))
        X[:, j] = es
        X += np.asarray(field.goal)
        ff = field.velocity(X)[:, j] * field.slope(X)[:, j]
        candidates.append((es, ff))
    best, arg = -math.inf, None
    for qi in q:
        total, point = 0.0, []
        for j, (es, ff) in enumerate(candidates):
            vals = qi[j] * ff
            m = int(np.argmax(vals))
            total += float(vals[m])
            point.append(float(es[m] + field.goal[j]))
        if total > best:
            best, arg = total, tuple(point)
    return max(best, 0.0), arg


def _inward_infimum(domain: ConvexDomain, field, slab: float) -> tuple[float, int, tuple[float, ...]]:
    """Lower bound of l_iᵀv̂ over the slabs {0 ≤ β_i ≤ slab} ∩ 𝒫 of every translation face (θ faces exact)."""
    goal = np.asarray(field.goal)
    lipschitz = float(field.max_abs_slope()[:2].max())
    worst, worst_face, worst_point = math.inf, -1, ()
    offsets = np.linspace(0.0, slab, SLAB_SAMPLES)
    for i, pts, h in _edge_points(domain, 2001):
        n = domain.normals[i][:2]
        for s in offsets:
            P = pts + s * n
            X = np.column_stack([P, np.full(len(P), goal[2])])
            inside = np.all(domain.beta(X) >= -1e-12, axis=1)
            X = X[inside]
            if not len(X):
                continue
            vals = field.velocity(X)[:, :2] @ n
            m = int(np.argmin(vals))
            step = math.hypot(h, slab / max(SLAB_SAMPLES - 1, 1))
            bound = float(vals[m]) - lipschitz * step / 2
            if bound < worst:
                worst, worst_face, worst_point = bound, i, tuple(float(c) for c in X[m])
    value, face, point = theta_face_infimum(domain, field, slab)
    if value < worst:
        return value, face, point
    return worst, worst_face, worst_point


def _largest_inward_slab(domain: ConvexDomain, field, goal) -> tuple[float | None, Check]:
    """The widest slab b (tried from a size-relative start, halving) on which (21) holds."""
    size = min(domain.inradius_xy(), (domain.theta[1] - domain.theta[0]) / 2)
    b = 0.1 * min(size, domain.margin(goal))
    first = None
    for _ in range(12):
        value, face, point = _inward_infimum(domain, field, b)
        check = Check("(21) v̂ points inward on every face and its slab", value > 0.0, value, 0.0, face, point)
        first = first or check
        if value > 0.0:
            return b, check
        b *= 0.5
    value, face, point = _inward_infimum(domain, field, 0.0)
    return None, Check("(21) v̂ points inward on every face", value > 0.0, value, 0.0, face, point)


# --- the fast field's ladder and field = "auto" -------------------------------------------------------------------
def _fast_inward_slab(domain: ConvexDomain, field, goal, halvings: int = 12) -> tuple[float | None, Check]:
    """`_largest_inward_slab` with the rigorous monotone bound (control/inward.py), trying b₀ and `halvings` − 1
    halvings of it; the faces alone first, since a field that fails on a face fails on every slab."""
    value, face, point = monotone_inward_infimum(domain, field, 0.0)
    if value <= 0.0:
        return None, Check("(21) v̂ points inward on every face", False, value, 0.0, face, point)
    size = min(domain.inradius_xy(), (domain.theta[1] - domain.theta[0]) / 2)
    b = 0.1 * min(size, domain.margin(goal))
    for _ in range(halvings):
        value, face, point = monotone_inward_infimum(domain, field, b)
        if value > 0.0:
            return b, Check("(21) v̂ points inward on every face and its slab", True, value, 0.0, face, point)
        b *= 0.5
    return None, Check("(21) v̂ points inward on every face and its slab", False, value, 0.0, face, point)


def _fast_ladder(domain: ConvexDomain, goal, params: ControllerParams, V: np.ndarray, margin: float, designed,
                 speed: float, point, direct_margin: float):
    """The fast family's rung: the direct field (`direct_rung`) or the separable ladder's rung
    (`_separable_ladder`), whichever has the smaller `figure_of_merit` (the direct field on a tie)."""
    separable = _separable_ladder(domain, goal, params, V, margin, designed, speed, point)
    direct = direct_rung(domain, goal, params, direct_margin)
    if direct is None:
        return separable
    merits = [figure_of_merit(rung[1], domain, params) for rung in (direct, separable)]
    return direct if merits[0] <= merits[1] else separable


def _separable_ladder(domain: ConvexDomain, goal, params: ControllerParams, V: np.ndarray, margin: float, designed,
                      speed: float, point):
    """The first rung of the separable ladder (control/fast_ladder.py) whose (21) holds on a slab, fitted to (3).

    The designed field keeps its full-precision speed fit (its certificates are unchanged where it certified); every
    other rung takes the scale of its allocation's base (fitted on `RUNG_EDGE_SAMPLES` per edge, an upper bound for
    any sampling), which is at least as fast everywhere, and its own sup is recorded; the linear rung meets the
    margin by construction and always satisfies (21). A rung before the linear one is taken only if (21) holds
    on a slab of at least b₀/2^(`RUNG_SLAB_HALVINGS` − 1): a field barely tangent to a face would leave the
    clearance rule (∫‖w‖ ≤ b) only a sliver of ε_w and r_v, which sampling then overruns.
    """
    # allocation base → (its fitted scale, the samples per edge of its bound); the scale also fits every rung
    # derived from the base, and on the same samples the rung's bound is at most the base's
    scales: dict = {}
    for label, field, base in fast_rungs(designed, domain, params):
        if label == "design":
            fitted = _fit_speed(domain, field, V, margin, speed, point)
            scales[base] = (fitted[0], EDGE_SAMPLES)
        else:
            if base not in scales:
                scales[base] = (_fit_rung_speed(domain, base, V, margin)[0], RUNG_EDGE_SAMPLES)
            scale = scales[base][0]
            fitted = (scale, field.scaled(scale) if scale != 1.0 else field, None, None)
        slab, check = _fast_inward_slab(domain, fitted[1], goal, RUNG_SLAB_HALVINGS)
        if slab is not None:
            if fitted[2] is None:  # the rung's own sup ‖v̂‖_V (≤ its base's), for the (3) check
                fitted = (fitted[0], fitted[1], *_sup_speed(domain, fitted[1], V, scales[base][1]))
            return (*fitted, (slab, check), label)
    field = linear_field(goal, params, domain, margin)
    # ‖v̂‖_V² = Σ_j V_j K² e_j² is convex: its sup over the polytope 𝒫 is at a vertex, exactly
    X = np.array([[*v, t] for v in domain.polygon for t in domain.theta])
    speeds = np.sqrt(np.sum(V * field.velocity(X) ** 2, axis=1))
    s, p = float(speeds.max()), tuple(float(c) for c in X[int(np.argmax(speeds))])
    # (21) holds here for every convex 𝒫 and interior goal: l_iᵀv̂ = K(β_i(x*) − β_i(x)) ≥ 0.9 K β_i(x*) on the slab
    return 1.0, field, s, p, _fast_inward_slab(domain, field, goal), "linear"


def direct_rung(domain: ConvexDomain, goal, params: ControllerParams, margin: float):
    """The fast family's first rung, the direct field (control/direct_field.py), as `_fast_ladder` returns a rung:
    (scale 1, field, sup ‖v̂‖_V, its vertex, (slab, (21) check), "direct"); None if (21) failed (it holds on every
    convex area by construction, so None means a goal outside the area, which `certify` refuses before).

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    goal : sequence of 3 float
        The goal x*, strictly inside 𝒫.
    params : ControllerParams
        The controller parameters.
    margin : float
        ρ of (3).

    Returns
    -------
    tuple or None
        The rung, or None.
    """
    field = design_direct(goal, params, domain, margin)
    bounds = direct_bounds(domain, field, params)
    if not bounds.inward > 0.0:
        return None
    check = Check("(21) v̂ points inward on every face and its slab", True, bounds.inward, 0.0, bounds.inward_face,
                  bounds.speed_point)
    return 1.0, field, bounds.speed, bounds.speed_point, (bounds.slab, check), "direct"


def _certify_auto(domain: ConvexDomain, goal, params: ControllerParams, speed_margin: float | None) -> Certificate:
    """`field = "auto"`: certify every family, keep the one with the smallest `figure_of_merit` (the paper's field
    only if strictly faster), and record that "auto" was asked for."""
    import dataclasses

    found, errors = [], []
    for kind in ("fast", "paper"):
        try:
            cert = certify(domain, goal, dataclasses.replace(params, field=kind), speed_margin=speed_margin)
        except CertificationError as error:
            errors.append((kind, error))
            continue
        found.append((figure_of_merit(cert.field, domain, cert.params), len(found), cert))
    if not found:
        kind, first = errors[0]
        raise CertificationError(
            first.condition, "field = 'auto': no family certifies: "
            + "; ".join(f"{k}: {e}" for k, e in errors), face=first.face, point=first.point,
        )
    return dataclasses.replace(min(found)[2], requested_field="auto")
