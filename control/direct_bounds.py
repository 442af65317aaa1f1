"""The direct field's design and its certified bounds, each exact or a proven upper/lower bound (docs/control.md,
"The direct field").

`design_direct` fits the field to the area: P = V, K = `GAIN_FRACTION`·k / `kantorovich`(P) (so k > 2‖Dv̂‖₂),
a = `BRAKE_SHARE` / Υ_max (so U₁ ≤ `BRAKE_SHARE`), and the cruise speed that puts φ(r_max) exactly at the speed
margin ρ (r_max = max_𝒫 ‖x − x*‖_P, at a vertex: ‖·‖_P is convex and 𝒫 a polytope). `direct_bounds` gives the
numbers `minifab.control.certify` checks: sup ‖v̂‖_V = φ(r_max) (φ increasing), U₁ ≤ a Υ_max, sup ‖v̂‖ ≤
φ(r_max)/√(min P), (21) on the slab b = b₀ with l_iᵀv̂ = h(β_i(x*) − β_i(x)) ≥ h(r_max)(β_i(x*) − b) (h = φ/r
decreasing), and the clearance factor c = √(max P)·max_i ‖l_i‖_(P⁻¹) by which λ_w is divided (the comparison
trajectory is contracting in ‖·‖_P, not in ‖·‖). `direct_merit` ranks it against the separable rungs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from minifab.control.direct_field import SHARPNESS, DirectField

__all__ = [
    "BRAKE_SHARE", "GAIN_FRACTION", "SPEED_MARGIN", "DirectBounds", "design_direct", "direct_bounds", "direct_merit",
    "farthest_vertex", "upsilon_max",
]

#: U₁ of the direct field: the braking deceleration uses this share of Υ in the direction hardest to brake (the
#: separable field's 0.8 shared the envelope between the axes' independent braking; here one line brakes).
BRAKE_SHARE = 0.9
#: ρ of (3) for the direct field when the caller gives none: with its ε_w, r_v ≈ 2.6 mm/s, (3) on 𝒩_v ∪ 𝒩_w
#: (ρ + 2√(max V)·max(ε_w, r_v) ≤ 1) holds with room; certify checks it.
SPEED_MARGIN = 0.98
#: Λ = GAIN_FRACTION · k: the 𝒩_v invariance condition k > Λ with a margin (the separable field needs k > 2D).
GAIN_FRACTION = 0.8


def upsilon_max(params) -> float:
    """Υ_max = max over ‖ê‖_P = 1 of Υ(ê) = max_i ‖P^(−1/2) q_i‖ (P = V).

    Parameters
    ----------
    params : ControllerParams
        The envelope and the velocity norm V.

    Returns
    -------
    float
        Υ_max.
    """
    q = np.asarray(params.envelope.q, dtype=float)
    return float(np.max(np.linalg.norm(q / np.sqrt(np.asarray(params.velocity_norm, dtype=float)), axis=1)))


def farthest_vertex(domain, goal, metric) -> tuple[float, tuple[float, float, float]]:
    """r_max = max over 𝒫 of ‖x − x*‖_P (at a vertex of the polygon × θ range) and that vertex.

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    goal : sequence of 3 float
        The goal x*.
    metric : sequence of 3 float
        The diagonal of P.

    Returns
    -------
    tuple of (float, tuple of 3 float)
        r_max and the vertex where it is reached.
    """
    X = np.array([[*p, t] for p in domain.polygon for t in domain.theta], dtype=float)
    r = np.sqrt(np.sum(np.asarray(metric) * (X - np.asarray(goal, dtype=float)) ** 2, axis=1))
    i = int(np.argmax(r))
    return float(r[i]), tuple(float(c) for c in X[i])


def design_direct(goal, params, domain, speed_margin: float) -> DirectField:
    """The direct field for the area, with sup_𝒫 ‖v̂‖_V ≤ min(ρ, min_j V*_j √V_j) (the caps V* bound each axis).

    Parameters
    ----------
    goal : sequence of 3 float
        The goal x*.
    params : ControllerParams
        Envelope, V, k and the cruise caps V*.
    domain : ConvexDomain
        The area 𝒫.
    speed_margin : float
        ρ of (3).

    Returns
    -------
    DirectField
        The field (no further scaling needed).
    """
    metric = tuple(float(c) for c in params.velocity_norm)
    accel = BRAKE_SHARE / upsilon_max(params)
    rho = min(speed_margin, min(c * math.sqrt(p) for c, p in zip(params.vstar, metric, strict=True)))
    r_max, _ = farthest_vertex(domain, goal, metric)
    goal = tuple(float(c) for c in goal)
    # K so that Λ = `max_dissipation` ≈ GAIN_FRACTION·k: Λ/K depends on K only through the saturation (negligible)
    gain = GAIN_FRACTION * params.k
    for _ in range(2):
        trial = DirectField(goal, 2.0**14 * max(rho, gain * r_max), accel, gain, metric, r_max)
        gain *= GAIN_FRACTION * params.k / trial.max_dissipation() * (1.0 - 1e-6)  # Λ ≤ GAIN_FRACTION·k
    e0 = accel / (gain * gain)
    b_max = gain * r_max if r_max <= e0 else math.sqrt(2.0 * accel * (r_max - 0.5 * e0))
    n = SHARPNESS
    if b_max * (1.0 - 1e-9) <= rho:  # never reaches ρ: a saturation out of reach (f ≤ b ≤ ρ)
        cruise = 2.0**14 * max(b_max, rho)
    else:  # f(b_max) = ρ: 1 + (b/c)ⁿ = (b/ρ)ⁿ
        cruise = b_max / ((b_max / rho) ** n - 1.0) ** (1.0 / n)
    field = DirectField(goal, cruise, accel, gain, metric, r_max)
    while field.profile(r_max)[0] > rho:  # rounding: shrink until the sup meets ρ in floating point
        field = DirectField(goal, field.cruise * (1.0 - 1e-12), accel, gain, metric, r_max)
    return field


@dataclass(frozen=True)
class DirectBounds:
    """The certified numbers of a direct field on an area (module doc).

    Parameters
    ----------
    speed : float
        sup_𝒫 ‖v̂‖_V = φ(r_max).
    speed_point : tuple of 3 float
        The vertex where it is reached.
    feedforward : float
        U₁ ≤ a Υ_max, an upper bound of sup Υ(Dv̂ v̂).
    euclidean_speed : float
        An upper bound of sup_𝒫 ‖v̂‖.
    slab : float
        b of (21).
    inward : float
        A lower bound of l_iᵀv̂ over every face's slab.
    inward_face : int
        The face with the smallest β_i(x*) (where the bound is reached).
    clearance_factor : float
        c = √(max P)·max_i ‖l_i‖_(P⁻¹).
    """

    speed: float
    speed_point: tuple[float, float, float]
    feedforward: float
    euclidean_speed: float
    slab: float
    inward: float
    inward_face: int
    clearance_factor: float


def direct_bounds(domain, field: DirectField, params) -> DirectBounds:
    """The bounds `minifab.control.certify` checks for a direct field (module doc).

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫 (the goal strictly inside).
    field : DirectField
        The field.
    params : ControllerParams
        The envelope and V.

    Returns
    -------
    DirectBounds
        The bounds.
    """
    P = np.asarray(field.metric)
    r_max, point = farthest_vertex(domain, field.goal, P)
    phi, _, h = field.profile(r_max)
    size = min(domain.inradius_xy(), (domain.theta[1] - domain.theta[0]) / 2)
    margin = domain.margin(field.goal)
    slab = 0.1 * min(size, margin)
    beta_goal = np.asarray(domain.beta(field.goal), dtype=float)
    face = int(np.argmin(beta_goal))
    L = np.asarray(domain.normals, dtype=float)
    factor = math.sqrt(P.max()) * float(np.sqrt(np.sum(L * L / P, axis=1)).max())
    return DirectBounds(
        speed=phi, speed_point=point, feedforward=field.max_feedforward_factor() * upsilon_max(params),
        euclidean_speed=phi / math.sqrt(P.min()), slab=slab, inward=h * (float(beta_goal[face]) - slab),
        inward_face=face, clearance_factor=factor,
    )


def direct_merit(field: DirectField, starts: np.ndarray, bounds: np.ndarray, params, tolerances) -> float:
    """`minifab.control.fast_ladder.figure_of_merit` for the direct field: from rest at error e (ray ê = e/r), the
    time ∫dr/φ from r down to the first r at which every |r ê_j| is within its settle tolerance, plus φ(r)/(2A(ê))
    with A(ê) = 1/Υ(ê) the envelope's acceleration along the ray (in ‖·‖_P per s²); geometric mean over the starts
    of its ratio to the lower bound.

    Parameters
    ----------
    field : DirectField
        The field.
    starts : ndarray, shape (n, 3)
        Start errors x₀ − x*.
    bounds : ndarray, shape (n,)
        Their lower bounds (`minifab.control.bounds.lower_bound`).
    params : ControllerParams
        The envelope.
    tolerances : sequence of 3 float
        The settle tolerances per axis.

    Returns
    -------
    float
        exp(mean log(estimate / lower bound)) over the starts with a positive bound.
    """
    keep = bounds > 0.0
    starts, bounds = np.asarray(starts, dtype=float)[keep], np.asarray(bounds, dtype=float)[keep]
    P = np.asarray(field.metric)
    r = np.sqrt(np.sum(P * starts * starts, axis=1))
    grid = np.geomspace(1e-9, max(float(r.max()), 2e-9), 1500)
    phi = np.array([field.profile(float(m))[0] for m in grid])
    steps = 0.5 * (grid[1:] / phi[1:] + grid[:-1] / phi[:-1]) * np.diff(np.log(grid))
    tau = np.concatenate([[0.0], np.cumsum(steps)])
    q = np.asarray(params.envelope.q, dtype=float)
    total = []
    for e, m in zip(starts, r, strict=True):
        unit = e / m
        with np.errstate(divide="ignore"):
            r_tol = float(np.min(np.where(np.abs(unit) > 0, np.asarray(tolerances) / np.abs(unit), np.inf)))
        t = float(np.interp(m, grid, tau) - np.interp(min(r_tol, m), grid, tau))
        t += field.profile(float(m))[0] * float(np.max(q @ unit)) / 2.0
        total.append(max(t, 1e-12))
    return float(np.exp(np.mean(np.log(np.asarray(total) / bounds))))
