"""Exact zero-order-hold simulation of ẍ = u (eq. 1) under a controller, with a trace and settling detection."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["SETTLE_ANGLE", "SETTLE_POSITION", "SETTLE_SPEED", "Trace", "simulate", "zoh_step"]

#: Settling tolerances: position error per translation axis (m), θ error (rad), speed ‖ẋ‖ (Euclidean).
SETTLE_POSITION = 1e-5
SETTLE_ANGLE = 1e-4
SETTLE_SPEED = 1e-3


@dataclass(frozen=True)
class Trace:
    """Per-step record of a run: state before each step, the command applied over it, its mode and scalings.

    Parameters
    ----------
    t : ndarray, shape (n,)
        The time of each step.
    x : ndarray, shape (n, 3)
        The state before each step.
    v : ndarray, shape (n, 3)
        The velocity before each step.
    u : ndarray, shape (n, 3)
        The command applied over each step.
    modes : tuple of str
        The mode code of each step.
    sigmas : ndarray, shape (n, 4)
        σ, σ_a, σ_b, σ_s of each step.
    upsilon : ndarray, shape (n,)
        Υ(u) of each step.
    final_x : ndarray, shape (3,)
        The state after the last step.
    final_v : ndarray, shape (3,)
        The velocity after the last step.
    dt : float
        The control period.
    """

    t: np.ndarray  # (n,)
    x: np.ndarray  # (n, 3)
    v: np.ndarray  # (n, 3)
    u: np.ndarray  # (n, 3)
    modes: tuple[str, ...]  # (n,)
    sigmas: np.ndarray  # (n, 4): σ, σ_a, σ_b, σ_s
    upsilon: np.ndarray  # (n,)
    final_x: np.ndarray
    final_v: np.ndarray
    dt: float

    def switches(self) -> list[tuple[float, str]]:
        """[(t, code)] at every change of mode code (the first entry is the activation).

        Returns
        -------
        list of (float, str)
            The time and the new mode code of every switch.
        """
        out: list[tuple[float, str]] = []
        last = None
        for t, m in zip(self.t, self.modes, strict=True):
            if m != last:
                out.append((float(t), m))
                last = m
        return out

    def merged_modes(self) -> list[str]:
        """The sequence of mode codes, consecutive repeats merged.

        Returns
        -------
        list of str
            The codes of `switches`.
        """
        return [m for _, m in self.switches()]

    def settled_mask(self, goal, *, position: float = SETTLE_POSITION, angle: float = SETTLE_ANGLE,
                     speed: float = SETTLE_SPEED) -> tuple[np.ndarray, np.ndarray]:
        """(times, settled?) at every recorded state including the final one: |e_x|, |e_y| ≤ position,
        |e_θ| ≤ angle, ‖ẋ‖ ≤ speed.

        Parameters
        ----------
        goal : sequence of 3 float
            The goal x* = (x, y, θ).
        position : float, optional
            The tolerance on |e_x| and |e_y| (m).
        angle : float, optional
            The tolerance on |e_θ| (rad).
        speed : float, optional
            The tolerance on the Euclidean ‖ẋ‖.

        Returns
        -------
        times : ndarray, shape (n + 1,)
            The time of every recorded state, the final one last.
        settled : ndarray of bool, shape (n + 1,)
            Whether each state is settled.
        """
        xs = np.vstack([self.x, self.final_x])
        vs = np.vstack([self.v, self.final_v])
        ts = np.append(self.t, self.t[-1] + self.dt if len(self.t) else 0.0)
        e = np.abs(xs - np.asarray(goal))
        ok = (e[:, 0] <= position) & (e[:, 1] <= position) & (e[:, 2] <= angle)
        ok &= np.linalg.norm(vs, axis=1) <= speed
        return ts, ok

    def settled_at(self, goal) -> float | None:
        """First time with |e_x|, |e_y| ≤ 1e-5 m, |e_θ| ≤ 1e-4 rad and ‖ẋ‖ ≤ 1e-3, or None.

        Parameters
        ----------
        goal : sequence of 3 float
            The goal x* = (x, y, θ).

        Returns
        -------
        float or None
            The first settled time, None if never settled.
        """
        ts, ok = self.settled_mask(goal)
        idx = np.flatnonzero(ok)
        return float(ts[idx[0]]) if len(idx) else None

    def velocity_norms(self, V) -> np.ndarray:
        """‖ẋ(t)‖_V of eq. (3) at every recorded state, including the final one.

        Parameters
        ----------
        V : sequence of 3 float
            The diagonal of V.

        Returns
        -------
        ndarray, shape (n + 1,)
            ‖ẋ‖_V per state.
        """
        vs = np.vstack([self.v, self.final_v])
        return np.sqrt(np.sum(np.asarray(V) * vs * vs, axis=1))

    def boundary_margins(self, domain) -> np.ndarray:
        """min_i β_i(x(t)) at every recorded state, including the final one.

        Parameters
        ----------
        domain : ConvexDomain
            The area 𝒫.

        Returns
        -------
        ndarray, shape (n + 1,)
            The margin per state (negative outside 𝒫).
        """
        return np.min(domain.beta(np.vstack([self.x, self.final_x])), axis=1)


def zoh_step(x: np.ndarray, v: np.ndarray, u, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact integration of ẍ = u over dt with u held constant.

    Parameters
    ----------
    x : ndarray, shape (3,)
        The state.
    v : ndarray, shape (3,)
        The velocity ẋ.
    u : array_like, shape (3,)
        The acceleration held over the step.
    dt : float
        The step (s).

    Returns
    -------
    x : ndarray, shape (3,)
        The state after dt.
    v : ndarray, shape (3,)
        The velocity after dt.
    """
    return x + v * dt + 0.5 * dt * dt * np.asarray(u), v + dt * np.asarray(u)


def simulate(
    controller,
    x0,
    v0,
    duration: float,
    dt: float,
    *,
    stop: Callable[[np.ndarray, np.ndarray], bool] | None = None,
) -> Trace:
    """Run `controller.step(x, v)` every `dt` for `duration` seconds (or until `stop(x, v)`), ZOH-exact.

    Plain-float state keeps the loop cheap; the trace is converted to arrays at the end.

    Parameters
    ----------
    controller : object
        Anything with ``step(x, v)`` returning a `ControlOutput` (e.g. `HybridController`).
    x0 : sequence of 3 float
        The start state.
    v0 : sequence of 3 float
        The start velocity.
    duration : float
        The simulated time (s), > 0.
    dt : float
        The control period (s), > 0.
    stop : callable or None, optional
        ``stop(x, v)`` after each step; the run ends when it returns True.

    Returns
    -------
    Trace
        The record of the run.

    Raises
    ------
    ValueError
        If duration or dt is not positive.
    """
    if not dt > 0 or not duration > 0:
        raise ValueError(f"duration and control period must be positive (got {duration}, {dt})")
    steps = round(duration / dt)
    x = [float(c) for c in x0]
    v = [float(c) for c in v0]
    half = 0.5 * dt * dt
    ts, xs, vs, us, modes, sig, ups = [], [], [], [], [], [], []
    for i in range(steps):
        out = controller.step(x, v)
        u = out.u
        ts.append(i * dt)
        xs.append(tuple(x))
        vs.append(tuple(v))
        us.append(u)
        modes.append(out.mode)
        sig.append((out.sigma, out.sigma_a, out.sigma_b, out.sigma_s))
        ups.append(out.upsilon)
        x = [x[0] + v[0] * dt + half * u[0], x[1] + v[1] * dt + half * u[1], x[2] + v[2] * dt + half * u[2]]
        v = [v[0] + dt * u[0], v[1] + dt * u[1], v[2] + dt * u[2]]
        if stop is not None and stop(x, v):
            break
    return Trace(
        t=np.asarray(ts), x=np.asarray(xs).reshape(-1, 3), v=np.asarray(vs).reshape(-1, 3),
        u=np.asarray(us).reshape(-1, 3), modes=tuple(modes), sigmas=np.asarray(sig).reshape(-1, 4),
        upsilon=np.asarray(ups), final_x=np.asarray(x), final_v=np.asarray(v), dt=dt,
    )
