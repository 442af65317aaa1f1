"""`compute_trajectory` with the fused Φ_V loop against the loop of `step` it replaced: whole legs, bit for bit."""
import random

import numpy as np

from minifab.agents.fleet import trajectories as tr
from minifab.control.certify import certify
from minifab.control.chain import settled
from minifab.control.domain import ConvexDomain
from minifab.control.hybrid import HybridController

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
CERT = certify(BOX, (0.01, -0.02, 0.0))
DT = 1e-3


def stepped(certificate, x0, v0, dt):
    controller = HybridController(certificate, dt)
    goal = certificate.goal
    x, v = [float(c) for c in x0], [float(c) for c in v0]
    half = 0.5 * dt * dt
    xs, vs, modes = [tuple(x)], [tuple(v)], []
    while not settled(x, v, goal):
        out = controller.step(x, v)
        u = out.u
        modes.append(tr._MODE_INDEX[out.mode])
        x = [x[0] + v[0] * dt + half * u[0], x[1] + v[1] * dt + half * u[1], x[2] + v[2] * dt + half * u[2]]
        v = [v[0] + dt * u[0], v[1] + dt * u[1], v[2] + dt * u[2]]
        xs.append(tuple(x))
        vs.append(tuple(v))
    return np.asarray(xs), np.asarray(vs), [*modes, tr._MODE_INDEX["s"]]


def test_fused_legs_are_the_stepped_legs():
    rnd = random.Random(11)
    for _ in range(10):
        x = (rnd.uniform(-.09, .09), rnd.uniform(-.09, .09), rnd.uniform(-.015, .015))
        v = (rnd.uniform(-.3, .3), rnd.uniform(-.3, .3), rnd.uniform(-.05, .05))
        new = tr.compute_trajectory(CERT, x, v, DT)
        ox, ov, om = stepped(CERT, x, v, DT)
        assert np.array_equal(new.x, ox) and np.array_equal(new.v, ov) and list(new.modes) == om
