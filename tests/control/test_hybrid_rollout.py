"""`HybridController.rollout_velocity`: the fused Φ_V loop (eq. 11 under the zero-order hold of eq. 1) gives
bit-for-bit the numbers of `step` and the update in a loop, and the same mode and saturation count."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.control.certify import certify
from minifab.control.chain import settled
from minifab.control.domain import ConvexDomain
from minifab.control.hybrid import HybridController

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
CERT = certify(BOX, (0.01, -0.02, 0.0))
DT = 1e-3

positions = st.tuples(st.floats(-0.09, 0.09), st.floats(-0.09, 0.09), st.floats(-0.015, 0.015))
velocities = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.05, 0.05))


def stepped(controller, x, v, steps):
    """The reference: `step` and the ZOH update of eq. (1), as the fleet's trajectories did before the fused loop."""
    half = 0.5 * DT * DT
    xs, vs, modes = [], [], []
    for _ in range(steps):
        if settled(x, v, CERT.goal):
            break
        out = controller.step(x, v)
        u = out.u
        modes.append(out.mode)
        x = (x[0] + v[0] * DT + half * u[0], x[1] + v[1] * DT + half * u[1], x[2] + v[2] * DT + half * u[2])
        v = (v[0] + DT * u[0], v[1] + DT * u[1], v[2] + DT * u[2])
        xs.append(x)
        vs.append(v)
    return xs, vs, modes


@settings(max_examples=60, deadline=None)
@given(positions, velocities, st.integers(1, 3000))
def test_the_fused_loop_gives_the_same_numbers_as_step(x, v, steps):
    reference, fused = HybridController(CERT, DT), HybridController(CERT, DT)
    # bring both into Φ_V the same way (the first steps may be the join's)
    for _ in range(3000):
        if reference.mode in ("v", "vw") or settled(x, v, CERT.goal):
            break
        lead = stepped(reference, x, v, 1)
        stepped(fused, x, v, 1)
        if not lead[0]:
            break
        x, v = lead[0][-1], lead[1][-1]
    if reference.mode not in ("v", "vw"):
        return
    expected = stepped(reference, x, v, steps)
    got = fused.rollout_velocity(x, v, DT, lambda a, b: settled(a, b, CERT.goal), steps)
    assert got == expected  # exact equality: the same floating-point operations in the same order
    assert fused.mode == reference.mode and fused.saturations == reference.saturations


def test_the_fused_loop_refuses_a_controller_outside_the_velocity_mode():
    with pytest.raises(ValueError, match="Φ_V"):
        HybridController(CERT, DT).rollout_velocity((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT, lambda a, b: False, 10)
