"""Review R17 of issue #17: an independent attempt to break the direct field's certificate.

Each bound `certify` claims for the direct field (control/direct_field.py, control/direct_bounds.py) is checked
against what it is meant to imply, not against the code's own samples: the exact ‖Dv̂‖₂ and λ_max(−sym Dv̂) at
adversarial points (the Kantorovich-worst directions, the knees of φ); d/dt ½‖d‖² on the boundary of 𝒩_v (12)
with the controller's own command; Υ(u), σ and the decay rate of ‖w‖ on 𝒩_w (13); (21) and the P-monotonicity
behind the clearance argument; and closed-loop runs of the certified hybrid controller on the ideal plant (1) from
starts at the edges of Φ_V's domain (‖d‖ → r_v, ‖w‖ → min(ε_w, λ_w β), w aimed at the nearest face) and from
random starts, over random convex polygons, acute triangles and narrow corridors. A strict xfail records what the
continuous-time certificate does not cover under a zero-order hold at 10 kHz; two former strict xfails (a join at
rest on a face, starts accepted as "j" beside acute corners) are fixed by activating Φ_J only where `join_accepts`.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.control.certify import certify
from minifab.control.direct_field import DirectField
from minifab.control.domain import ConvexDomain
from minifab.control.errors import StartError
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams
from minifab.control.simulate import simulate

from .strategies import areas

FAST = ControllerParams(field="fast")
BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
REL = 1e-9  # relative slack for floating point in the inequalities below
REVIEW = settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))


# --- areas ---------------------------------------------------------------------------------------------------------
@st.composite
def acute_triangles(draw):
    """A triangle with an apex of 6°–40°, sides 0.08–0.4 m, any rotation; the goal anywhere with margin ≥ 1 mm."""
    apex = math.radians(draw(st.floats(6.0, 40.0)))
    a, b = draw(st.floats(0.08, 0.4)), draw(st.floats(0.08, 0.4))
    rot = draw(st.floats(0.0, 2 * math.pi))
    pts = np.array([[0.0, 0.0], [a, 0.0], [b * math.cos(apex), b * math.sin(apex)]])
    rotation = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
    return _with_goal(draw, (pts @ rotation.T).tolist())


@st.composite
def corridors(draw):
    """A rotated corridor 0.2–0.6 m long and 2–6 cm wide, the goal anywhere in it (often near one end)."""
    length, width, rot = draw(st.floats(0.2, 0.6)), draw(st.floats(0.02, 0.06)), draw(st.floats(0.0, math.pi))
    rotation = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
    pts = np.array([[0.0, 0.0], [length, 0.0], [length, width], [0.0, width]]) @ rotation.T
    return _with_goal(draw, pts.tolist())


def _with_goal(draw, polygon):
    half = draw(st.floats(0.003, 0.03))
    offset = draw(st.floats(-0.01, 0.01))
    domain = ConvexDomain.from_polygon(polygon, (offset - half, offset + half))
    weights = np.array([draw(st.floats(0.01, 1.0)) for _ in polygon]) ** 3  # cubed: goals near vertices too
    xy = (weights / weights.sum()) @ np.asarray(polygon)
    goal = (float(xy[0]), float(xy[1]), offset + draw(st.floats(-0.8, 0.8)) * half)
    if domain.margin(goal) < 1e-3:
        c = domain.shapely_polygon().representative_point()
        goal = (c.x, c.y, offset)
    return domain, goal


review_areas = st.one_of(areas(), acute_triangles(), corridors())


# --- helpers -------------------------------------------------------------------------------------------------------
def metric_of(cert) -> np.ndarray:
    return np.asarray(cert.params.velocity_norm, dtype=float)


def radius(field: DirectField, x) -> float:
    e = np.asarray(x, dtype=float) - np.asarray(field.goal)
    return float(math.sqrt(np.sum(np.asarray(field.metric) * e * e)))


def upsilon(cert, u) -> float:
    return float(np.max(np.asarray(cert.params.envelope.q) @ np.asarray(u, dtype=float)))


def clearance_factor(cert) -> float:
    """c = √(max P)·max_i ‖l_i‖_(P⁻¹), computed here from the domain (the P-metric clearance argument)."""
    P = metric_of(cert)
    L = np.asarray(cert.domain.normals, dtype=float)
    return math.sqrt(P.max()) * float(np.sqrt(np.sum(L * L / P, axis=1)).max())


def probe_points(cert, rng, n: int) -> np.ndarray:
    """n points of 𝒫: near the goal (log-uniform radii down to 1e-9, the linear zone and the knees), towards every
    vertex (the far end of φ), and uniform."""
    domain, goal = cert.domain, np.asarray(cert.goal)
    verts = domain.vertices3()
    out = []
    while len(out) < n:
        pick = rng.integers(3)
        if pick == 0:
            d = rng.normal(size=3)
            x = goal + d / np.linalg.norm(d) * math.exp(rng.uniform(math.log(1e-9), math.log(0.05)))
        elif pick == 1:
            x = goal + (1.0 - math.exp(rng.uniform(math.log(1e-4), 0.0))) * (verts[rng.integers(len(verts))] - goal)
        else:
            minx, miny, maxx, maxy = domain.shapely_polygon().bounds
            x = np.array([rng.uniform(minx, maxx), rng.uniform(miny, maxy), rng.uniform(*domain.theta)])
        if domain.margin(x) >= 0.0:
            out.append(x)
    return np.asarray(out)


def edge_start(cert, rng, kind: str):
    """A start inside Φ_V's domain at its edge: kind "nv": ẋ = v̂ + d with ‖d‖ → r_v, d along Vv̂ (fastest in ‖·‖_V),
    the outward normal of the nearest face, or at random; kind "nw": ζ ∈ [0, 1], w ⊥ v̂ aimed at the nearest face
    with ‖w‖ → min(ε_w, λ_w·min β). Returns (x, ẋ) or None if no such start was found."""
    f, domain, goal = cert.field, cert.domain, np.asarray(cert.goal)
    verts = domain.vertices3()
    lam, r_v = cert.clearance_rate, math.sqrt(2.0 * cert.eps_v)
    probe = HybridController(cert)
    for _ in range(200):
        s = math.exp(rng.uniform(math.log(1e-3), math.log(0.6)))
        x = goal + (1.0 - s) * (verts[rng.integers(len(verts))] - goal)
        betas = domain.beta(x)
        face = int(np.argmin(betas))
        if betas[face] <= 0.0:
            continue
        vh = f.velocity(x)
        nn = float(vh @ vh)
        outward = -np.asarray(domain.normals[face], dtype=float)
        if kind == "nv":
            d = [metric_of(cert) * vh, outward, rng.normal(size=3)][rng.integers(3)]
            d = 0.999 * r_v * d / np.linalg.norm(d)
            w = d - (d @ vh) / nn * vh
            if np.linalg.norm(w) > lam * betas[face]:
                d *= 0.999 * lam * betas[face] / np.linalg.norm(w)
            v = vh + d
        else:
            w = outward - (outward @ vh) / nn * vh
            if np.linalg.norm(w) < 1e-9:
                continue
            zeta = float(rng.choice([0.0, 1.0, rng.uniform(0.0, 1.0)]))
            v = zeta * vh + 0.999 * min(cert.eps_w, lam * betas[face]) * w / np.linalg.norm(w)
        x, v = tuple(map(float, x)), tuple(map(float, v))
        if probe.classify(x, v) in ("v", "vw"):
            return x, v
    return None


def run(cert, x0, v0, dt: float, duration: float = 3.0):
    """The certified hybrid controller (with its control period's dead-beat caps) on ẍ = u, until settled."""
    controller = HybridController(cert, control_period=dt)
    g = cert.goal

    def settled(x, v):
        return (abs(x[0] - g[0]) <= 1e-5 and abs(x[1] - g[1]) <= 1e-5 and abs(x[2] - g[2]) <= 1e-4
                and v[0] * v[0] + v[1] * v[1] + v[2] * v[2] <= 1e-6)

    return controller, simulate(controller, x0, v0, duration, dt, stop=settled)


def assert_safe_and_settled(cert, controller, trace, label):
    """(2) without the saturation guard, (3), (5) and settling, for one run."""
    assert controller.saturations == 0, f"{label}: the final saturation guard fired (Υ(u) > 1 was computed)"
    assert trace.upsilon.max() <= 1.0 + REL, f"{label}: Υ(u) = {trace.upsilon.max()}"
    assert trace.velocity_norms(cert.params.velocity_norm).max() <= 1.0 + REL, f"{label}: ‖ẋ‖_V > 1"
    assert trace.boundary_margins(cert.domain).min() >= -1e-12, f"{label}: left the area"
    assert trace.settled_at(cert.goal) is not None, f"{label}: did not settle in {trace.t[-1]:.2f} s"


# --- the certified constants against the exact quantities ----------------------------------------------------------
@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.sampled_from([(1.0, 1.0, 4.0), (1.0, 1.0, 16.0), (1.0, 2.0, 4.0), (3.0, 1.0, 0.5), (1.0, 1.0, 100.0)]),
       st.floats(250.0, 2500.0), st.integers(0, 2**31))
def test_slope_and_dissipation_bounds_cover_the_worst_directions(metric, k, seed):
    """D ≥ ‖Dv̂‖₂ and Λ ≥ λ_max(−sym Dv̂) (Euclidean: 𝒩_v of (12) is Euclidean) at the Kantorovich-worst direction
    (equal P-weight on the extreme eigenvalues), at the knee e₀ of φ, between grid nodes, and at random; k > Λ;
    φφ′ ≤ a (footnote 1's U₁ = aΥ_max); Dv̂v̂ = −φ′v̂; PDv̂ symmetric with PDv̂ ≼ −φ′P (the P-monotonicity)."""
    params = ControllerParams(field="fast", velocity_norm=metric, k=k)
    cert = certify(BOX, (0.01, -0.02, 0.003), params)
    f = cert.field
    assert isinstance(f, DirectField) and cert.design == "direct"
    D, lam = f.max_slope_norm(), f.max_dissipation()
    assert k > lam
    P = np.asarray(metric)
    rng = np.random.default_rng(seed)
    worst = np.zeros(3)
    worst[int(np.argmin(P))], worst[int(np.argmax(P))] = 1.0 / math.sqrt(P.min()), 1.0 / math.sqrt(P.max())
    e0 = f.accel / f.gain**2
    radii = np.concatenate([np.geomspace(1e-10, f.radius, 600), e0 * np.array([1 - 1e-9, 1.0, 1 + 1e-9]),
                            rng.uniform(0.0, f.radius, 200)])
    directions = np.array([worst, worst * np.array([1.0, -1.0, -1.0]), *rng.normal(size=(6, 3))])
    units = directions / np.sqrt(np.sum(P * directions * directions, axis=1))[:, None]
    X = np.asarray(f.goal) + (units[:, None, :] * radii[None, :, None]).reshape(-1, 3)
    # Dv̂ column by column, and one central difference per direction (the Jacobian is the derivative)
    J = np.stack([f.jacobian_product(X, np.broadcast_to(col, X.shape)) for col in np.eye(3)], axis=-1)
    for unit in units:
        x = np.asarray(f.goal) + 0.3 * f.radius * unit
        step = 1e-7 * f.radius
        numeric = np.column_stack([(f.velocity(x + step * c) - f.velocity(x - step * c)) / (2 * step)
                                   for c in np.eye(3)])
        assert np.allclose(f.jacobian(x), numeric, rtol=1e-5, atol=1e-6 * f.gain)
    assert np.linalg.norm(J, 2, axis=(1, 2)).max() <= D * (1 + REL)
    assert np.linalg.eigvalsh(-(J + np.swapaxes(J, 1, 2)) / 2).max() <= lam * (1 + REL)
    phi, dphi, h = (np.array(c) for c in zip(*[f.profile(float(radius(f, x))) for x in X], strict=True))
    assert np.all(dphi >= 0.0) and np.all(dphi <= h * (1 + REL)) and np.all(phi * dphi <= f.accel * (1 + REL))
    vh = f.velocity(X)
    assert np.allclose(np.einsum("nij,nj->ni", J, vh), -dphi[:, None] * vh, rtol=1e-9, atol=1e-15)
    PJ = P[None, :, None] * J
    assert np.allclose(PJ, np.swapaxes(PJ, 1, 2), rtol=1e-9, atol=1e-9 * f.gain)
    assert np.linalg.eigvalsh(PJ + dphi[:, None, None] * np.diag(P)[None]).max() <= 1e-9 * f.gain


@REVIEW
@given(review_areas, st.integers(0, 2**31))
def test_velocity_neighbourhood_boundary_and_feedforward(case, seed):
    """On ∂𝒩_v (‖d‖ = r_v, every ζ incl. ζ < 0 and ζ > 1): the controller's σ = 1, Υ(u) ≤ 1 without the guard and
    d/dt ½‖d‖² = dᵀ(u − Dv̂ẋ) ≤ −(k − Λ)‖d‖². On 𝒩_w (ζ ∈ [0, 1], ‖w‖ = ε_w): Υ(ζDv̂ẋ) ≤ U₁ + ε_wB < 1,
    ‖ẋ‖_V < 1, and where σ < 1, kσ ≥ c·λ_w (the decay rate the clearance rule divides by c)."""
    domain, goal = case
    cert = certify(domain, goal, FAST)
    f = cert.field
    assert cert.design == "direct" and all(c.passed for c in cert.checks)
    k, lam = cert.params.k, f.max_dissipation()
    r_v = math.sqrt(2.0 * cert.eps_v)
    c = clearance_factor(cert)
    rng = np.random.default_rng(seed)
    tested = 0
    for x in probe_points(cert, rng, 60):
        if domain.margin(x) < max(r_v, cert.eps_w) / cert.clearance_rate:
            continue  # outside the clearance rule for some w: Φ_J's, not Φ_V's
        J = f.jacobian(x)
        vh = f.velocity(x)
        nn = float(vh @ vh)
        top = np.linalg.eigh(-(J + J.T) / 2)[1][:, -1]
        for direction in (-vh, vh, top, -top, rng.normal(size=3), metric_of(cert) * vh):
            if np.linalg.norm(direction) == 0.0:
                continue
            d = r_v * (1 - 1e-9) * direction / np.linalg.norm(direction)
            v = vh + d
            ctrl = HybridController(cert)
            if ctrl.classify(tuple(x), tuple(v)) != "v":
                continue
            out = ctrl.step(tuple(x), tuple(v))
            u = np.asarray(out.u)
            assert out.mode == "v" and out.sigma == 1.0 and not out.saturated and upsilon(cert, u) <= 1.0 + REL
            assert d @ (u - J @ v) <= -(k - lam) * (d @ d) * (1 - 1e-6) + 1e-12 * (d @ d) * k
            tested += 1
        w_dir = rng.normal(size=3)
        w_dir -= (w_dir @ vh) / nn * vh
        if np.linalg.norm(w_dir) == 0.0:
            continue
        for zeta in (0.0, 0.5, 1.0):
            w = cert.eps_w * (1 - 1e-9) * w_dir / np.linalg.norm(w_dir)
            v = zeta * vh + w
            ff = zeta * (J @ v)
            assert upsilon(cert, ff) < 1.0
            assert math.sqrt(np.sum(metric_of(cert) * v * v)) < 1.0
            ctrl = HybridController(cert)
            if ctrl.classify(tuple(x), tuple(v)) not in ("v", "vw"):
                continue
            out = ctrl.step(tuple(x), tuple(v))
            assert not out.saturated and upsilon(cert, out.u) <= 1.0 + REL
            assert k * out.sigma >= c * cert.clearance_rate * (1 - 1e-9)
            tested += 1
    assert tested > 0


@REVIEW
@given(review_areas, st.integers(0, 2**31))
def test_inward_field_and_monotonicity(case, seed):
    """(21) by construction: l_iᵀv̂(x) = h(r)(β_i(x*) − β_i(x)) at every x ∈ 𝒫 and every face, ≥ the certified
    inward bound on each slab; (x − y)ᵀP(v̂(x) − v̂(y)) ≤ 0 for x, y ∈ 𝒫."""
    domain, goal = case
    cert = certify(domain, goal, FAST)
    f = cert.field
    rng = np.random.default_rng(seed)
    X = probe_points(cert, rng, 300)
    L = np.asarray(domain.normals)
    betas, beta_goal = domain.beta(X), np.asarray(domain.beta(goal))
    V = f.velocity(X)
    h = np.array([f.profile(radius(f, x))[2] for x in X])
    # β_i(x*) − β_i(x) cancels near the goal: the absolute slack is h·(a few ulps of the coordinates)
    assert np.allclose(V @ L.T, h[:, None] * (beta_goal[None, :] - betas), rtol=1e-9, atol=1e-12)
    inward = next(c for c in cert.checks if c.name.startswith("(21)")).value
    assert inward > 0.0
    in_slab = betas <= cert.slab
    assert np.all((V @ L.T)[in_slab] >= inward * (1 - REL))
    Y = X[rng.permutation(len(X))]
    P = np.asarray(f.metric)
    assert np.all(np.sum((X - Y) * P * (V - f.velocity(Y)), axis=1) <= 1e-15)


# --- closed loop ---------------------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(review_areas, st.integers(0, 2**31))
def test_runs_from_the_edges_of_the_domain_stay_inside_the_limits_and_settle(case, seed):
    """At 10 kHz (the example scenarios' period), from starts at the edge of 𝒩_v and of 𝒩_w (w aimed at the nearest
    face at the clearance limit) and from a random start with ‖ẋ‖_V < 1 (through Φ_J/Φ_S when outside Φ_V):
    Υ(u) ≤ 1 without the saturation guard, ‖ẋ‖_V ≤ 1, never outside the area, settled within 3 s."""
    domain, goal = case
    cert = certify(domain, goal, FAST)
    assert cert.design == "direct"
    rng = np.random.default_rng(seed)
    starts = [edge_start(cert, rng, "nv"), edge_start(cert, rng, "nw")]
    assert starts[0] is not None and starts[1] is not None
    x = probe_points(cert, rng, 1)[0]
    d = rng.normal(size=3)
    d *= rng.uniform(0.0, 0.999) / math.sqrt(np.sum(metric_of(cert) * d * d))
    starts.append((tuple(map(float, x)), tuple(map(float, d))))
    for label, (x0, v0) in zip(("edge of N_v", "edge of N_w", "random"), starts, strict=True):
        try:
            controller, trace = run(cert, x0, v0, 1e-4)
        except StartError:
            assert label == "random"  # an unsavable random start is refused at once, never run
            continue
        assert_safe_and_settled(cert, controller, trace, f"{label} x0={x0} v0={v0}")


@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.one_of(acute_triangles(), corridors()), st.integers(0, 2**31))
def test_velocity_neighbourhood_is_invariant_at_a_fine_period(case, seed):
    """The continuous-time claim behind k > Λ, approached at 100 kHz: from the edge of 𝒩_v the mode never returns
    from "v" to "vw" (contrast `test_zoh_at_10_khz_leaves_the_velocity_neighbourhood`)."""
    domain, goal = case
    cert = certify(domain, goal, FAST)
    start = edge_start(cert, np.random.default_rng(seed), "nv")
    assert start is not None
    controller, trace = run(cert, *start, 1e-5, duration=1.0)
    assert_safe_and_settled(cert, controller, trace, f"x0={start[0]} v0={start[1]}")
    modes = trace.modes
    assert modes[0] == "v" and set(modes) == {"v"}


@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.one_of(acute_triangles(), corridors()), st.integers(0, 2**31))
def test_what_holds_at_the_fleet_period(case, seed):
    """At 1 kHz (the fleet's period, layouts/plant.py) 𝒩_v is not invariant (docs/control.md, "Sampled time"), but
    from the edges of 𝒩_v and 𝒩_w: Φ_V never hands back to Φ_J or Φ_S, Υ(u) ≤ 1 without the saturation guard,
    ‖ẋ‖_V ≤ 1, never outside the area, settled within 3 s."""
    domain, goal = case
    cert = certify(domain, goal, FAST)
    rng = np.random.default_rng(seed)
    for kind in ("nv", "nw"):
        start = edge_start(cert, rng, kind)
        assert start is not None
        controller, trace = run(cert, *start, 1e-3)
        assert_safe_and_settled(cert, controller, trace, f"{kind}: x0={start[0]} v0={start[1]}")
        assert set(trace.modes) <= {"vw", "v"}


# --- what the continuous-time certificate does not cover (strict xfails: a fix turns them into failures) ---------
SLIVER = ConvexDomain.from_polygon(
    [[0.12530809568010898, 0.16510223091108872], [0.29074378628234665, 0.18234412182357596],
     [0.20285668728961403, 0.21663835923368743]], (-0.015182598950266706, 0.024362461389626645))
SLIVER_GOAL = (0.24724237151933448, 0.19634004284997764, 0.01607947713848294)


@pytest.mark.xfail(strict=True, reason="sampling: r_v ≈ 2 mm/s is of the order of the ZOH lag j·dt/(2k) of the "
                   "direct field's flow (jerk j ≈ K·a ≈ 2e4 m/s³ at the goal's knee), so at 10 kHz 𝒩_v is left")
def test_zoh_at_10_khz_leaves_the_velocity_neighbourhood():
    cert = certify(SLIVER, SLIVER_GOAL, FAST)
    x0, v0 = (0.12608512404781924, 0.1653914210021306, -0.014989826665886658), (0.8501545862916072,
                                                                                 0.21744494707190154,
                                                                                 0.21805259849600067)
    assert HybridController(cert).classify(x0, v0) == "v"
    controller, trace = run(cert, x0, v0, 1e-4, duration=0.5)
    assert_safe_and_settled(cert, controller, trace, "sliver")  # these hold
    assert set(trace.modes) == {"v"}  # this does not: v → vw at t ≈ 0.157 s, r ≈ 6e-5 (the linear zone)


STRIP = ConvexDomain.from_polygon(
    [[0.0, 0.0], [-0.08072585586197628, 0.2053383625627456], [-0.11354894080731961, 0.19243443369541802],
     [-0.032823084945343334, -0.012903928867327578]], (0.00541919888350495, 0.012548644548713603))
STRIP_GOAL = (-0.058587543042570314, 0.1335860337502135, 0.010016075562103394)


def test_join_at_rest_on_a_face_hands_over():
    """Was a strict xfail (liveness): activated at Σδ = 0.85, Φ_J brought the courier to rest on the θ face
    (β = 3e-13), where the clearance rule min β ≥ ‖w‖/λ_w needs w = 0 exactly, so Φ_J never handed over. Activation
    now runs Φ_S's stop first (Σδ > HANDOVER_DELTA), which ends short of the face, and the run settles."""
    cert = certify(STRIP, STRIP_GOAL, FAST)  # the paper's field refuses this strip ((21) on face 2)
    x0 = (-0.03402348723581487, -0.00036920140468748794, 0.011903797543637181)
    v0 = (-0.4262920256151441, -0.193681133446946, 0.16866085673460643)
    assert HybridController(cert).classify(x0, v0) == "s"
    controller, trace = run(cert, x0, v0, 1e-4)
    assert trace.merged_modes()[:2] == ["s", "j"]
    assert trace.boundary_margins(STRIP).min() >= 0.0 and controller.saturations == 0  # safe
    assert trace.settled_at(STRIP_GOAL) is not None  # was stuck in "j" with ẋ ≈ 0 for the whole 3 s


APEX = ConvexDomain.from_polygon(
    [[0.15362218398738103, -0.030597563274310208], [0.08435185488182834, 0.18875488635941431],
     [0.07350266720095378, 0.08346068986994393]], (-0.0030724033290401836, 0.009694065618270473))
APEX_GOAL = (0.13190326805650285, 0.03281639463463277, -0.00043411073356144263)


RIGHT = ConvexDomain.from_polygon([[0.0, 0.0], [0.25, 0.0], [0.0, 0.25]], (-0.02, 0.02))  # issue 17's triangle


def corner_start(cert, rng):
    """A start beside a vertex of 𝒫 (0.1 %–20 % of the way to the goal), moving at ‖ẋ‖_V ∈ [0.05, 0.95] mostly
    towards the vertex or along a face: the states where Σδ < 1 admitted unsavable starts."""
    domain, goal = cert.domain, np.asarray(cert.goal)
    verts = np.asarray(domain.polygon)
    vertex = verts[rng.integers(len(verts))]
    s = math.exp(rng.uniform(math.log(1e-3), math.log(0.2)))
    x = np.array([*(vertex + s * (goal[:2] - vertex)), rng.uniform(*domain.theta)])
    direction = np.array([*(vertex - goal[:2]), 0.0]) / np.linalg.norm(vertex - goal[:2]) + rng.normal(size=3)
    direction[2] *= 0.2
    v = direction * rng.uniform(0.05, 0.95) / math.sqrt(np.sum(metric_of(cert) * direction * direction))
    return tuple(map(float, x)), tuple(map(float, v))


@pytest.mark.parametrize("domain, goal, field, x0, v0", [
    # direct field, 23.5° apex: 2.1 mm from it at 0.42 m/s (stopping distance 2.4 mm); left the area by 2.2 mm
    (APEX, APEX_GOAL, "fast", (0.08475217322292536, 0.1866641351180876, 0.00016947115886188852),
     (-0.1225557617871566, 0.39988312256018943, 0.0015688381974578735)),
    # the paper's own field on issue 17's right triangle (45° corner): pre-existing; left the area by 9.9 mm
    (RIGHT, (0.05, 0.05, 0.0), "paper", (0.0009815140010439086, 0.24357453731891987, 0.0),
     (-0.14961043964092402, 0.8404469693673786, 0.0)),
])
def test_a_start_beside_an_acute_corner_is_not_handed_to_the_join(domain, goal, field, x0, v0):
    """Regression of the review: Φ_J's domain Σδ_i < 1 sums per-face conditions, which beside an acute corner
    (normals more than 90° apart) admitted these unsavable states as "j" (run at 100 kHz, they left the area).
    Activation now takes Φ_J only where `join_accepts`; no stop plan exists here, so the start is refused."""
    cert = certify(domain, goal, ControllerParams(field=field))
    controller = HybridController(cert, control_period=1e-5)
    betas = controller.betas(x0)
    assert controller.in_join_domain(x0, v0, betas) and not controller.join_accepts(x0, v0, betas)
    code = controller.classify(x0, v0)
    assert code in ("s", None) and controller.in_domain(x0, v0) == (code is not None)
    if code is None:
        with pytest.raises(StartError):
            controller.step(x0, v0)
    else:
        trace = simulate(controller, x0, v0, 0.1, 1e-5)
        assert trace.boundary_margins(domain).min() >= 0.0


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.one_of(st.just((RIGHT, (0.05, 0.05, 0.0), "paper")), st.just((RIGHT, (0.05, 0.05, 0.0), "fast")),
                 st.just((APEX, APEX_GOAL, "fast")), acute_triangles().map(lambda c: (*c, "fast"))),
       st.integers(0, 2**31))
def test_every_start_accepted_beside_an_acute_corner_stays_inside(case, seed):
    """At 100 kHz (not a sampling effect), from starts beside the vertices of acute triangles, moving mostly
    towards the vertex: every start the controller accepts (`classify` not None) stays inside 𝒫 with Υ(u) ≤ 1
    and ‖ẋ‖_V ≤ 1; an unsavable one is refused at activation (StartError)."""
    domain, goal, field = case
    cert = certify(domain, goal, ControllerParams(field=field))
    rng = np.random.default_rng(seed)
    for _ in range(4):
        x0, v0 = corner_start(cert, rng)
        if domain.margin(x0) < 0.0:
            continue
        controller = HybridController(cert, control_period=1e-5)
        if controller.classify(x0, v0) is None:
            with pytest.raises(StartError):
                controller.step(x0, v0)
            continue
        trace = simulate(controller, x0, v0, 0.04, 1e-5)
        label = f"x0={x0} v0={v0}: {trace.merged_modes()}"
        assert controller.saturations == 0 and trace.upsilon.max() <= 1.0 + REL, label
        assert trace.velocity_norms(cert.params.velocity_norm).max() <= 1.0 + REL, label
        assert trace.boundary_margins(domain).min() >= 0.0, label
