"""Eq. (4): the envelope Υ, Table 1's faces, and the gauge properties the controllers rely on."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.control.envelope import TABLE1_ENVELOPE, TABLE1_FACES, Envelope
from minifab.control.errors import ControlError

vec = st.tuples(*(st.floats(-50, 50) for _ in range(3)))


def test_table1_faces():
    q = np.asarray(TABLE1_FACES)
    assert q.shape == (12, 3)
    assert {tuple(r) for r in q[:4]} == {(0.027, 0, 0), (-0.027, 0, 0), (0, 0.027, 0), (0, -0.027, 0)}
    assert np.allclose(np.abs(q[4:]), [0.014, 0.014, 8.93e-4])
    assert len({tuple(np.sign(r)) for r in q[4:]}) == 8


def test_pure_axis_limits():
    # Υ(a e_x) = max(0.027 a, 0.014 a) → the largest pure x acceleration is 1/0.027 ≈ 37 m/s².
    assert TABLE1_ENVELOPE.upsilon([1 / 0.027, 0, 0]) == pytest.approx(1.0)
    assert TABLE1_ENVELOPE.axis_limits()[0] == pytest.approx(1 / 0.027)
    assert TABLE1_ENVELOPE.axis_limits()[2] == pytest.approx(1 / (0.014 * 0 + 8.93e-4))


@given(vec, st.floats(0, 10))
def test_positive_homogeneity(u, s):
    assert TABLE1_ENVELOPE.upsilon(np.array(u) * s) == pytest.approx(s * TABLE1_ENVELOPE.upsilon(u), abs=1e-9)


@given(vec, vec)
def test_subadditivity(u, w):
    e = TABLE1_ENVELOPE
    assert e.upsilon(np.add(u, w)) <= e.upsilon(u) + e.upsilon(w) + 1e-12


@given(vec)
def test_max_acceleration_on_boundary(u):
    if np.linalg.norm(u) < 1e-6:
        return
    assert TABLE1_ENVELOPE.upsilon(TABLE1_ENVELOPE.max_acceleration(u)) == pytest.approx(1.0)
    assert TABLE1_ENVELOPE.upsilon(u) > 0


def test_invalid_envelopes_rejected():
    with pytest.raises(ControlError, match="12 faces"):
        Envelope(TABLE1_FACES[:11])
    with pytest.raises(ControlError, match="unbounded"):
        Envelope(tuple((abs(a), abs(b), abs(c)) for a, b, c in TABLE1_FACES))
