"""Time-optimal lower bounds on the settle time (issue 3): per-axis bang-coast-bang times and the ‖x* − x₀‖_V bound."""

from __future__ import annotations

import math

import numpy as np

from minifab.control.params import DEFAULT_PARAMS, ControllerParams

__all__ = ["axis_minimum_time", "lower_bound"]


def axis_minimum_time(error: float, speed: float, accel: float, vmax: float) -> float:
    """Minimum time to bring one axis from error e, velocity ẋ to (0, 0) with |u| ≤ A, |ẋ| ≤ v_max.

    Parameters
    ----------
    error : float
        The error e = x − x*.
    speed : float
        The velocity ẋ.
    accel : float
        The acceleration bound A > 0.
    vmax : float
        The speed bound v_max > 0.

    Returns
    -------
    float
        The bang-coast-bang minimum time (s).
    """
    d, v = -error, speed  # displacement still to go, and the velocity along it
    if d < 0.0:
        d, v = -d, -v
    if v < 0.0:  # moving away: stop first (distance v²/2A the wrong way), then a rest-to-rest move
        return -v / accel + axis_minimum_time(-(d + v * v / (2.0 * accel)), 0.0, accel, vmax)
    stopping = v * v / (2.0 * accel)
    if stopping > d:  # overshoot unavoidable: stop, then come back from rest
        return v / accel + axis_minimum_time(stopping - d, 0.0, accel, vmax)
    peak = math.sqrt(accel * d + 0.5 * v * v)
    if peak <= vmax:
        return (peak - v) / accel + peak / accel
    cruise = d - (vmax * vmax - v * v) / (2.0 * accel) - vmax * vmax / (2.0 * accel)
    return (vmax - v) / accel + vmax / accel + cruise / vmax


def lower_bound(x0, v0, goal, params: ControllerParams = DEFAULT_PARAMS) -> float:
    """max(per-axis bang-coast-bang minimum times, ‖x* − x₀‖_V).

    Parameters
    ----------
    x0 : sequence of 3 float
        The start state.
    v0 : sequence of 3 float
        The start velocity.
    goal : sequence of 3 float
        The goal x*.
    params : ControllerParams, optional
        The envelope (per-axis limits) and velocity norm V (Table 1 defaults).

    Returns
    -------
    float
        A lower bound on the settle time (s).
    """
    A = params.envelope.axis_limits()
    V = np.asarray(params.velocity_norm)
    e = np.asarray(x0, dtype=float) - np.asarray(goal, dtype=float)
    per_axis = max(axis_minimum_time(float(e[j]), float(v0[j]), float(A[j]), 1.0 / math.sqrt(V[j])) for j in range(3))
    return max(per_axis, float(np.sqrt(np.sum(V * e * e))))
