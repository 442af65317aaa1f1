"""Issue #17: the direct field (control/direct_field.py) — its Jacobian, and every certified bound of
control/direct_bounds.py against dense samples of the set it claims; runs without violations."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from minifab.control.certify import certify
from minifab.control.direct_bounds import design_direct, direct_bounds, upsilon_max
from minifab.control.direct_field import DirectField, kantorovich
from minifab.control.domain import ConvexDomain
from minifab.control.errors import ControlError
from minifab.control.hybrid import MODE_RANK, HybridController
from minifab.control.params import ControllerParams
from minifab.control.simulate import simulate

from .strategies import areas, states_in

FAST = ControllerParams(field="fast")
BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)
TRIANGLE = ConvexDomain.from_polygon([[0, 0], [0.3, 0], [0.3, 0.1732]], (-0.02, 0.02))  # 30°: the paper's refused
TRIANGLE_GOAL = (0.2, 0.058, 0.0)


def points_in(domain, n, seed=0):
    """n uniform points of 𝒫 (rejection from the bounding box)."""
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = domain.shapely_polygon().bounds
    X = np.column_stack([rng.uniform(minx, maxx, 8 * n), rng.uniform(miny, maxy, 8 * n),
                         rng.uniform(*domain.theta, 8 * n)])
    return X[np.all(domain.beta(X) >= 0.0, axis=1)][:n]


def near_goal(field, n, seed=1):
    """n points at log-uniform distances 1e-7 … radius from the goal in random directions (the tail and the knee)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.sqrt(np.sum(np.asarray(field.metric) * d * d, axis=1))[:, None]
    return np.asarray(field.goal) + d * np.exp(rng.uniform(math.log(1e-7), math.log(field.radius), n))[:, None]


@pytest.fixture(scope="module")
def box():
    c = certify(BOX, GOAL, FAST)
    assert c.design == "direct" and isinstance(c.field, DirectField)
    return c


def test_kantorovich_and_bad_parameters():
    assert kantorovich((1.0, 1.0, 4.0)) == pytest.approx(1.25)
    assert kantorovich((2.0, 2.0, 2.0)) == 1.0
    with pytest.raises(ControlError, match="direct field"):
        DirectField(GOAL, 0.9, -1.0, 300.0, (1.0, 1.0, 4.0), 0.1)


def test_jacobian_is_the_derivative_and_the_hot_path_agrees(box):
    f = box.field
    rng = np.random.default_rng(4)
    for x in near_goal(f, 200):
        J = f.jacobian(x)
        h = 1e-7 * max(np.linalg.norm(x - np.asarray(f.goal)), 1e-6)
        numeric = np.column_stack([(f.velocity(x + h * e) - f.velocity(x - h * e)) / (2 * h) for e in np.eye(3)])
        assert np.allclose(J, numeric, rtol=1e-4, atol=1e-4 * f.gain)
        v = rng.normal(size=3)
        vh, jv = f.flow(tuple(x), tuple(v))
        assert np.allclose(vh, f.velocity(x), rtol=1e-12, atol=1e-15)
        assert np.allclose(f.point_velocity(tuple(x)), vh, rtol=0, atol=0)
        assert np.allclose(jv, J @ v, rtol=1e-9, atol=1e-12) and np.allclose(f.jacobian_product(x, v), J @ v)
    assert f.flow(f.goal, (1.0, 0.0, 0.0)) == ((-0.0, -0.0, -0.0), (-f.gain, -0.0, -0.0))


def test_profile_is_increasing_concave_bounded(box):
    f = box.field
    r = np.concatenate([[0.0], np.geomspace(1e-9, f.radius, 5000)])
    phi, dphi, h = (np.array(c) for c in zip(*[f.profile(float(m)) for m in r], strict=True))
    assert np.all(np.diff(phi) > 0) and np.all(phi < f.cruise) and phi[-1] <= 0.98
    assert np.all(np.diff(dphi) <= 1e-9) and np.all(dphi >= 0) and np.all(dphi <= f.gain * (1 + 1e-12))
    assert np.all(dphi <= h * (1 + 1e-12)) and np.all(h <= f.gain * (1 + 1e-12))  # concave with φ(0) = 0
    assert np.all(phi * dphi <= f.max_feedforward_factor() * (1 + 1e-12))
    assert np.allclose(phi[1:], h[1:] * r[1:])


def test_slope_and_dissipation_bounds_hold_and_are_tight(box):
    f = box.field
    D, dissipation = f.max_slope_norm(), f.max_dissipation()
    X = np.vstack([near_goal(f, 4000), points_in(BOX, 2000)])
    J = np.array([f.jacobian(x) for x in X])
    norms = np.linalg.norm(J, 2, axis=(1, 2))
    lam = np.linalg.eigvalsh(-0.5 * (J + np.transpose(J, (0, 2, 1))))[:, -1]
    assert norms.max() <= D and norms.max() >= 0.97 * D and kantorovich(f.metric) * f.gain > D
    assert lam.max() <= dissipation and lam.max() >= 0.99 * dissipation and dissipation < 1.01 * f.gain
    assert dissipation <= 0.8 * box.params.k * (1 + 1e-9) < box.params.k
    # v̂ is an eigenvector of Dv̂ with eigenvalue −φ′ ≤ 0 (what lets k > Λ replace k > 2D)
    V = f.velocity(X)
    JV = np.einsum("nij,nj->ni", J, V)
    dphi = np.array([f.profile(float(r))[1] for r in np.sqrt(np.sum(np.asarray(f.metric) * (X - f.goal) ** 2, 1))])
    assert np.allclose(JV, -dphi[:, None] * V, rtol=1e-9, atol=1e-12)


def test_velocity_neighbourhood_is_invariant(box):
    # on the boundary ‖ẋ − v̂‖ = r_v of 𝒩_v, Φ_V with σ = 1 makes d/dt ½‖d‖² = dᵀ(u − Dv̂ ẋ) < 0
    f, k = box.field, box.params.k
    rng = np.random.default_rng(7)
    X = np.vstack([near_goal(f, 3000), points_in(BOX, 1000)])
    for x in X:
        d = rng.normal(size=3)
        d *= box.r_v / np.linalg.norm(d)
        vh = f.velocity(x)
        xd = vh + d
        nn = float(vh @ vh)
        zeta = float(vh @ xd) / nn if nn > 1e-24 else 0.0
        jx = f.jacobian_product(x, xd)
        u = -k * d + min(max(zeta, 0.0), 1.0) * jx
        assert float(d @ (u - jx)) <= -(k - f.max_dissipation()) * box.r_v**2 * (1 - 1e-9)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(areas())
def test_every_certified_bound_holds_on_samples(case):
    domain, goal = case
    c = certify(domain, goal, FAST)
    assert all(ch.passed for ch in c.checks), [ch for ch in c.checks if not ch.passed]
    if c.design != "direct":
        return
    f, V, q = c.field, np.asarray(c.params.velocity_norm), c.params.envelope.q
    X = np.vstack([points_in(domain, 3000), np.array([[*p, t] for p in domain.polygon for t in domain.theta])])
    vh = f.velocity(X)
    # (3): sup ‖v̂‖_V, and the Euclidean bound used by λ_w
    assert np.sqrt(np.sum(V * vh * vh, axis=1)).max() <= c.speed_bound + 1e-12 and c.speed_bound <= 0.98 + 1e-12
    assert np.linalg.norm(vh, axis=1).max() <= direct_bounds(domain, f, c.params).euclidean_speed + 1e-12
    # footnote 1: Υ(Dv̂ v̂) ≤ U₁
    assert np.max(f.jacobian_product(X, vh) @ q.T) <= c.feedforward_bound + 1e-12
    # (21) on every slab {0 ≤ β_i ≤ b}
    beta = domain.beta(X)
    inward = vh @ np.asarray(domain.normals).T
    check = next(ch for ch in c.checks if ch.name.startswith("(21)"))
    assert np.all(inward[beta <= c.slab] >= check.value - 1e-12) and check.value > 0
    # monotone in the P inner product (the clearance argument): (x − y)ᵀP(v̂(x) − v̂(y)) ≤ 0
    Y = X[::-1]
    assert np.all(np.sum((X - Y) * V * (vh - vh[::-1]), axis=1) <= 1e-12)
    # ε_w: Υ(ζ Dv̂ ẋ) ≤ U₁ + ε_w B on 𝒩_w; ε_v: Υ(u) ≤ 1 with σ = 1 on 𝒩_v
    rng = np.random.default_rng(0)
    D = f.max_slope_norm()
    B = D * float(c.params.envelope.dual_norms().max())
    for x, v in zip(X[:400], vh[:400], strict=True):
        w = rng.normal(size=3)
        w -= (w @ v) / max(v @ v, 1e-300) * v
        w *= c.eps_w * rng.uniform() / max(np.linalg.norm(w), 1e-300)
        zeta = rng.uniform()
        assert np.max(q @ (zeta * f.jacobian_product(x, zeta * v + w))) <= c.feedforward_bound + c.eps_w * B + 1e-12
        d = rng.normal(size=3)
        d *= c.r_v * rng.uniform() / np.linalg.norm(d)
        xd = v + d
        zc = min(max(float(v @ xd) / max(float(v @ v), 1e-300), 0.0), 1.0)
        assert np.max(q @ (-c.params.k * d + zc * f.jacobian_product(x, xd))) <= 1.0 + 1e-12


def test_design_respects_the_caps_and_fills_the_speed_margin():
    f = design_direct(GOAL, FAST, BOX, 0.95)
    assert f.profile(f.radius)[0] == pytest.approx(0.95, rel=1e-9) and f.profile(f.radius)[0] <= 0.95
    assert f.accel * upsilon_max(FAST) == pytest.approx(0.9)  # U₁ = BRAKE_SHARE
    capped = ControllerParams(field="fast", vstar=(0.8, 0.8, 0.2))  # the θ cap 0.2 rad/s bounds ‖v̂‖_V by 0.4
    g = design_direct(GOAL, capped, BOX, 0.95)
    assert g.profile(g.radius)[0] <= 0.4
    X = points_in(BOX, 2000)
    assert np.all(np.abs(g.velocity(X)) <= np.asarray(capped.vstar) + 1e-12)


def test_clearance_factor_divides_the_decay_rate(box):
    b = direct_bounds(BOX, box.field, box.params)
    assert b.clearance_factor == pytest.approx(2.0)  # √4 · max ‖l_i‖_(P⁻¹) = 2 · 1
    assert max(box.eps_w, box.r_v) / box.clearance_rate <= box.slab * (1 + 1e-9)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(areas(), states_in(BOX, speed=0.9))
def test_runs_have_no_violations_and_settle(case, state):
    domain, goal = case
    c = certify(domain, goal, FAST)
    controller = HybridController(c)
    x0, v0 = state
    if not domain.contains(x0) or controller.classify(x0, v0) is None:
        x0, v0 = (*domain.shapely_polygon().representative_point().coords[0], goal[2]), (0.0, 0.0, 0.0)
    trace = simulate(controller, x0, v0, 1.0, 2e-4)
    assert trace.upsilon.max() <= 1.0 + 1e-9 and controller.saturations == 0
    assert trace.velocity_norms(c.params.velocity_norm).max() <= 1.0 + 1e-9
    assert trace.boundary_margins(domain).min() >= -1e-9
    ranks = [MODE_RANK[m] for m in trace.merged_modes()]
    assert ranks == sorted(ranks)
    assert trace.settled_at(goal) is not None


def test_thirty_degree_triangle_and_one_kilohertz(box):
    c = certify(TRIANGLE, TRIANGLE_GOAL, FAST)
    assert c.design == "direct" and all(ch.passed for ch in c.checks)
    trace = simulate(HybridController(c), (0.29, 0.16, -0.01), (0.0, 0.0, 0.0), 0.6, 1e-4)
    assert trace.boundary_margins(TRIANGLE).min() >= 0.0 and trace.settled_at(TRIANGLE_GOAL) < 0.19
    trace = simulate(HybridController(box), (0.09, -0.06, 0.01), (0.0, 0.0, 0.0), 0.5, 1e-3)
    assert trace.upsilon.max() <= 1.0 + 1e-9 and trace.boundary_margins(BOX).min() >= 0.0
    assert trace.settled_at(GOAL) is not None


def test_other_gains_and_velocity_norms_certify_and_run():
    # V_x ≠ V_y (so only axis-aligned faces pass (8)) and a lower gain: K and a follow k and Υ_max, κ′ follows P
    params = ControllerParams(field="fast", k=300.0, velocity_norm=(1.0, 2.0, 4.0))
    c = certify(BOX, (0.02, -0.01, 0.0), params)
    assert c.design == "direct" and all(ch.passed for ch in c.checks)
    f = c.field
    assert f.metric == (1.0, 2.0, 4.0) and f.max_dissipation() < 300.0 and f.gain < 0.8 * 300.0
    trace = simulate(HybridController(c), (-0.09, 0.08, 0.015), (0.3, -0.2, 0.0), 1.5, 2e-4)
    assert trace.upsilon.max() <= 1.0 + 1e-9 and trace.boundary_margins(BOX).min() >= 0.0
    assert trace.velocity_norms(params.velocity_norm).max() <= 1.0 + 1e-9
    assert trace.settled_at(c.goal) is not None
