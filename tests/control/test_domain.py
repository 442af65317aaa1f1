"""Eqs. (5)–(7): the convex domain and its validation."""

import numpy as np
import pytest

from minifab.control.domain import ConvexDomain
from minifab.control.errors import DomainError

SQUARE = [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]


def test_box_faces():
    d = ConvexDomain.from_polygon(SQUARE, (-0.02, 0.02))
    assert d.face_count == 6
    assert np.allclose(np.linalg.norm(d.normals, axis=1), 1.0)
    assert d.beta([0.05, 0.06, 0.01]) == pytest.approx([0.16, 0.05, 0.04, 0.15, 0.03, 0.01])
    assert d.contains([0.1, 0.1, 0.02])
    assert not d.contains([0.1001, 0.0, 0.0])
    # distinct normals (eq. 6): l_iᵀl_j ≠ 1
    dots = d.normals @ d.normals.T
    assert np.all(dots[~np.eye(6, dtype=bool)] < 1 - 1e-9)


def test_orientation_does_not_matter():
    a = ConvexDomain.from_polygon(SQUARE, (-0.01, 0.01))
    b = ConvexDomain.from_polygon(SQUARE[::-1], (-0.01, 0.01))
    for x in np.random.default_rng(0).uniform(-0.12, 0.12, (50, 3)):
        assert a.margin(x) == pytest.approx(b.margin(x))


def test_batch_beta():
    d = ConvexDomain.from_polygon(SQUARE, (-0.02, 0.02))
    X = np.random.default_rng(1).uniform(-0.1, 0.1, (7, 3))
    assert d.beta(X).shape == (7, 6)
    assert np.allclose(d.beta(X)[3], d.beta(X[3]))


@pytest.mark.parametrize(
    ("polygon", "theta", "message"),
    [
        ([[0, 0], [1, 0], [0.2, 0.2], [0, 1]], (-0.01, 0.01), "not convex"),
        ([[0, 0], [1, 1], [1, 0], [0, 1]], (-0.01, 0.01), "self-intersecting"),
        ([[0, 0], [1, 0], [2, 0]], (-0.01, 0.01), "degenerate|invalid"),
        ([[0, 0], [0.5, 0], [1, 0], [1, 1], [0, 1]], (-0.01, 0.01), "collinear"),
        ([[0, 0], [1, 0]], (-0.01, 0.01), "at least 3"),
        (SQUARE, (0.01, -0.01), "θ_min < θ_max"),
    ],
)
def test_rejected(polygon, theta, message):
    with pytest.raises(DomainError, match=message):
        ConvexDomain.from_polygon(polygon, theta)
