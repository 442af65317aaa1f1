"""Issue #17: the fast field certifies wherever the paper's field does (its ladder, control/fast_ladder.py), the
rigorous (21) bound (control/inward.py), `field = "auto"`, and the extended motion bench."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import minifab.control.certify as certify_module
from minifab.agents.bench.motion import AREAS, EXTENDED_SUITE, SUITE, run_extended, targets
from minifab.control.certify import certify
from minifab.control.direct_field import DirectField
from minifab.control.domain import ConvexDomain
from minifab.control.errors import CertificationError, DomainError
from minifab.control.fast_field import FastField
from minifab.control.fast_ladder import fast_rungs, figure_of_merit, linear_field, rest_starts
from minifab.control.field import design_field
from minifab.control.hybrid import MODE_RANK, HybridController
from minifab.control.inward import monotone_inward_infimum
from minifab.control.params import ControllerParams
from minifab.control.simulate import simulate
from minifab.layouts.errors import LayoutError
from minifab.layouts.tables import parse_params

from .strategies import areas, convex_polygons, states_in

PAPER, FAST, AUTO = ControllerParams(), ControllerParams(field="fast"), ControllerParams(field="auto")
TRIANGLE = ConvexDomain.from_polygon([[0, 0], [0.25, 0], [0, 0.25]], (-0.02, 0.02))  # the issue's example
TRIANGLE_GOAL = (0.05, 0.05, 0.0)
BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))


@st.composite
def triangles(draw):
    """A triangle with base angles in 10°–80° (so at least two acute vertices, often a very sharp one)."""
    base = draw(st.floats(0.1, 0.4))
    a1 = math.radians(draw(st.floats(10, 80)))
    a2 = math.radians(draw(st.floats(10, 80)))
    a3 = math.pi - a1 - a2
    side = base * math.sin(a2) / math.sin(a3)
    turn = draw(st.floats(0, 2 * math.pi))
    c, s = math.cos(turn), math.sin(turn)
    pts = [(0.0, 0.0), (base, 0.0), (side * math.cos(a1), side * math.sin(a1))]
    return [(c * x - s * y, s * x + c * y) for x, y in pts]


@st.composite
def areas_and_goals(draw):
    """A convex polygon (random, or a triangle with acute vertices), θ bounds and a goal anywhere inside (drawn
    between the centroid and a uniform point, so that the paper's field certifies in a good share of examples)."""
    polygon = draw(st.one_of(convex_polygons(), triangles()))
    half = draw(st.floats(0.005, 0.03))
    try:
        domain = ConvexDomain.from_polygon(polygon, (-half, half))
    except DomainError:
        domain = BOX
    minx, miny, maxx, maxy = domain.shapely_polygon().bounds
    centre = domain.shapely_polygon().centroid
    pull = draw(st.floats(0.0, 1.0))  # 0: the centroid (where the paper's field certifies most), 1: anywhere
    for _ in range(30):
        x, y = draw(st.floats(minx, maxx)), draw(st.floats(miny, maxy))
        goal = (centre.x + pull * (x - centre.x), centre.y + pull * (y - centre.y), draw(st.floats(-0.8, 0.8)) * half)
        if domain.margin(goal) > 0.02 * domain.inradius_xy():
            return domain, goal
    return domain, (centre.x, centre.y, 0.0)


@st.composite
def triangles_centred(draw):
    """A triangle with acute vertices and the goal at its centroid (where the paper's field certifies most)."""
    half = draw(st.floats(0.005, 0.03))
    domain = ConvexDomain.from_polygon(draw(triangles()), (-half, half))
    centre = domain.shapely_polygon().centroid
    return domain, (centre.x, centre.y, draw(st.floats(-0.5, 0.5)) * half)


@pytest.fixture
def separable_only(monkeypatch):
    """The fast family without its direct field: the separable ladder alone."""
    monkeypatch.setattr(certify_module, "direct_rung", lambda *args: None)


def certifies(domain, goal, params):
    try:
        return certify(domain, goal, params)
    except CertificationError:
        return None


# --- the property of the issue ---------------------------------------------------------------------------------
def check_fast(domain, goal):
    fast = certifies(domain, goal, FAST)
    assert fast is not None, (domain.polygon, goal)
    assert all(ch.passed for ch in fast.checks), [ch for ch in fast.checks if not ch.passed]
    assert isinstance(fast.field, (FastField, DirectField)) and fast.params.field == "fast"
    assert fast.feedforward_bound < 1.0
    if isinstance(fast.field, DirectField):  # v̂ is an eigenvector of Dv̂: k > Λ keeps 𝒩_v invariant
        assert fast.design == "direct" and fast.params.k > fast.field.max_dissipation()
    else:
        assert fast.params.k > 2 * max(fast.field.max_abs_slope())
    event(f"fast rung: {fast.design.split(' 0')[0].split(' 1')[0].split(' 2')[0]}")
    return fast


@settings(max_examples=24, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.one_of(areas(), triangles_centred(), areas_and_goals()))
def test_fast_certifies_wherever_the_paper_field_does(case):
    domain, goal = case
    paper = certifies(domain, goal, PAPER)
    assume(paper is not None)  # 24 areas and goals on which the paper's field certifies
    fast = check_fast(domain, goal)
    # and the user who asked for speed gets it: never slower than the paper's field by the figure of merit
    assert figure_of_merit(fast.field, domain, FAST) <= figure_of_merit(paper.field, domain, PAPER)


@settings(max_examples=16, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(areas_and_goals(), triangles_centred()))
def test_fast_certifies_every_convex_area_and_interior_goal(case):
    # stronger than the issue asks: the direct field and the ladder's last rung (the linear one) satisfy (21) on every
    # convex area
    domain, goal = case
    event(f"paper field certifies: {certifies(domain, goal, PAPER) is not None}")
    check_fast(domain, goal)


@settings(max_examples=12, suppress_health_check=[HealthCheck.too_slow])
@given(areas_and_goals(), st.data())
def test_every_rung_runs_without_violations(case, data):
    domain, goal = case
    certificate = certify(domain, goal, FAST)
    x0, v0 = data.draw(states_in(domain, speed=0.6))
    controller = HybridController(certificate)
    if controller.classify(x0, v0) is None:
        x0, v0 = (domain.shapely_polygon().representative_point().coords[0] + (goal[2],)), (0.0, 0.0, 0.0)
        if controller.classify(x0, v0) is None:
            return
    trace = simulate(controller, x0, v0, 1.0, 2e-4)
    assert trace.upsilon.max() <= 1.0 + 1e-9
    assert trace.velocity_norms(certificate.params.velocity_norm).max() <= 1.0 + 1e-9
    assert trace.boundary_margins(domain).min() >= -1e-9
    ranks = [MODE_RANK[m] for m in trace.merged_modes()]
    assert ranks == sorted(ranks)  # s → j → vw/v, never back


# --- the issue's example ---------------------------------------------------------------------------------------
def test_issue_triangle_certifies_and_settles():
    fast = certify(TRIANGLE, TRIANGLE_GOAL, FAST)
    paper = certify(TRIANGLE, TRIANGLE_GOAL, PAPER)
    assert all(ch.passed for ch in fast.checks) and fast.design != "linear"
    for x0 in ((0.2, 0.02, 0.01), (0.02, 0.2, -0.01), (0.1, 0.1, 0.0)):
        times = []
        for c in (paper, fast):
            trace = simulate(HybridController(c), x0, (0.0, 0.0, 0.0), 1.5, 1e-4)
            assert trace.boundary_margins(TRIANGLE).min() >= 0.0 and trace.upsilon.max() <= 1.0 + 1e-9
            times.append(trace.settled_at(TRIANGLE_GOAL))
        assert times[1] is not None and times[1] < times[0]


def test_paper_certificate_is_bit_identical_and_labelled():
    c = certify(BOX, (0.0, 0.0, 0.0))
    assert c.vstar_scale == pytest.approx(0.595921191668702, rel=1e-12) and c.slab == 0.002
    assert c.design == "eq. (9)" and c.as_dict()["field"] == "paper" and c.as_dict()["field_requested"] == "paper"


def test_box_takes_the_direct_field():
    c = certify(BOX, (0.0, 0.0, 0.0), FAST)
    assert c.design == "direct" and c.slab == 0.002 and c.vstar_scale == 1.0
    assert c.vstar == pytest.approx((0.98, 0.98, 0.49), rel=1e-9)  # sup ‖v̂‖_V / √V_j: one axis at a time
    assert c.speed_bound <= 0.98 and c.speed_bound + 4 * max(c.eps_w, c.r_v) <= 1.0  # (3) on 𝒩_v ∪ 𝒩_w
    assert figure_of_merit(c.field, BOX, FAST) < 0.9 * figure_of_merit(certify_separable(BOX, (0, 0, 0)).field, BOX,
                                                                        FAST)


def certify_separable(domain, goal):
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(certify_module, "direct_rung", lambda *args: None)
        return certify(domain, goal, FAST)


def test_box_keeps_the_designed_separable_field(separable_only):
    c = certify(BOX, (0.0, 0.0, 0.0), FAST)
    assert c.design == "design" and c.slab == 0.002
    assert c.vstar == pytest.approx((0.6472735767735218, 0.6472735767735218, 0.12945471535470435), rel=1e-9)


def test_fast_keeps_the_candidate_with_the_smaller_merit(monkeypatch):
    """`field = "fast"` compares the direct field with the separable ladder's rung by `figure_of_merit` (the review
    found the ladder returning the direct field first, so the direct field was compared with itself): with the
    direct field's merit made the worst, the separable rung is kept, as certified without the direct field."""
    separable = certify_separable(BOX, (0.0, 0.0, 0.0))
    merit = certify_module.figure_of_merit
    monkeypatch.setattr(certify_module, "figure_of_merit", lambda field, domain, params: (
        merit(field, domain, params) if getattr(field, "separable", True) else math.inf))
    c = certify(BOX, (0.0, 0.0, 0.0), FAST)
    assert c.design == separable.design == "design" and c.field.separable
    assert c.vstar == separable.vstar and c.eps_v == separable.eps_v and c.slab == separable.slab


# --- the rigorous (21) bound --------------------------------------------------------------------------------------
def slab_samples(domain, face, slab, n=20000, seed=0):
    """Uniform points of {x ∈ 𝒫 : β_face(x) ≤ slab} (by rejection)."""
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = domain.shapely_polygon().bounds
    X = np.column_stack([rng.uniform(minx, maxx, 40 * n), rng.uniform(miny, maxy, 40 * n), np.zeros(40 * n)])
    beta = domain.beta(X)
    keep = np.all(beta >= 0.0, axis=1) & (beta[:, face] <= slab)
    return X[keep][:n]


@pytest.mark.parametrize("slab", [0.0, 0.002, 0.01])
def test_monotone_bound_is_below_every_sample(slab):
    domain = ConvexDomain.from_polygon([[0, 0], [0.3, 0], [0.24, 0.09], [0.05, 0.12]], (-0.02, 0.02))
    goal = (0.12, 0.05, 0.0)
    field = design_field(FAST, goal, domain).scaled(0.9)
    value, face, point = monotone_inward_infimum(domain, field, slab)
    assert value > 0.0 and 0 <= face < domain.face_count and len(point) == 3
    poly = np.asarray(domain.polygon)
    for i in range(len(poly)):
        if slab > 0.0:
            P = slab_samples(domain, i, slab, 4000, seed=i)
        else:  # the face itself
            t = np.linspace(0.0, 1.0, 20001)[:, None]
            P = np.column_stack([poly[i] + t * (poly[(i + 1) % len(poly)] - poly[i]), np.zeros(len(t))])
        assert len(P) > 100
        vals = field.velocity(P + np.array([0.0, 0.0, goal[2]]))[:, :2] @ domain.normals[i][:2]
        assert vals.min() >= value - 1e-12


def test_monotone_bound_finds_a_real_counterexample():
    # a 30° triangle whose hypotenuse makes any two saturated axes tangent: the isotropic field points out there
    domain = ConvexDomain.from_polygon([[0, 0], [0.3, 0], [0.3, 0.1732]], (-0.02, 0.02))
    goal = (0.2, 0.058, 0.0)
    field = FastField(goal, (0.66, 0.66, 0.08), (28.0, 28.0, 2.8), (320.0, 320.0, 320.0))
    value, face, point = monotone_inward_infimum(domain, field, 0.0)
    assert value < 0.0 and face == 2
    assert domain.margin(point) >= -1e-9
    assert float(field.velocity(np.array(point))[:2] @ domain.normals[face][:2]) == pytest.approx(value)


# --- the ladder and its rungs -------------------------------------------------------------------------------------
def rotated_corridor():
    turn = math.radians(30.0)
    c, s = math.cos(turn), math.sin(turn)
    rot = [(x * c - y * s, x * s + y * c) for x, y in [(0, 0), (0.5, 0), (0.5, 0.06), (0, 0.06)]]
    return ConvexDomain.from_polygon(rot, (-0.02, 0.02)), (0.03 * c - 0.03 * s, 0.03 * s + 0.03 * c, 0.0)


def test_rotated_corridor_is_refused_by_the_paper_field_and_certified_by_the_fast_one():
    domain, goal = rotated_corridor()
    with pytest.raises(CertificationError, match=r"\(21\)"):
        certify(domain, goal, PAPER)
    c = certify(domain, goal, FAST)
    assert all(ch.passed for ch in c.checks) and c.design == "direct"
    separable = certify_separable(domain, goal)
    assert all(ch.passed for ch in separable.checks) and separable.design.startswith("balanced, braking")


def test_linear_rung_is_exactly_linear_and_always_inward(monkeypatch, separable_only):
    domain, goal = rotated_corridor()
    f = linear_field(goal, FAST, domain, 0.95)
    X = np.array([[*p, t] for p in domain.polygon for t in domain.theta])
    gain = f.gain[0]
    assert f.gain[1] == f.gain[2] == gain and gain <= 0.4 * FAST.k
    assert np.array_equal(f.velocity(X), -gain * (X - np.asarray(goal)))  # bit-exact: the saturation rounds to 1
    assert np.array_equal(f.slope(X), np.full(X.shape, -gain))
    # the ladder's last rung: with no other rung, certify falls back to it, and every check passes
    monkeypatch.setattr(certify_module, "fast_rungs", lambda designed, domain, params: [])
    c = certify(domain, goal, FAST)
    assert c.design == "linear" and c.field == f and all(ch.passed for ch in c.checks)
    assert c.speed_bound <= 0.95 and c.slab == pytest.approx(0.1 * min(domain.inradius_xy(), domain.margin(goal)))
    # (21) with the analytic margin K (β_i(x*) − b) on every translation face
    assert monotone_inward_infimum(domain, f, c.slab)[0] >= 0.9 * gain * domain.margin(goal) * 0.999


def test_rungs_are_ordered_by_merit_and_share_their_base():
    designed = design_field(FAST, TRIANGLE_GOAL, TRIANGLE)
    rungs = fast_rungs(designed, TRIANGLE, FAST)
    labels = [label for label, _, _ in rungs]
    assert "design" in labels and "balanced" in labels and len(set(labels)) == len(labels)
    for _, field, base in rungs:
        assert all(b >= a - 1e-15 for a, b in zip(field.accel, base.accel, strict=True))
        assert field.vstar == base.vstar and field.gain == base.gain
        # the base is at least as fast everywhere, so its fitted scale fits the rung (3)
        X = np.column_stack([np.linspace(-0.05, 0.2, 400), np.linspace(-0.05, 0.2, 400), np.zeros(400)])
        X += np.asarray(TRIANGLE_GOAL)
        assert np.all(np.abs(field.velocity(X)) <= np.abs(base.velocity(X)) + 1e-15)
    assert len(rest_starts(TRIANGLE, TRIANGLE_GOAL)) >= 9 + 3 + 3


# --- field = "auto" -------------------------------------------------------------------------------------------
def test_auto_reports_the_family_it_chose():
    for domain, goal in ((BOX, (0.0, 0.0, 0.0)), (TRIANGLE, TRIANGLE_GOAL), AREAS["30° triangle"]):
        c = certify(domain, goal, AUTO)
        d = c.as_dict()
        assert d["field_requested"] == "auto" and d["field"] in ("paper", "fast") and d["field"] == c.params.field
        candidates = [x for x in (certifies(domain, goal, PAPER), certifies(domain, goal, FAST)) if x is not None]
        best = min(figure_of_merit(x.field, domain, x.params) for x in candidates)
        assert figure_of_merit(c.field, domain, c.params) == best
        controller = HybridController(c)
        assert controller.classify(goal, (0.0, 0.0, 0.0)) is not None
    assert certify(*AREAS["30° triangle"], AUTO).params.field == "fast"  # the paper's field is refused there


def test_layout_tables_accept_auto_and_refuse_unknown_families():
    assert parse_params({}, {"field": "auto"}, "x.toml").field == "auto"
    assert parse_params({}, {"field": "fast"}, "x.toml").field == "fast"
    with pytest.raises(LayoutError, match="'slow' is not one of 'paper', 'fast', 'auto'"):
        parse_params({}, {"field": "slow"}, "x.toml")


# --- the bench ------------------------------------------------------------------------------------------------
def test_extended_suite_runs_with_zero_violations():
    assert EXTENDED_SUITE[: len(SUITE)] == tuple(("box", *row) for row in SUITE)  # issue #3's suite unchanged
    result = run_extended("fast", duration=1.0)
    assert result["violations"] == 0 and result["unsettled"] == 0 and result["refused"] == 0
    assert result["median_ratio"] <= 1.5 and result["worst_ratio"] <= 2.0  # issue #3's goals hold on it
    sharp = tuple(row for row in EXTENDED_SUITE if row[0] == "30° triangle")
    paper = run_extended("paper", duration=0.01, suite=sharp)
    assert paper["refused"] == len(sharp) == 3 and paper["areas"]["30° triangle"]["refused"].startswith("(21)")
    report = targets({"fast": result})
    assert len(report) == 6 and all(isinstance(ok, bool) for _, ok in report)
    assert report[2][1] and report[5][1]  # zero violations on both suites
