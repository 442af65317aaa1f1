"""The fast field's design ladder: the rungs `certify` tries, fastest first, until (21) holds on a slab.

Every rung is a `FastField` (the same separable family: per axis a linear zone, a braking curve and a smooth cruise
saturation), so Dv̂ stays diagonal and every certified bound ((2), (3), (8), footnote 1, ε_v, ε_w, k > 2 max D_j) is
computed exactly as for the designed field. Rungs differ in their cruise speeds and braking decelerations only:

1. Two cruise allocations: ``design`` (`FastField.design`: cruise ∝ the area's extent from the goal, "equal
   crossing times") and ``balanced`` (`balanced_field`: the cruise speeds that minimise the geometric-mean ratio of
   a simple bang-coast-bang model to the lower bound over `rest_starts`; in a narrow corridor the cross axis then
   gets a usable speed instead of a few cm/s). Both keep ‖v_c‖_V = 1 before `certify` scales them to (3).
2. For each allocation, the braking variants ``braking x L``, ``braking y L``, ``braking L`` and ``isotropic
   braking L`` for L = `BRAKING_LENGTHS` × the area's largest x/y extent: the braking deceleration of x, y or both
   lowered to a_j ≤ v_c,j²/(2L), so the profile still rises over a length ≥ L instead of reaching cruise within
   millimetres (the isotropic variant also gives x and y one cruise speed and deceleration). A concave profile that
   is at cruise on both axes where a face meets them cannot point inward there (docs/control.md, "The fast
   field"); a longer rise restores the difference.
3. ``linear``: v̂ = −K e on all of 𝒫, one gain K for every axis (`linear_field`). On face i,
   l_iᵀv̂ = K l_iᵀ(x* − x) = K (β_i(x*) − β_i(x)) ≥ 0.9 K β_i(x*) > 0 on the slab (b ≤ β_i(x*)/10 by construction)
   for every convex polygon and every goal strictly inside it: this rung always satisfies (21), so the fast field
   certifies wherever the paper's field (or any other field) does.

Rungs 1–2 are tried in the order of `figure_of_merit` (smallest first; ``design`` is preferred unless another rung
is `DESIGN_PREFERENCE` better); rung 3 is the last resort.
`figure_of_merit` is also what `[controller] field = "auto"` compares between the families.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from minifab.control.bounds import lower_bound
from minifab.control.fast_field import BRAKE_SHARE, GAIN_FRACTION, FastField

__all__ = [
    "BALANCE_GRID", "BRAKING_LENGTHS", "DESIGN_PREFERENCE", "LINEAR_CRUISE_FACTOR", "SETTLE_SPEED", "SETTLE_TOLERANCES",
    "START_INSET", "balanced_field", "extent", "fast_rungs", "figure_of_merit", "linear_field", "rest_starts",
]

#: L / (the area's largest x/y extent from the goal) of the braking rungs.
BRAKING_LENGTHS = (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0, 2.0)
#: v_c / (K · extent) of the linear rung: (K m / v_c)⁴ ≤ 2⁻⁵⁶, so 1 + z⁴ rounds to 1 and f = K m exactly on 𝒫.
LINEAR_CRUISE_FACTOR = 2.0**14
#: The settle tolerances of `Trace.settled_at` (m, m, rad) and its speed tolerance, for `figure_of_merit`.
SETTLE_TOLERANCES = (1e-5, 1e-5, 1e-4)
SETTLE_SPEED = 1e-3
#: `rest_starts` lie this fraction of the way from the goal to the boundary.
START_INSET = 0.98
#: Grid points per angle of the cruise directions `balanced_field` searches.
BALANCE_GRID = 41
#: The ``design`` rung's figure of merit is divided by 1 + this before sorting: the field as it always was is kept
#: unless another rung promises a clear gain.
DESIGN_PREFERENCE = 0.05
#: Samples of each axis profile for `figure_of_merit`'s integrals (logarithmic in |e|).
_PROFILE_SAMPLES = 1500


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


def rest_starts(domain, goal) -> np.ndarray:
    """Representative starts at rest, as errors x₀ − x*: the polygon's vertices at θ_min, θ* and θ_max, its edge
    midpoints and the boundary points straight along ±x and ±y from the goal (at θ*), each `START_INSET` of the way
    from the goal.

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    goal : sequence of 3 float
        The goal x*, strictly inside 𝒫.

    Returns
    -------
    ndarray, shape (n, 3)
        The start errors.
    """
    g = np.asarray(goal, dtype=float)
    poly = np.asarray(domain.polygon, dtype=float) - g[:2]
    lo, hi = domain.theta[0] - g[2], domain.theta[1] - g[2]
    pts = [(p[0], p[1], th) for p in poly for th in (lo, 0.0, hi)]
    pts += [(0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]), 0.0) for p, q in zip(poly, np.roll(poly, -1, axis=0),
                                                                            strict=True)]
    normals = np.asarray(domain.normals, dtype=float)[: len(poly), :2]
    beta = np.asarray(domain.beta(g))[: len(poly)]
    for d in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
        rate = normals @ np.asarray(d)  # dβ_i/dt along d; faces with rate < 0 are approached
        hits = beta[rate < 0.0] / -rate[rate < 0.0]
        if len(hits):
            t = float(hits.min())
            pts.append((d[0] * t, d[1] * t, 0.0))
    return START_INSET * np.asarray(pts, dtype=float)


def _bounds(starts: np.ndarray, params) -> np.ndarray:
    zero = (0.0, 0.0, 0.0)
    return np.array([lower_bound(tuple(e), zero, zero, params) for e in starts])


def figure_of_merit(field, domain, params, starts=None) -> float:
    """Geometric-mean ratio of a settle-time estimate to the lower bound over `rest_starts` (smaller: faster).

    The estimate from rest at error e is max_j (τ_j(|e_j|) + |v̂_j(e_j)|/(2A_j)): τ_j(m) = ∫ dm'/|v̂_j(m')| along the
    axis profile from m down to the `Trace.settled_at` tolerances, plus the time lost accelerating to the field's
    speed at the envelope's axis limit A_j. It ignores the sharing of Υ between axes and the feedback transient, so
    it ranks fields on one area (the ladder's order, `field = "auto"`); it is not a settle time.

    Parameters
    ----------
    field : PaperField or FastField or DirectField
        A separable field (`velocity`, `goal`), or the direct field (`minifab.control.direct_bounds.direct_merit`).
    domain : ConvexDomain
        The area 𝒫.
    params : ControllerParams
        The envelope and velocity norm of the lower bound (`minifab.control.bounds.lower_bound`).
    starts : ndarray or None, optional
        Start errors, shape (n, 3) (None: `rest_starts`).

    Returns
    -------
    float
        exp(mean log(estimate / lower bound)).
    """
    starts = rest_starts(domain, field.goal) if starts is None else np.asarray(starts, dtype=float)
    if not getattr(field, "separable", True):  # the direct field: the same estimate along its straight rays
        from minifab.control.direct_bounds import direct_merit

        return direct_merit(field, starts, _bounds(starts, params), params, SETTLE_TOLERANCES)
    return _merit(field, np.abs(starts), _bounds(starts, params), params, extent(domain, field.goal))


def _merit(field, starts: np.ndarray, bounds: np.ndarray, params, ext: np.ndarray) -> float:
    """`figure_of_merit` with |start errors| and their lower bounds given."""
    keep = bounds > 0.0
    starts, bounds = starts[keep], bounds[keep]
    A = np.asarray(params.envelope.axis_limits(), dtype=float)
    total = np.zeros(len(starts))
    for j in range(3):
        m = np.geomspace(1e-9, max(float(ext[j]), float(starts[:, j].max()), 2e-9), _PROFILE_SAMPLES)
        X = np.tile(np.asarray(field.goal, dtype=float), (len(m), 1))
        X[:, j] += m
        f = np.abs(field.velocity(X)[:, j])
        settled = np.flatnonzero((m <= SETTLE_TOLERANCES[j]) & (f <= SETTLE_SPEED))
        first = int(settled[-1]) if len(settled) else 0
        y = m / np.maximum(f, 1e-300)
        steps = 0.5 * (y[1:] + y[:-1]) * np.diff(np.log(m))
        steps[:first] = 0.0
        tau = np.concatenate([[0.0], np.cumsum(steps)])
        t = np.interp(starts[:, j], m, tau) + np.interp(starts[:, j], m, f) / (2.0 * A[j])
        total = np.maximum(total, np.where(starts[:, j] > 0.0, t, 0.0))
    return float(np.exp(np.mean(np.log(np.maximum(total, 1e-12) / bounds))))


def _braking(cruise: np.ndarray, params) -> np.ndarray:
    """`FastField.design`'s decelerations: ∝ cruise, all axes at once at Υ = `BRAKE_SHARE`, capped per axis."""
    A = np.asarray(params.envelope.axis_limits())
    worst = max(params.envelope.upsilon(np.array(s) * cruise) for s in itertools.product((1, -1), repeat=3))
    return np.minimum(BRAKE_SHARE * cruise / worst, BRAKE_SHARE * A)


def balanced_field(designed: FastField, domain, params) -> FastField:
    """`FastField.design` with the cruise speeds re-allocated to minimise the geometric-mean ratio over
    `rest_starts` of a bang-coast-bang model (accelerate at A_j, cruise at 0.95 v_c,j, brake at a_j, 14 ms tail)
    to the lower bound, over a `BALANCE_GRID`² grid of directions with ‖v_c‖_V = 1 (each capped like the design's).

    Parameters
    ----------
    designed : FastField
        `FastField.design` for the area (its goal and gain are kept).
    domain : ConvexDomain
        The area 𝒫.
    params : ControllerParams
        The envelope, the velocity norm V and the cruise caps V*.

    Returns
    -------
    FastField
        The re-allocated field (unscaled).
    """
    V = np.asarray(params.velocity_norm, dtype=float)
    cap = np.minimum(np.asarray(params.vstar, dtype=float), 1.0 / np.sqrt(V))
    A = np.asarray(params.envelope.axis_limits(), dtype=float)
    starts = rest_starts(domain, designed.goal)
    bounds = _bounds(starts, params)
    keep = bounds > 0.0
    m, bounds = np.abs(starts[keep]), bounds[keep]
    angles = np.linspace(0.0, 0.5 * math.pi, BALANCE_GRID + 2)[1:-1]
    phi, psi = (g.ravel() for g in np.meshgrid(angles, angles, indexing="ij"))
    c = np.column_stack([np.cos(phi) * np.cos(psi), np.sin(phi) * np.cos(psi), np.sin(psi)]) / np.sqrt(V)
    c = np.minimum(c, cap)  # (g, 3)
    signs = np.array(list(itertools.product((1, -1), repeat=3)), dtype=float)  # (8, 3)
    worst = np.max((c[:, None, :] * signs[None]) @ np.asarray(params.envelope.q, dtype=float).T, axis=(1, 2))
    a = np.minimum(BRAKE_SHARE * c / worst[:, None], BRAKE_SHARE * A)  # `_braking`, per grid point
    v = (0.95 * c)[:, None, :]
    a = a[:, None, :]
    full = v * v / (2.0 * A) + v * v / (2.0 * a)
    peak = np.sqrt(2.0 * m[None] * A * a / (A + a))
    t = np.where(m[None] >= full, m[None] / v + v / (2.0 * A) + v / (2.0 * a), peak / A + peak / a)
    t = np.where(m[None] > 0.0, t + 0.014, 0.0).max(axis=2)  # (g, n)
    score = np.mean(np.log(np.maximum(t, 1e-12) / bounds[None]), axis=1)
    best_c = c[int(np.argmin(score))]
    return FastField(designed.goal, tuple(best_c), tuple(_braking(best_c, params)), designed.gain)


def fast_rungs(designed: FastField, domain, params) -> list[tuple[str, FastField]]:
    """Rungs 1–2 of the module doc, smallest `figure_of_merit` first (``design``'s divided by 1 +
    `DESIGN_PREFERENCE`; ties: ``design`` before ``balanced``, each before its braking variants, shorter L first).

    Parameters
    ----------
    designed : FastField
        `FastField.design` for the area (unscaled).
    domain : ConvexDomain
        The area 𝒫, whose extent sets the braking lengths.
    params : ControllerParams
        The controller parameters (envelope, V, V*).

    Returns
    -------
    list of (str, FastField, FastField)
        (label, unscaled field, its allocation's base) per rung, before ``linear``. The base has the rung's cruise
        speeds and decelerations at least as high, so its speed is at least the rung's everywhere (b(m) grows with
        a): a scale that fits the base to (3) fits the rung.
    """
    size = float(extent(domain, designed.goal)[:2].max())
    starts = rest_starts(domain, designed.goal)
    bounds, ext = _bounds(starts, params), extent(domain, designed.goal)
    rungs, seen = [], set()
    for name, base in (("design", designed), ("balanced", balanced_field(designed, domain, params))):
        vc = np.asarray(base.vstar, dtype=float)
        acc = np.asarray(base.accel, dtype=float)
        iso_vc, iso_acc = vc.copy(), acc.copy()
        iso_vc[:2] = math.sqrt(0.5 * (vc[0] ** 2 + vc[1] ** 2))  # one x/y cruise speed, the same ‖·‖ budget
        iso_acc[:2] = acc[:2].min()
        iso_base = FastField(designed.goal, tuple(iso_vc), tuple(iso_acc), designed.gain)
        candidates = [(name, base, base)]
        for fraction in BRAKING_LENGTHS:
            length = fraction * size
            for label, cruise, accel, axes in (("braking x", vc, acc, (0,)), ("braking y", vc, acc, (1,)),
                                               ("braking", vc, acc, (0, 1)),
                                               ("isotropic braking", iso_vc, iso_acc, (0, 1))):
                a = accel.copy()
                for j in axes:
                    a[j] = min(accel[j], cruise[j] ** 2 / (2.0 * length))
                prefix = "" if name == "design" else f"{name}, "
                candidates.append((f"{prefix}{label} {length:.4g} m",
                                   FastField(designed.goal, tuple(cruise), tuple(a), designed.gain),
                                   iso_base if cruise is iso_vc else base))
        for label, field, origin in candidates:
            key = (field.vstar, field.accel)
            if key not in seen:  # a lowered deceleration above the original one changes nothing
                seen.add(key)
                merit = _merit(field, np.abs(starts), bounds, params, ext)
                rungs.append((merit / (1.0 + DESIGN_PREFERENCE) if label == "design" else merit, len(rungs), label,
                              field, origin))
    rungs.sort(key=lambda r: r[:2])
    return [(label, field, origin) for _, _, label, field, origin in rungs]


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
