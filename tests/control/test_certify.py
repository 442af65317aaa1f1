"""The certificate: every computed bound is checked against random samples of the set it claims."""

import math

import numpy as np
import pytest

from minifab.control.certify import SPEED_MARGIN, certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import CertificationError
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
LARGE = ConvexDomain.from_polygon([[0, 0], [0.6, 0], [0.6, 0.3], [0, 0.3]], (-0.01, 0.01))
rng = np.random.default_rng(42)


def sample_inside(domain, n):
    minx, miny, maxx, maxy = domain.shapely_polygon().bounds
    X = np.column_stack([rng.uniform(minx, maxx, 4 * n), rng.uniform(miny, maxy, 4 * n),
                         rng.uniform(*domain.theta, 4 * n)])
    return X[np.all(domain.beta(X) >= 0, axis=1)][:n]


@pytest.mark.parametrize(("domain", "goal"), [(BOX, (0, 0, 0)), (LARGE, (0.45, 0.1, 0.002))])
def test_speed_scaled_below_limit(domain, goal):
    c = certify(domain, goal)
    assert c.vstar_scale <= 1.0
    X = sample_inside(domain, 4000)
    speeds = np.sqrt(np.sum(np.array(c.params.velocity_norm) * c.field.velocity(X) ** 2, axis=1))
    assert speeds.max() <= SPEED_MARGIN + 1e-9
    assert all(ch.passed for ch in c.checks)


def test_table1_vstar_breaks_speed_on_large_area():
    c = certify(LARGE, (0.3, 0.15, 0.0))
    assert c.vstar_scale < 1.0  # Table 1's V* would exceed ‖v̂‖_V < 1 on this area (3)


def test_footnote1_and_eps_bounds_hold_on_samples():
    c = certify(BOX, (0.01, -0.02, 0.0))
    h = HybridController(c)
    X = sample_inside(BOX, 3000)
    V = np.array(c.params.velocity_norm)
    for x in X:
        vh, dv = np.array(c.field.velocity(x)), np.array(c.field.slope(x))
        # footnote 1: Υ(Dv̂ v̂) on 𝒱 below the certified bound
        assert h.upsilon(dv * vh) <= c.feedforward_bound + 1e-12
        # 𝒩_w: ζ ∈ [0, 1], ‖w‖ < ε_w ⇒ Υ(ζ Dv̂ ẋ) < 1
        zeta = rng.uniform(0, 1)
        w = rng.normal(size=3)
        w -= (w @ vh) / max(vh @ vh, 1e-30) * vh
        w *= rng.uniform(0, c.eps_w) / max(np.linalg.norm(w), 1e-30)
        xdot = zeta * vh + w
        assert h.upsilon(zeta * dv * xdot) < 1.0
        # 𝒩_v: ½‖ẋ − v̂‖² < ε_v ⇒ Υ(u) ≤ 1 with σ = 1 (ζ clipped)
        d = rng.normal(size=3)
        d *= rng.uniform(0, math.sqrt(2 * c.eps_v)) / np.linalg.norm(d)
        xdot = vh + d
        nn = vh @ vh
        zc = min(max((vh @ xdot) / nn, 0.0), 1.0) if nn > 1e-24 else 0.0
        u = -c.params.k * d + zc * dv * xdot
        assert h.upsilon(u) <= 1.0 + 1e-12
        # (3) on 𝒩_v
        assert math.sqrt(np.sum(V * xdot * xdot)) <= 1.0 + 1e-12


def test_inward_field_on_faces():
    c = certify(BOX, (0.03, 0.02, 0.005))
    for i, (l, off) in enumerate(zip(c.domain.normals, c.domain.offsets, strict=True)):
        X = sample_inside(BOX, 4000)
        beta = X @ l - off
        near = X[beta <= c.slab]
        if len(near):
            assert np.all(c.field.velocity(near) @ l > 0), f"face {i}"


def test_misaligned_velocity_norm_refused():
    diamond = ConvexDomain.from_polygon([[0, -0.1], [0.1, 0], [0, 0.1], [-0.1, 0]], (-0.01, 0.01))
    with pytest.raises(CertificationError, match=r"\(8\)") as info:
        certify(diamond, (0, 0, 0), ControllerParams(velocity_norm=(1.0, 2.0, 4.0)))
    assert info.value.face is not None


def test_goal_outside_refused():
    with pytest.raises(CertificationError, match="goal") as info:
        certify(BOX, (0.2, 0, 0))
    assert info.value.face is not None


def test_field_pointing_out_refused():
    # A strongly anisotropic field with the goal in a corner of a thin diagonal strip points outward somewhere.
    strip = ConvexDomain.from_polygon([[0, 0], [0.02, 0], [0.32, 0.3], [0.3, 0.3]], (-0.01, 0.01))
    with pytest.raises(CertificationError, match=r"\(21\)") as info:
        certify(strip, (0.02, 0.01, 0.0), ControllerParams(alpha=(0.005, 0.3, 0.01)))
    assert info.value.point is not None


def test_low_gain_refused():
    with pytest.raises(CertificationError, match="k = "):
        certify(BOX, (0, 0, 0), ControllerParams(k=50.0))
