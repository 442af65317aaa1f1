"""`HybridController.rollout_velocity`: the fused Φ_V loop (eq. 11 under the zero-order hold of eq. 1) gives
bit-for-bit the numbers of `step` and the update in a loop, and the same mode and saturation count."""

import dataclasses
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.control.certify import certify
from minifab.control.chain import settled
from minifab.control.domain import ConvexDomain
from minifab.control.field import PaperField
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
CERT = certify(BOX, (0.01, -0.02, 0.0))
DT = 1e-3

positions = st.tuples(st.floats(-0.09, 0.09), st.floats(-0.09, 0.09), st.floats(-0.015, 0.015))
velocities = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.05, 0.05))


def stepped(controller, x, v, steps, goal=CERT.goal):
    """The reference: `step` and the ZOH update of eq. (1), as the fleet's trajectories did before the fused loop."""
    half = 0.5 * DT * DT
    xs, vs, modes = [], [], []
    for _ in range(steps):
        if settled(x, v, goal):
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


def run(cert, x, v):
    """Into Φ_V by `step`, then `step` against `rollout_velocity` to the goal: (equal, steps)."""
    ref, fused = HybridController(cert, DT), HybridController(cert, DT)
    while ref.mode not in ("v", "vw"):
        if settled(x, v, cert.goal):
            return None
        lead = stepped(ref, x, v, 1, cert.goal)
        stepped(fused, x, v, 1, cert.goal)
        x, v = lead[0][-1], lead[1][-1]
    expected = stepped(ref, x, v, 20000, cert.goal)
    got = fused.rollout_velocity(x, v, DT, lambda a, b: settled(a, b, cert.goal), 20000)
    return got == expected and fused.mode == ref.mode and fused.saturations == ref.saturations, len(expected[2])


def test_a_field_that_is_not_separable_is_refused():
    """The fast field is not separable (``flow`` gives v̂ and Dv̂ ẋ): the fused loop refuses it, and the fleet's
    trajectories step such a leg as before."""
    cert = certify(BOX, (0.01, -0.02, 0.0), ControllerParams(field="fast"))
    controller = HybridController(cert, DT)
    assert not controller.separable and not controller.rolls_out
    controller.mode = "v"
    with pytest.raises(ValueError, match="separable"):
        controller.rollout_velocity((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT, lambda a, b: False, 10)


def test_a_field_s_own_axis_pair_is_the_one_the_fused_loop_calls():
    class Sub(PaperField):
        def axis_pair(self, j, e):  # the same arithmetic through an override: the loop calls the field's method
            return PaperField.axis_pair(self, j, e)

    base = certify(BOX, (0.01, -0.02, 0.0))
    f = base.field
    cert = dataclasses.replace(base, velocity_field=Sub(f.goal, f.alpha, f.vstar))
    assert HybridController(cert, DT)._pair.__func__ is Sub.axis_pair
    rnd = random.Random(5)
    n = 0
    for _ in range(15):
        x = (rnd.uniform(-.09, .09), rnd.uniform(-.09, .09), rnd.uniform(-.015, .015))
        v = (rnd.uniform(-.3, .3), rnd.uniform(-.3, .3), rnd.uniform(-.05, .05))
        r = run(cert, x, v)
        if r is not None:
            assert r[0], r
            n += 1
    assert n > 10
