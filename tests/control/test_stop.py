"""Stop controller Φ_S (issue #3 part 1): plans, domain, sequencing s → j → v, and the invariants (2), (3), (5)."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings

from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import CertificationError, StartError
from minifab.control.hybrid import AVOID_MARGIN, HANDOVER_DELTA, HybridController
from minifab.control.simulate import simulate, zoh_step
from minifab.control.stop import StopController, required_deceleration, stop_distance

from .stop_strategies import areas, points_on_ray, rays

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)
RANK = {"s": 0, "j": 1, "vw": 2, "v": 3}
TOL = 1e-9


@pytest.fixture(scope="module")
def box_certificate():
    return certify(BOX, GOAL)


def _settled(x, v, goal) -> bool:
    return (abs(x[0] - goal[0]) <= 1e-5 and abs(x[1] - goal[1]) <= 1e-5 and abs(x[2] - goal[2]) <= 1e-4
            and math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) <= 1e-3)


def check_run(certificate, trace):
    assert trace.upsilon.max() <= 1.0 + TOL
    assert trace.velocity_norms(certificate.params.velocity_norm).max() <= 1.0 + 1e-9
    assert trace.boundary_margins(certificate.domain).min() >= -TOL
    codes = [RANK[c] for c in trace.merged_modes()]
    assert codes == sorted(codes), trace.merged_modes()


def test_issue_example_runs_stop_first_and_stays_in_the_box(box_certificate):
    x0, v0 = (0.091, 0.091, 0.0), (0.7, 0.7, 0.0)
    controller = HybridController(box_certificate)
    # the paper's Σδ_i (κ = 0) is ≈ 1.5 as the issue says; minifab's δ carries the avoidance margin 1 + κ
    assert controller.delta_sum(x0, v0) / (1 + AVOID_MARGIN) == pytest.approx(1.47, abs=0.01)
    assert not controller.in_join_domain(x0, v0)
    assert controller.classify(x0, v0) == "s" and controller.in_domain(x0, v0)
    trace = simulate(controller, x0, v0, 0.8, 1e-4)
    assert trace.merged_modes()[0] == "s" and trace.merged_modes()[1] == "j"
    check_run(box_certificate, trace)
    assert trace.settled_at(GOAL) is not None
    stop_steps = trace.modes.count("s")
    assert stop_steps * 1e-4 <= controller.stopper.upsilon(v0) + 5e-3  # hands over before the stop ends (+ tail)


def test_unsavable_start_is_reported(box_certificate):
    controller = HybridController(box_certificate)
    x0, v0 = (0.099, 0.0, 0.0), (0.9, 0.0, 0.0)  # needs 40 m/s² over 1 mm: more than Υ allows
    assert controller.classify(x0, v0) is None
    with pytest.raises(StartError, match="unsavable"):
        controller.step(x0, v0)


def test_stop_distance_and_required_deceleration_are_inverse():
    K = 800.0
    for v, d in [(0.7, 0.01), (0.05, 1e-4), (1.0, 0.02), (0.01, 2e-5)]:
        a = required_deceleration(v, d, K)
        assert stop_distance(v, a, K) == pytest.approx(d, rel=1e-9)
        assert stop_distance(v, a * 1.5, K) < d  # more deceleration, shorter stop
    assert math.isinf(required_deceleration(0.8, 0.8 / K, K))  # the linear tail alone needs ẋ/K
    assert stop_distance(0.0, 10.0, K) == 0.0


def _run_plan(stopper, plan, x, v, dt, steps):
    xs, vs, us = [np.array(x)], [np.array(v)], []
    x, v = np.array(x, dtype=float), np.array(v, dtype=float)
    for _ in range(steps):
        u = stopper.command(plan, v)
        us.append(u)
        x, v = zoh_step(x, v, u, dt)
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs), np.array(us)


@pytest.mark.parametrize("dt", [1e-4, 1e-3])
def test_straight_plan_stops_on_its_segment(box_certificate, dt):
    stopper = StopController.from_certificate(box_certificate)
    x, v = (0.02, -0.03, 0.0), (0.5, -0.6, 0.1)
    plan = stopper.straight_plan(x, v)
    xs, vs, us = _run_plan(stopper, plan, x, v, dt, int(0.1 / dt))
    p = np.array(plan.stop_point)
    # the held tail (rate K) falls short of the continuous stopping point by at most (a/K)·dt/2 per axis
    assert np.linalg.norm(xs[-1] - p) <= np.linalg.norm(plan.accel) / 800.0 * dt
    # every sample lies on the segment [x, p], and the speed never grows
    d = p - np.array(x)
    t = (xs - x) @ d / (d @ d)
    assert np.all(t >= -1e-12) and np.all(t <= 1 + 1e-9)
    assert np.allclose(np.array(x) + t[:, None] * d, xs, atol=1e-9)
    assert np.all(np.diff(np.linalg.norm(vs, axis=1)) <= 1e-15)
    assert max(stopper.upsilon(u) for u in us) <= 1.0 + 1e-12


@pytest.mark.parametrize("dt", [1e-4, 1e-3])
def test_axes_plan_keeps_each_axis_monotone_and_its_stop_point_fixed(box_certificate, dt):
    stopper = StopController.from_certificate(box_certificate)
    x, v = (0.098, 0.0, 0.0), (0.2, 0.9, 0.05)  # near the +x face moving mostly along y
    assert stopper.straight_plan(x, v) is None  # the straight stop would cross x = 0.1
    plan = stopper.axes_plan(x, v)
    assert plan is not None and plan.kind == "axes"
    xs, vs, us = _run_plan(stopper, plan, x, v, dt, int(0.3 / dt))
    p = np.array(plan.stop_point)
    s = np.sign(v)
    assert np.all(np.diff(xs * s, axis=0) >= -1e-15)  # each coordinate moves toward p_j ...
    assert np.all(xs * s <= p * s + 1e-12)  # ... and never past it (also under a 1 kHz hold)
    assert np.all(np.diff(np.abs(vs), axis=0) <= 1e-15)  # |ẋ_j| never grows: (3) for diagonal V
    assert max(stopper.upsilon(u) for u in us) <= 1.0 + 1e-12
    assert np.all(BOX.beta(xs) >= -1e-12)
    assert np.all(np.abs(xs[-1] - p) <= np.array(plan.accel) / 800.0 * dt + 1e-12)


@settings(max_examples=25)
@given(areas(rectangles_only=True).flatmap(lambda area: rays(area[0]).map(lambda r: (area, r))))
def test_join_domain_of_a_rectangle_lies_in_the_stop_domain(case):
    """For axis-aligned rectangles Σ δ_i τ_i < 1 (τ_i ≈ 1, the tail factor) implies a per-axis stop plan."""
    (domain, _goal), ray = case
    stopper = StopController(domain.normals, domain.offsets, 4, certify_free_faces(), (1.0, 1.0, 4.0), 800.0)
    joined = 0
    for x, w in points_on_ray(ray, 100):
        total = 0.0
        for n, beta in zip(domain.normals, domain.beta(x), strict=True):
            s = -float(n @ w)
            if s > 0:
                if s >= beta * 800.0:
                    total = math.inf
                    break
                tail = 2.0 / (1.0 + math.sqrt(1.0 - (s / (beta * 800.0)) ** 2))
                total += s * s / (2.0 * beta) * stopper.upsilon(n) * tail
        if total < 1.0 - 1e-9:
            joined += 1
            assert stopper.axes_plan(x, w) is not None, (x, w, total)
    assert joined > 0


def certify_free_faces():
    from minifab.control.envelope import TABLE1_ENVELOPE

    return TABLE1_ENVELOPE.q


@settings(max_examples=25, suppress_health_check=[HealthCheck.filter_too_much])
@given(areas().flatmap(lambda area: rays(area[0], min_speed=0.5).map(lambda r: (area, r))))
def test_random_savable_starts_outside_the_join_domain(case):
    """Random savable starts that only Φ_S accepts: (2), (3), (5) hold, s → j → v monotone, and they settle."""
    (domain, goal), ray = case
    try:
        certificate = certify(domain, goal)
    except CertificationError:
        assume(False)
    controller = HybridController(certificate)
    candidates = [state for state in points_on_ray(ray) if controller.classify(*state) == "s"]
    assume(candidates)
    x0, v0 = candidates[int(ray[3] * len(candidates))]
    trace = simulate(controller, x0, v0, 1.5, 2e-4, stop=lambda x, v: _settled(x, v, goal))
    assert trace.merged_modes()[0] == "s"
    check_run(certificate, trace)
    assert trace.settled_at(goal) is not None, (trace.final_x, trace.final_v)


def test_join_domain_starts_go_to_the_join_only_where_it_accepts(box_certificate):
    """At activation Φ_J takes a join-domain start only where `join_accepts` (as a handover from Φ_S); the others
    stop first and hand over (s → j), never unsafely."""
    controller = HybridController(box_certificate)
    for x0, v0 in [((0.05, 0.03, 0.0), (0.05, 0.05, 0.0)), ((-0.02, 0.03, 0.0), (-0.2, 0.05, 0.0))]:
        assert controller.classify(x0, v0) == "j" and controller.delta_sum(x0, v0) <= HANDOVER_DELTA
        controller.reset()
        trace = simulate(controller, x0, v0, 0.05, 1e-4)
        assert "s" not in trace.modes
    for x0, v0 in [((0.09, 0.0, 0.0), (0.5, 0.0, 0.0)), ((0.06, 0.06, 0.0), (-0.6, -0.6, 0.0))]:
        assert controller.in_join_domain(x0, v0) and controller.classify(x0, v0) == "s"
        controller.reset()
        trace = simulate(controller, x0, v0, 0.3, 1e-4)
        assert trace.merged_modes()[0] == "s"
        check_run(box_certificate, trace)


def test_acute_corner_handover_waits_until_the_join_is_safe():
    """Regression (found by hypothesis): handed to Φ_J at Σδ = 0.999 beside a 71° vertex, the join's avoidance let
    Σδ grow and the courier left 𝒫; `join_accepts` keeps Φ_S until Φ_J's avoidance cannot lose."""
    domain = ConvexDomain.from_polygon(
        [(0.09375, 0.0), (0.0, 0.125), (-0.11548494156391086, -0.04783542904563621), (0.0, -0.125)],
        (-0.015625, 0.015625),
    )
    c = domain.shapely_polygon().centroid
    certificate = certify(domain, (c.x, c.y, 0.0))
    controller = HybridController(certificate)
    x0, v0 = (-0.007244980521303618, 0.11247705265656054, 0.0), (0.0, 0.5, 0.0)
    assert controller.classify(x0, v0) == "s"
    trace = simulate(controller, x0, v0, 0.8, 2e-4)
    assert trace.merged_modes()[:2] == ["s", "j"]
    check_run(certificate, trace)
    assert trace.settled_at(certificate.goal) is not None
