"""Eqs. (9)–(10): γ, its gradient and Hessian, v̂ = −V* Dγᵀ and Dv̂."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.control.field import PAPER_FF_PEAK, PaperField

FIELD = PaperField((0.01, -0.02, 0.001), (0.05, 0.02, 0.01), (1.0, 1.0, 0.5))
points = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.03, 0.03))


@given(points)
def test_gradient_matches_finite_differences(x):
    x = np.array(x)
    h = 1e-7
    num = [(FIELD.gamma(x + h * e) - FIELD.gamma(x - h * e)) / (2 * h) for e in np.eye(3)]
    assert FIELD.gamma_gradient(x) == pytest.approx(num, abs=1e-5)


@given(points)
def test_gradient_bounded_hessian_positive(x):
    assert np.all(np.abs(FIELD.gamma_gradient(x)) < 1.0)
    assert np.all(np.diag(FIELD.gamma_hessian(x)) > 0)
    assert FIELD.gamma(x) >= 0


@given(points)
def test_field_is_minus_vstar_gradient(x):
    assert FIELD.velocity(x) == pytest.approx(-np.array(FIELD.vstar) * FIELD.gamma_gradient(x))
    assert FIELD.jacobian(x) == pytest.approx(-np.diag(FIELD.vstar) @ FIELD.gamma_hessian(x))
    for j in range(3):
        e = x[j] - FIELD.goal[j]
        assert FIELD.axis_velocity(j, e) == pytest.approx(FIELD.velocity(x)[j])
        assert FIELD.axis_slope(j, e) == pytest.approx(FIELD.slope(x)[j])


def test_field_zero_at_goal_and_slope_bound():
    assert np.allclose(FIELD.velocity(FIELD.goal), 0.0)
    assert FIELD.slope(FIELD.goal) == pytest.approx(-FIELD.max_abs_slope())


def test_feedforward_peak_location():
    # |v̂_j ∂v̂_j/∂x_j| peaks at |e| = (√(5/3) − 1) α_j.
    alpha = FIELD.alpha[0]
    es = np.linspace(0, 5 * alpha, 20001)
    X = np.zeros((len(es), 3))
    X[:, 0] = es + FIELD.goal[0]
    ff = np.abs(FIELD.velocity(X)[:, 0] * FIELD.slope(X)[:, 0])
    assert es[np.argmax(ff)] == pytest.approx(PAPER_FF_PEAK * alpha, rel=1e-3)
