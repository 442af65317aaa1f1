"""The fast field (issue #3 part 2): profile properties, certificate, and settle time against the lower bound."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import minifab.control.certify as certify_module
from minifab.agents.bench.motion import SUITE, run_suite
from minifab.control.bounds import axis_minimum_time, lower_bound
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import CertificationError, ControlError
from minifab.control.fast_field import FastField
from minifab.control.field import PaperField, make_field
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams
from minifab.control.simulate import simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)
FAST = ControllerParams(field="fast")
RANK = {"s": 0, "j": 1, "vw": 2, "v": 3}


@pytest.fixture(scope="module")
def fast_certificate():
    """The separable fast field on the box (the fast family's direct field is tested in test_direct_field.py)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(certify_module, "direct_rung", lambda *args: None)
        return certify(BOX, GOAL, FAST)


def test_every_certificate_check_passes_and_k_exceeds_twice_the_slope(fast_certificate):
    c = fast_certificate
    assert isinstance(c.field, FastField) and c.as_dict()["field"] == "fast"
    assert all(check.passed for check in c.checks), [ch for ch in c.checks if not ch.passed]
    assert c.params.k > 2 * max(c.field.max_abs_slope())
    assert c.speed_bound <= 0.95 + 1e-12 and c.feedforward_bound < 1.0
    # the certified sup of ‖v̂‖_V really bounds the field on a dense grid of 𝒫
    g = np.linspace(-0.1, 0.1, 81)
    X = np.array([[a, b, t] for a in g for b in g for t in (-0.02, 0.0, 0.02)])
    speeds = np.sqrt(np.sum(np.asarray(c.params.velocity_norm) * c.field.velocity(X) ** 2, axis=1))
    assert speeds.max() <= c.speed_bound + 1e-12


def test_paper_certificate_is_unchanged():
    c = certify(BOX, GOAL)
    assert isinstance(c.field, PaperField)
    assert c.vstar_scale == pytest.approx(0.595921191668702, rel=1e-12)
    assert c.eps_v == pytest.approx(7.8125e-05, rel=1e-9) and c.eps_w == pytest.approx(0.0125, rel=1e-9)
    assert c.feedforward_bound == pytest.approx(0.17824948777578567, rel=1e-12)


def test_profile_is_odd_decreasing_bounded_and_c1(fast_certificate):
    f = fast_certificate.field
    for j in range(3):
        e0 = f.alpha[j]
        es = np.concatenate([np.linspace(-0.1, 0.1, 4001), np.linspace(-3 * e0, 3 * e0, 2001)])
        v = np.array([f.axis_velocity(j, e) for e in es])
        s = np.array([f.axis_slope(j, e) for e in es])
        assert np.allclose([f.axis_velocity(j, -e) for e in es], -v)
        assert np.all(s < 0) and np.all(-s <= f.gain[j] + 1e-9)
        assert np.all(np.abs(v) < f.vstar[j])
        # float and numpy versions agree; the slope is the derivative (C¹ through e₀)
        X = np.zeros((len(es), 3))
        X[:, j] = es
        assert np.allclose(f.velocity(X)[:, j], v) and np.allclose(f.slope(X)[:, j], s)
        h = 1e-9
        for e in (e0 * 0.999, e0, e0 * 1.001, 0.05):
            numeric = (f.axis_velocity(j, e + h) - f.axis_velocity(j, e - h)) / (2 * h)
            assert numeric == pytest.approx(f.axis_slope(j, e), rel=1e-4)
        # the feed-forward v̂ ∂v̂ peaks where feedforward_critical_errors says, at most the braking deceleration
        ff = np.abs(v * s)
        peak = f.feedforward_critical_errors(j)[2]
        at_peak = abs(f.axis_velocity(j, peak) * f.axis_slope(j, peak))
        assert ff.max() <= at_peak * (1 + 1e-9) and at_peak <= f.accel[j] * (1 + 1e-12)


def test_make_field_and_scaling():
    f = make_field("fast", GOAL, (0.05, 0.02, 0.01), (0.5, 0.5, 0.1))
    assert isinstance(f, FastField) and f.vstar == (0.5, 0.5, 0.1)
    g = f.scaled(0.5)
    assert g.vstar == (0.25, 0.25, 0.05) and g.accel == f.accel and g.gain == f.gain
    with pytest.raises(ControlError, match="unknown velocity field"):
        make_field("slow", GOAL, (0.05, 0.02, 0.01), (1, 1, 1))


def test_axis_minimum_time_cases():
    A, vmax = 37.0, 1.0
    assert axis_minimum_time(0.01, 0.0, A, vmax) == pytest.approx(2 * math.sqrt(0.01 / A))  # triangle
    assert axis_minimum_time(0.2, 0.0, A, vmax) == pytest.approx(0.2 / vmax + vmax / A)  # with a coast
    assert axis_minimum_time(0.0, 0.0, A, vmax) == 0.0
    # moving away: stop first, then come back from rest
    away = axis_minimum_time(-0.01, -0.5, A, vmax)
    assert away == pytest.approx(0.5 / A + axis_minimum_time(0.01 + 0.25 / (2 * A), 0.0, A, vmax))
    # already arriving exactly at the stopping distance: one braking arc
    assert axis_minimum_time(-0.25 / (2 * A), 0.5, A, vmax) == pytest.approx(0.5 / A)
    assert lower_bound((0.1, 0.1, 0.0), (0, 0, 0), GOAL) == pytest.approx(math.sqrt(0.02))  # the ‖·‖_V bound


def test_bench_suite_meets_the_goal_with_zero_violations():
    result = run_suite("fast", duration=0.4)
    assert result["violations"] == 0 and result["unsettled"] == 0
    assert result["median_ratio"] <= 1.5 and result["worst_ratio"] <= 2.0
    assert len(result["starts"]) == len(SUITE)
    assert any(r["modes"][0] == "s" for r in result["starts"])  # the suite includes the stop example


@st.composite
def rectangles_goals_starts(draw):
    w, h = draw(st.floats(0.08, 0.3)), draw(st.floats(0.08, 0.3))
    half = draw(st.floats(0.01, 0.03))
    domain = ConvexDomain.from_polygon([(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)],
                                       (-half, half))
    goal = (draw(st.floats(-0.3, 0.3)) * w, draw(st.floats(-0.3, 0.3)) * h, draw(st.floats(-0.3, 0.3)) * half)
    x = (draw(st.floats(-0.49, 0.49)) * w, draw(st.floats(-0.49, 0.49)) * h, draw(st.floats(-0.9, 0.9)) * half)
    d = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    norm = math.sqrt(d[0] ** 2 + d[1] ** 2 + 4 * d[2] ** 2)
    v = tuple(float(c) for c in (d / norm * draw(st.floats(0.0, 0.9)) if norm > 1e-6 else np.zeros(3)))
    return domain, goal, x, v


@settings(max_examples=20)
@given(rectangles_goals_starts())
def test_random_areas_fast_field_no_violations_and_settles(case):
    domain, goal, x0, v0 = case
    try:
        certificate = certify(domain, goal, FAST)
    except CertificationError:
        assume(False)
    assert all(check.passed for check in certificate.checks)
    controller = HybridController(certificate)
    assume(controller.classify(x0, v0) is not None)
    trace = simulate(controller, x0, v0, 1.0, 2e-4)
    assert trace.upsilon.max() <= 1.0 + 1e-9
    assert trace.velocity_norms(certificate.params.velocity_norm).max() <= 1.0 + 1e-9
    assert trace.boundary_margins(domain).min() >= -1e-9
    codes = [RANK[c] for c in trace.merged_modes()]
    assert codes == sorted(codes)
    assert trace.settled_at(goal) is not None


def test_fast_field_at_one_kilohertz(fast_certificate):
    trace = simulate(HybridController(fast_certificate), (0.09, -0.06, 0.01), (0.0, 0.0, 0.0), 0.5, 1e-3)
    assert trace.upsilon.max() <= 1.0 + 1e-9 and trace.boundary_margins(BOX).min() >= 0.0
    assert trace.settled_at(GOAL) is not None


def test_fast_params_round_trip():
    p = dataclasses.replace(FAST, vstar=(0.8, 0.8, 0.2))
    c = certify(BOX, GOAL, p)
    assert max(c.vstar[j] / p.vstar[j] for j in range(3)) <= 1.0 + 1e-12  # V* acts as a cap
