"""The fast field's design ladder: the rungs `certify` tries, in order, until (21) holds on a slab.

Every rung is a `FastField` (the same separable family: per axis a linear zone, a braking curve and a smooth cruise
saturation), so Dv̂ stays diagonal and every certified bound ((2), (3), (8), footnote 1, ε_v, ε_w, k > 2 max D_j) is
computed exactly as for the designed field. Only the shape of the x and y profiles changes from rung to rung:

1. ``design``: `FastField.design` unchanged (the field as it always was).
2. ``braking x L``, ``braking y L``, ``braking L`` and ``isotropic braking L`` for L = `BRAKING_LENGTHS` × the
   area's extent: the braking deceleration of x, y or both lowered to a_j ≤ v_c,j²/(2L), so the profile still rises
   over a length ≥ L instead of reaching cruise within millimetres; the isotropic variant also gives x and y the same
   cruise speed and deceleration. They are tried fastest first (`settle_estimate`).
   A concave profile that is already at cruise where a face's favourable and unfavourable axes meet cannot point
   inward there (docs/control.md, "The fast field"); a longer rise restores the difference.
3. ``linear``: v̂ = −K e on all of 𝒫 with one gain K for every axis (`linear_field`). Its inward component on
   face i is l_iᵀv̂ = K l_iᵀ(x* − x) = K (β_i(x*) − β_i(x)) ≥ 0.9 K β_i(x*) > 0 on the slab (b ≤ β_i(x*)/10 by
   construction), for every convex polygon and every goal strictly inside it: this rung always satisfies (21), so the
   fast field certifies wherever the paper's field (or any other field) does.

`settle_estimate` gives the figure `[controller] field = "auto"` compares: the time the slowest axis takes along its
own profile from the farthest point of 𝒫 to the settle tolerances.
"""

from __future__ import annotations

import math

import numpy as np

from minifab.control.fast_field import GAIN_FRACTION, FastField

__all__ = ["BRAKING_LENGTHS", "LINEAR_CRUISE_FACTOR", "SETTLE_SPEED", "SETTLE_TOLERANCES", "extent",
           "fast_rungs", "linear_field", "settle_estimate"]

#: L / (the area's largest x/y extent from the goal) of the braking rungs, tried in this order.
BRAKING_LENGTHS = (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0, 2.0)
#: v_c / (K · extent) of the linear rung: (K m / v_c)⁴ ≤ 2⁻⁵⁶, so 1 + z⁴ rounds to 1 and f = K m exactly on 𝒫.
LINEAR_CRUISE_FACTOR = 2.0**14
#: The settle tolerances of `Trace.settled_at` (m, m, rad) and its speed tolerance, for `settle_estimate`.
SETTLE_TOLERANCES = (1e-5, 1e-5, 1e-4)
SETTLE_SPEED = 1e-3


def extent(domain, goal) -> np.ndarray:
    """max |x_j − x*_j| over 𝒫 per axis (over its bounding box, which has the same per-axis extremes).

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    goal : sequence of 3 float
        The goal x*.

    Returns
    -------
    ndarray, shape (3,)
        The largest error per axis.
    """
    poly = np.asarray(domain.polygon, dtype=float)
    lo = np.array([poly[:, 0].min(), poly[:, 1].min(), domain.theta[0]])
    hi = np.array([poly[:, 0].max(), poly[:, 1].max(), domain.theta[1]])
    g = np.asarray(goal, dtype=float)
    return np.maximum(np.abs(hi - g), np.abs(g - lo))


def fast_rungs(designed: FastField, domain) -> list[tuple[str, FastField]]:
    """The braking rungs (step 2 of the module doc) derived from the designed field, fastest first.

    For every L in `BRAKING_LENGTHS` × the area's largest x/y extent: the braking deceleration lowered to
    a_j ≤ v_c,j²/(2L) on x alone, on y alone, on both, and on both with isotropic x/y profiles. They are ordered by
    `settle_estimate` (ties: in that order), so the first rung on which (21) holds is the fastest found.

    Parameters
    ----------
    designed : FastField
        `FastField.design` for the area (unscaled), rung 1.
    domain : ConvexDomain
        The area 𝒫, whose extent sets the braking lengths.

    Returns
    -------
    list of (str, FastField)
        (label, unscaled field) per rung, after ``design`` and before ``linear``.
    """
    size = float(extent(domain, designed.goal)[:2].max())
    vc = np.asarray(designed.vstar, dtype=float)
    acc = np.asarray(designed.accel, dtype=float)
    # isotropic x/y: the same ‖·‖ budget split evenly, the smaller deceleration for both
    iso_vc = vc.copy()
    iso_vc[:2] = math.sqrt(0.5 * (vc[0] ** 2 + vc[1] ** 2))
    iso_acc = acc.copy()
    iso_acc[:2] = acc[:2].min()
    variants = (("braking x", vc, acc, (0,)), ("braking y", vc, acc, (1,)), ("braking", vc, acc, (0, 1)),
                ("isotropic braking", iso_vc, iso_acc, (0, 1)))
    rungs = []
    for fraction in BRAKING_LENGTHS:
        length = fraction * size
        for label, cruise, accel, axes in variants:
            a = accel.copy()
            for j in axes:
                a[j] = min(accel[j], cruise[j] ** 2 / (2.0 * length))
            field = FastField(designed.goal, tuple(cruise), tuple(a), designed.gain)
            rungs.append((settle_estimate(field, domain), len(rungs), f"{label} {length:.4g} m", field))
    rungs.sort(key=lambda r: r[:2])
    return [(label, field) for _, _, label, field in rungs]


def linear_field(goal, params, domain, speed_margin: float) -> FastField:
    """The last rung: v̂ = −K e exactly on 𝒫, one gain K for every axis, sup_𝒫 ‖v̂‖_V < `speed_margin`.

    K = min(`GAIN_FRACTION` k, ρ/R) with R = max_𝒫 ‖x − x*‖_V (at a vertex of the polygon and the farther θ bound,
    ‖·‖_V² being convex and separable), shrunk by 10⁻⁹; the linear zone e₀ = a/K² covers the extent of every axis and
    the cruise speeds are `LINEAR_CRUISE_FACTOR` · K · extent, out of reach on 𝒫 (the saturation is exactly 1 in
    floating point there).

    Parameters
    ----------
    goal : sequence of 3 float
        The goal x*.
    params : ControllerParams
        The velocity norm V and the gain k.
    domain : ConvexDomain
        The area 𝒫.
    speed_margin : float
        ρ of (3): the bound on sup_𝒫 ‖v̂‖_V.

    Returns
    -------
    FastField
        The linear field (no speed scaling needed).
    """
    g = np.asarray(goal, dtype=float)
    V = np.asarray(params.velocity_norm, dtype=float)
    poly = np.asarray(domain.polygon, dtype=float) - g[:2]
    r2_xy = float(np.max(V[0] * poly[:, 0] ** 2 + V[1] * poly[:, 1] ** 2))
    r2_th = float(V[2] * max(domain.theta[1] - g[2], g[2] - domain.theta[0]) ** 2)
    gain = min(GAIN_FRACTION * params.k, speed_margin / math.sqrt(r2_xy + r2_th) * (1.0 - 1e-9))
    ext = np.maximum(extent(domain, g), 1e-12)
    accel = tuple(gain * gain * e * (1.0 + 1e-9) for e in ext)
    cruise = tuple(LINEAR_CRUISE_FACTOR * gain * e for e in ext)
    return FastField(tuple(g), cruise, accel, (gain, gain, gain))


def settle_estimate(field, domain) -> float:
    """Time the slowest axis takes along its own profile, ∫ dm / |v̂_j|, from the farthest point of 𝒫 to settling.

    Per axis j, from m = extent_j down to m* = min(tolerance_j, the error where |v̂_j| = `SETTLE_SPEED`) — the
    `Trace.settled_at` tolerances — integrated on a logarithmic grid. It ignores acceleration limits and the other
    axes, so it is a figure of merit for comparing fields on one area (`field = "auto"`), not a settle time.

    Parameters
    ----------
    field : PaperField or FastField
        A certified separable field (`velocity`, `goal`).
    domain : ConvexDomain
        The area 𝒫.

    Returns
    -------
    float
        The estimate (s), the largest over the axes.
    """
    ext = extent(domain, field.goal)
    worst = 0.0
    for j in range(3):
        m = np.geomspace(1e-9, max(float(ext[j]), 2e-9), 3000)
        X = np.tile(np.asarray(field.goal, dtype=float), (len(m), 1))
        X[:, j] += m
        f = np.abs(field.velocity(X)[:, j])
        settled = np.flatnonzero((m <= SETTLE_TOLERANCES[j]) & (f <= SETTLE_SPEED))
        start = int(settled[-1]) if len(settled) else 0
        y = m[start:] / np.maximum(f[start:], 1e-300)
        logm = np.log(m[start:])
        worst = max(worst, float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(logm))))
    return worst
