"""A leg's trajectory is computed with the join's dead-beat caps (the control period): without them the join
controller at this state on the grid alternates ±37 m/s² every period and never settles (found by a fleet run)."""

from __future__ import annotations

from minifab.agents.fleet.trajectories import compute_trajectory
from minifab.control.hybrid import HybridController
from minifab.layouts.loader import bundled_layout, load_layout

X0 = (1.0007968871695687, 0.8800000209713779, 0.0)
V0 = (-0.018479586642804764, -1.24e-06, 0.0)


def test_join_near_rest_settles_at_the_control_period():
    certificate = load_layout(bundled_layout("grid")).station("e1").certificate
    bare = HybridController(certificate)
    assert bare.in_domain(X0, V0)
    assert abs(bare.step(X0, V0).u[0]) > 30.0  # the bare join's full-envelope kick at a near-rest state
    trajectory = compute_trajectory(certificate, X0, V0, 1e-3)
    assert trajectory.steps < 5_000  # about 0.6 s; the bare join chattered for the whole 60 s limit
    assert min(trajectory.margins) >= 0.0  # inside the area's domain all along
