"""Eqs. (11)–(31): the velocity controller's σ, the join controller's properties, sequencing."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import StartError
from minifab.control.hybrid import HybridController

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
CERT = certify(BOX, (0.0, 0.0, 0.0))
V = np.array(CERT.params.velocity_norm)

positions = st.tuples(st.floats(-0.099, 0.099), st.floats(-0.099, 0.099), st.floats(-0.0199, 0.0199))
velocities = st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8), st.floats(-0.3, 0.3))


@given(positions, velocities)
def test_velocity_controller_sigma_is_exact(x, v):
    h = HybridController(CERT)
    out = h._velocity(x, v)
    assert 0.0 <= out.sigma <= 1.0
    vh, dv = h._field(x)
    d = np.subtract(v, vh)
    zc = min(max(out.zeta, 0.0), 1.0)
    f = zc * np.array(dv) * np.array(v)
    if h.upsilon(f) < 1.0:
        assert out.upsilon <= 1.0 + 1e-12
        assert not out.saturated
        if out.sigma < 1.0:  # the largest σ: Υ(u) = 1 exactly (eq. 11 and §3.2)
            assert out.upsilon == pytest.approx(1.0, abs=1e-9)
        assert out.u == pytest.approx(tuple(f - CERT.params.k * out.sigma * d), abs=1e-9)


@given(positions, velocities)
def test_join_properties(x, v):
    """(23) uᵀẋ ≤ 0, (24) uᵀVẋ ≤ 0, (2) Υ(u) ≤ 1 on the join domain."""
    h = HybridController(CERT)
    betas = h.betas(x)
    if not h.in_join_domain(x, v, betas):
        return
    out = h._join(x, v, betas)
    u = np.array(out.u)
    assert u @ np.array(v) <= 1e-12
    assert u @ (V * np.array(v)) <= 1e-12
    assert out.upsilon <= 1.0 + 1e-12
    assert out.sigma_a < 1.0
    assert out.sigma_a + out.sigma_b <= 1.0 + 1e-12


def test_braking_when_moving_away():
    h = HybridController(CERT)
    x, v = (0.05, 0.0, 0.0), (0.3, 0.0, 0.0)  # ζ < 0: braking (26) with full capacity
    out = h._join(x, v, h.betas(x))
    assert out.sigma_b == pytest.approx(1.0 - out.sigma_a)
    assert out.upsilon == pytest.approx(1.0)
    assert out.u[0] < 0


def test_steering_reduces_w():
    h = HybridController(CERT)
    x = (0.05, 0.0, 0.0)
    v = (-0.01, 0.2, 0.0)  # ζ ∈ [0, 1], large w: steering (28)–(31)
    out = h._join(x, v, h.betas(x))
    assert out.sigma_b == 0.0 and out.sigma_s > 0.0
    assert out.u[1] < 0


def test_zeta_at_goal_is_defined():
    h = HybridController(CERT)
    out = h.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert out.mode in ("v", "vw")
    assert out.u == pytest.approx((0.0, 0.0, 0.0))
    assert out.zeta == 0.0
    h2 = HybridController(CERT)
    out2 = h2.step((0.0, 0.0, 0.0), (0.001, 0.0, 0.0))  # v̂ = 0, ẋ ≠ 0: w := ẋ, the controller brakes
    assert out2.u[0] < 0


def test_start_outside_every_domain_is_reported():
    h = HybridController(CERT)
    with pytest.raises(StartError, match="outside every controller"):
        h.step((0.095, 0.0, 0.0), (0.9, 0.0, 0.0))  # Σδ ≫ 1
    with pytest.raises(StartError):
        HybridController(CERT).step((0.2, 0.0, 0.0), (0.0, 0.0, 0.0))  # outside 𝒫


def test_classification_codes():
    h = HybridController(CERT)
    x = (0.05, 0.03, 0.0)
    vh = tuple(float(c) for c in CERT.field.velocity(x))
    assert h.classify(x, vh) == "v"
    assert h.classify(x, tuple(0.5 * c for c in vh)) == "vw"
    assert h.classify(x, (0.05, 0.05, 0.0)) == "j"  # away from the goal, Σδ ≤ HANDOVER_DELTA: `join_accepts`
    assert h.in_join_domain(x, (0.3, 0.3, 0.0)) and h.classify(x, (0.3, 0.3, 0.0)) == "s"  # Σδ > 0.01: Φ_S first


@settings(max_examples=60)
@given(positions, velocities)
def test_sequencing_never_goes_backwards(x, v):
    h = HybridController(CERT)
    if h.classify(x, v) is None:
        return
    rank = {"s": -1, "j": 0, "vw": 1, "v": 2}
    xs, vs = list(x), list(v)
    dt = 1e-4
    last = -1
    for _ in range(3000):
        out = h.step(xs, vs)
        r = rank[out.mode]
        assert r >= last, (last, out.mode)  # j → vw → v only: 𝒩_v is invariant (k > 2 max|Dv̂|)
        last = r
        xs = [a + b * dt + 0.5 * dt * dt * c for a, b, c in zip(xs, vs, out.u, strict=True)]
        vs = [b + dt * c for b, c in zip(vs, out.u, strict=True)]
    assert math.isfinite(xs[0])


def test_avoidance_stops_short_of_the_face():
    """With κ > 0 the join's avoidance ends strictly inside 𝒫 (the paper's δ stops exactly on the face). Activation
    would run Φ_S first here (Σδ > HANDOVER_DELTA); the law itself is tested by starting in mode "j"."""
    from minifab.control.hybrid import AVOID_MARGIN
    from minifab.control.simulate import simulate

    h = HybridController(CERT)
    x0, v0 = (0.05, -0.06, 0.0), (0.75, 0.0, 0.0)  # heading at the x = 0.1 face, wrong way for the goal
    assert h.in_join_domain(x0, v0) and h.classify(x0, v0) == "s"
    h.mode = "j"
    sigma = h.delta_sum(x0, v0)
    trace = simulate(h, x0, v0, 0.3, 1e-4)
    beta0 = 0.1 - x0[0]
    closest = 0.1 - trace.x[:, 0].max()
    assert closest > 0.5 * AVOID_MARGIN / (1 + AVOID_MARGIN) * beta0 * (1 - sigma), closest


def test_push_back_on_the_face():
    """On a face and moving out (a state only sampling or noise can produce): push back, never u = 0."""
    h = HybridController(CERT)
    x, v = (0.1, 0.0, 0.0), (0.01, 0.0, 0.0)
    out = h._join(x, v, h.betas(x))
    assert out.u[0] < 0 and out.upsilon == pytest.approx(1.0)


def test_deadbeat_caps_at_one_khz():
    """At a known control period, steering never overshoots w = 0 in one step (no chattering at 1 kHz)."""
    dt = 1e-3
    h = HybridController(CERT, control_period=dt)
    x = (0.05, 0.0, 0.0)
    v = (-0.01, 0.002, 0.0)  # small w: full-capacity steering would reverse it within one period
    out = h._join(x, v, h.betas(x))
    vh, _ = h._field(x)
    _, w, _ = h._decompose(vh, v)
    u, vh = np.array(out.u), np.array(vh)
    w_next = np.array(w) + dt * u - (u @ vh) / (vh @ vh) * dt * vh
    assert np.linalg.norm(w_next) <= np.linalg.norm(w) + 1e-12
    assert out.sigma_s <= 1 / dt + 1e-9


@pytest.mark.parametrize("tiny", [1.1125369292536007e-308, 5e-324, 1e-200])
def test_braking_a_vanishing_velocity_is_finite(tiny):
    """Found by hypothesis: −ẋ/Υ(ẋ) overflowed for a subnormal ẋ (inf·0 = NaN)."""
    h = HybridController(CERT)
    x = (0.05, 0.0, 0.0)
    out = h._join(x, (tiny, 0.0, 0.0), h.betas(x))  # moving away from the goal: ζ < 0, braking
    assert all(math.isfinite(c) for c in out.u)
    assert out.upsilon <= 1.0 + 1e-12
