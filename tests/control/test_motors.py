"""The four-motor model: zonotope envelope vs Table 1, allocation, skew derating and rotation (docs/plant.md)."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.control.envelope import TABLE1_ENVELOPE, TABLE1_FACES, Envelope
from minifab.control.errors import ControlError
from minifab.control.motors import SKEW_ZERO, MotorGeometry, SkewDerating
from minifab.control.plant import MotorDrive, PlantConfig, derated_envelope, rotation_factor

positive = st.floats(0.5, 2.0)


def as_set(q):
    return sorted(tuple(round(c, 12) for c in row) for row in np.asarray(q))


def test_default_geometry_reproduces_table1_axis_and_angle_faces_exactly():
    q = MotorGeometry().envelope().q
    table = np.asarray(TABLE1_FACES)
    axis = [row for row in q if abs(row[2]) < 1e-15]
    mixed = [row for row in q if abs(row[2]) > 0]
    assert as_set(axis) == as_set(table[:4])  # ±0.027 x, ±0.027 y: exact
    assert len(mixed) == 8
    for row in mixed:
        assert abs(row[2]) == pytest.approx(8.93e-4, rel=1e-12)  # θ coefficient: exact
        assert abs(row[0]) == pytest.approx(0.0135, rel=1e-12) and abs(row[1]) == pytest.approx(0.0135, rel=1e-12)
        assert abs(abs(row[0]) - 0.014) <= 0.0005 + 1e-15  # within half a unit of Table 1's last printed digit
    signs = {tuple(np.sign(r)) for r in mixed}
    assert signs == set(itertools.product((1.0, -1.0), repeat=3))


@settings(max_examples=30)
@given(st.tuples(positive, positive), st.tuples(positive, positive), positive, positive)
def test_mixed_face_identity_rules_out_table1s_0014(forces, offsets, mass, inertia):
    """With Table 1's symmetry (equal limits within each motor pair), every four-motor courier has
    q_mixed,x/q_axis,x + q_mixed,y/q_axis,y = 1; Table 1's printed faces would give 2·0.014/0.027 = 1.037."""
    fx, fy = 25 * forces[0], 25 * forces[1]
    g = MotorGeometry((fx, fx, fy, fy), tuple(0.05 * d for d in offsets), 1.35 * mass, 4.465e-3 * inertia)
    q = g.envelope().q
    qx = max(r[0] for r in q if abs(r[1]) < 1e-15 and abs(r[2]) < 1e-15)
    qy = max(r[1] for r in q if abs(r[0]) < 1e-15 and abs(r[2]) < 1e-15)
    for r in q:
        if abs(r[2]) > 0:
            assert abs(r[0]) / qx + abs(r[1]) / qy == pytest.approx(1.0, rel=1e-9)
    assert 0.014 / 0.027 * 2 > 1.03


def test_table1_envelope_is_inside_the_default_plant_envelope():
    plant = MotorGeometry().envelope()
    rng = np.random.default_rng(0)
    u = rng.normal(size=(20000, 3)) * [1.0, 1.0, 30.0]
    assert np.all(np.max(u @ plant.q.T, axis=1) <= np.max(u @ TABLE1_ENVELOPE.q.T, axis=1) + 1e-15)


@settings(max_examples=40)
@given(st.tuples(positive, positive, positive, positive), st.tuples(positive, positive), positive, positive,
       st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)))
def test_allocation_attains_the_envelope_gauge(forces, offsets, mass, inertia, direction):
    """The least max|f_k|/F_k that produces a equals Υ(a): the envelope is exactly the image of the force box."""
    g = MotorGeometry(tuple(25 * f for f in forces), tuple(0.05 * d for d in offsets), 1.35 * mass, 4.465e-3 * inertia)
    env = g.envelope()
    a = np.array(direction) * [40.0, 40.0, 1000.0]
    drive = MotorDrive(g)
    s = drive.relative_forces(a)
    assert drive.acceleration(s * np.asarray(g.force_limits)) == pytest.approx(a, abs=1e-9 * (1 + np.abs(a).max()))
    assert np.max(np.abs(s)) == pytest.approx(env.upsilon(a), rel=1e-9, abs=1e-12)


def test_every_face_is_touched_by_a_corner_of_the_force_box():
    g = MotorGeometry((20.0, 30.0, 25.0, 22.0), (0.04, 0.06), 1.2, 5e-3)
    values = g.vertex_accelerations() @ g.envelope().q.T
    assert values.max() == pytest.approx(1.0)
    assert np.all(values.max(axis=0) == pytest.approx(1.0))


def test_degenerate_geometry_is_refused():
    with pytest.raises(ControlError):
        MotorGeometry(offsets=(0.0, 0.05))
    with pytest.raises(ControlError):
        MotorGeometry(force_limits=(1.0, 1.0, 1.0))


@pytest.mark.parametrize("law", ["cos", "linear", "sinc"])
def test_derating_laws(law):
    d = SkewDerating(law)
    assert d.factor(0.0) == 1.0
    assert d.factor(SKEW_ZERO) == 0.0 and d.factor(-SKEW_ZERO) == 0.0 and d.factor(2 * SKEW_ZERO) == 0.0
    assert pytest.approx(math.radians(1.8)) == SKEW_ZERO
    thetas = np.linspace(0, SKEW_ZERO, 200)
    f = [d.factor(t) for t in thetas]
    assert all(a >= b for a, b in itertools.pairwise(f))
    assert all(d.factor(t) == d.factor(-t) for t in thetas)
    assert SkewDerating("cos").factor(SKEW_ZERO / 2) == pytest.approx(math.cos(math.pi / 4))


def test_derated_envelope_and_refusal_at_the_skew_limit():
    plant = PlantConfig()
    env, f, c_rot = derated_envelope(plant, (-0.02, 0.01))
    assert f == pytest.approx(math.cos(math.pi / 2 * 0.02 / SKEW_ZERO))
    assert 1.0 < c_rot < 1.05
    assert np.allclose(env.q, plant.envelope().q * c_rot / f)
    with pytest.raises(ControlError, match="skew"):
        derated_envelope(plant, (-0.04, 0.04))


@settings(max_examples=40)
@given(st.floats(-0.02, 0.02), st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)))
def test_derated_commands_are_feasible_at_every_angle_in_the_bounds(theta, direction):
    """Υ_d(u) ≤ 1 ⇒ the body-frame command R(−θ)u is within the motors' derated capability f(θ)."""
    plant = PlantConfig()
    env, _, _ = derated_envelope(plant, (-0.02, 0.02))
    u = np.array(direction, dtype=float)
    if not np.any(u):
        return
    u = u / env.upsilon(u)  # on the derated envelope's boundary
    c, s = math.cos(theta), math.sin(theta)
    body = np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1], u[2]])
    assert plant.envelope().upsilon(body) <= plant.derating.factor(theta) + 1e-12
    assert rotation_factor(PlantConfig(rotate=False), 0.02) == 1.0


def test_envelope_type_is_the_controller_envelope():
    assert isinstance(MotorGeometry().envelope(), Envelope)
