"""Whole runs: the paper's cases A and B, and the invariants over random areas, goals and starts."""

import numpy as np
from hypothesis import assume, given, settings

from minifab.agents.viz.figures.paper import BOX, FIGURE3_RUNS, GOAL
from minifab.control.certify import certify
from minifab.control.errors import CertificationError
from minifab.control.hybrid import HybridController
from minifab.control.simulate import simulate

from .strategies import areas, states_in

TOL = 1e-9


def check_run(certificate, trace):
    """(2), (3), (5) within floating-point tolerance, and monotone switching."""
    assert trace.upsilon.max() <= 1.0 + TOL
    assert trace.velocity_norms(certificate.params.velocity_norm).max() <= 1.0 + 1e-6
    assert trace.boundary_margins(certificate.domain).min() >= -TOL
    rank = {"s": 0, "j": 1, "vw": 2, "v": 3}
    codes = [rank[c] for c in trace.merged_modes()]
    assert codes == sorted(codes), trace.merged_modes()


# The paper's Figure 3 starts are in Φ_J's domain with Σδ > HANDOVER_DELTA: activation runs Φ_S's proven stop
# first and hands over to Φ_J at `join_accepts` (Σδ < 1 alone is not invariant beside acute corners).
def test_case_a_stop_then_join_then_vw_then_v():
    c = certify(BOX, GOAL)
    tr = simulate(HybridController(c), *FIGURE3_RUNS["A"], 0.8, 1e-4)
    assert tr.merged_modes() == ["s", "j", "vw", "v"]
    check_run(c, tr)
    assert tr.settled_at(GOAL) is not None


def test_case_b_stop_then_v():
    c = certify(BOX, GOAL)
    tr = simulate(HybridController(c), *FIGURE3_RUNS["B"], 0.8, 1e-4)
    assert tr.merged_modes() == ["s", "v"]  # Φ_S brakes (ζ > 1) until the state enters 𝒩_v
    check_run(c, tr)
    assert tr.settled_at(GOAL) is not None


def test_case_c_stops_then_steers():
    c = certify(BOX, GOAL)
    tr = simulate(HybridController(c), *FIGURE3_RUNS["C"], 0.8, 1e-4)
    assert tr.merged_modes()[:2] == ["s", "j"]
    join = [i for i, m in enumerate(tr.modes) if m == "j"]
    assert np.any(tr.sigmas[join, 3] > 0)  # the join steers what the stop left of w
    check_run(c, tr)


@settings(max_examples=40)
@given(areas().flatmap(lambda dg: states_in(dg[0]).map(lambda s: (dg, s))))
def test_random_areas_and_starts(case):
    (domain, goal), (x0, v0) = case
    try:
        certificate = certify(domain, goal)
    except CertificationError:
        assume(False)
    controller = HybridController(certificate)
    assume(controller.classify(x0, v0) is not None)
    trace = simulate(controller, x0, v0, 2.0, 2e-4)
    check_run(certificate, trace)
    assert trace.settled_at(goal) is not None, (trace.final_x, trace.final_v)
