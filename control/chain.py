"""Sequential composition of convex controllers (Burridge, Rizzi & Koditschek 1999; the paper's §1 and [3]).

A chain is a list of certified legs: leg i's controller drives toward a goal that lies inside the domain of leg
i + 1's controller. Leg i runs until the state enters the domain of leg i + 1's controller (`in_domain`, i.e. the
join controller Φ_J of eqs. (22)–(31) may take over, with (2), (3), (5) and Σδ_i < 1), which then takes over at
speed; the chain never goes back to an earlier leg. A leg listed in `stop_at` first settles at its goal (the
simulator's settling rule) before handing over: stops happen only when told to, never by default.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from minifab.control.certify import Certificate
from minifab.control.hybrid import ControlOutput, HybridController
from minifab.control.simulate import SETTLE_ANGLE, SETTLE_POSITION, SETTLE_SPEED, Trace, simulate

__all__ = ["ChainTrace", "ChainedController", "settled", "simulate_chain"]


def settled(x, v, goal) -> bool:
    """The simulator's settling rule: |e_x|, |e_y| ≤ 1e-5 m, |e_θ| ≤ 1e-4 rad, ‖ẋ‖ ≤ 1e-3.

    Parameters
    ----------
    x : sequence of 3 float
        The position (x, y, θ).
    v : sequence of 3 float
        The velocity ẋ.
    goal : sequence of 3 float
        The goal x*.

    Returns
    -------
    bool
        Whether (x, ẋ) is settled at the goal.
    """
    return (
        abs(x[0] - goal[0]) <= SETTLE_POSITION
        and abs(x[1] - goal[1]) <= SETTLE_POSITION
        and abs(x[2] - goal[2]) <= SETTLE_ANGLE
        and math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) <= SETTLE_SPEED
    )


class ChainedController:
    """Runs the legs' hybrid controllers in order, handing over when the next one's domain holds the state.

    Parameters
    ----------
    legs : sequence of Certificate
        The legs' certificates, in order; leg i's goal lies in leg i + 1's area.
    stop_at : iterable of int, optional
        Indices of the legs that settle at their goal before handing over.
    control_period : float or None, optional
        The control period (s), passed to every `HybridController`.

    Raises
    ------
    ValueError
        If there are no legs.
    """

    def __init__(
        self, legs: Sequence[Certificate], stop_at: Iterable[int] = (), control_period: float | None = None
    ) -> None:
        if not legs:
            raise ValueError("a chain needs at least one leg")
        self.certificates = tuple(legs)
        self.controllers = [HybridController(c, control_period) for c in legs]
        self.stop_at = frozenset(stop_at)
        self.active = 0
        self.steps = 0
        self.handovers: list[int] = []  # the step index at which each leg i ≥ 1 took over

    @property
    def goal(self) -> tuple[float, float, float]:
        """The chain's goal: the last leg's."""
        return self.certificates[-1].goal

    @property
    def controller(self) -> HybridController:
        """The active leg's controller."""
        return self.controllers[self.active]

    @property
    def at_last_leg(self) -> bool:
        """Whether the last leg is active."""
        return self.active == len(self.controllers) - 1

    def reset(self) -> None:
        """Back to the first leg with no steps taken; every leg's controller is reset."""
        self.active = 0
        self.steps = 0
        self.handovers = []
        for controller in self.controllers:
            controller.reset()

    def _may_hand_over(self, x, v) -> bool:
        i = self.active
        if i + 1 >= len(self.controllers):
            return False
        if i in self.stop_at and not settled(x, v, self.certificates[i].goal):
            return False
        return self.controllers[i + 1].in_domain(x, v)

    def step(self, x, v) -> ControlOutput:
        """One control step: hand over to the next leg if its domain holds the state, then run the active leg.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        ControlOutput
            The active leg's step.
        """
        if self._may_hand_over(x, v):
            self.active += 1
            self.controllers[self.active].reset()
            self.handovers.append(self.steps)
        self.steps += 1
        return self.controllers[self.active].step(x, v)

    def leg_of_step(self, count: int) -> np.ndarray:
        """The active leg at each of the first `count` steps.

        Parameters
        ----------
        count : int
            The number of steps.

        Returns
        -------
        ndarray of int, shape (count,)
            The active leg's index at each step.
        """
        legs = np.zeros(count, dtype=int)
        for step in self.handovers:
            legs[step:] += 1
        return legs


@dataclass(frozen=True)
class ChainTrace:
    """A chained run: the simulator's trace, the active leg at each step, hand-over times, and arrival.

    Parameters
    ----------
    trace : Trace
        The simulator's trace.
    legs : ndarray of int, shape (n,)
        The active leg index at each step.
    certificates : tuple of Certificate
        The legs' certificates.
    handovers : tuple of (float, int)
        (t, leg) for each leg that took over, the first at t = 0.
    arrived_at : float or None
        The first time the last leg is active and settled at its goal, None if never.
    """

    trace: Trace
    legs: np.ndarray  # (n,) active leg index at each step
    certificates: tuple[Certificate, ...]
    handovers: tuple[tuple[float, int], ...]  # (t, leg) for each leg that took over, the first at t = 0
    arrived_at: float | None  # first time the last leg is active and settled at its goal

    def boundary_margins(self) -> np.ndarray:
        """min_i β_i(x(t)) of the active leg's domain at every step (and the final state, for the last leg).

        Returns
        -------
        ndarray, shape (n + 1,)
            The margin per state.
        """
        xs = np.vstack([self.trace.x, self.trace.final_x])
        legs = np.append(self.legs, self.legs[-1] if len(self.legs) else len(self.certificates) - 1)
        margins = np.empty(len(xs))
        for i, cert in enumerate(self.certificates):
            mask = legs == i
            if mask.any():
                margins[mask] = np.min(cert.domain.beta(xs[mask]), axis=1)
        return margins


def simulate_chain(
    legs: Sequence[Certificate],
    x0,
    v0,
    duration: float,
    dt: float,
    *,
    stop_at: Iterable[int] = (),
    stop_on_arrival: bool = True,
) -> ChainTrace:
    """Simulate the chain (exact ZOH, `minifab.control.simulate`) until arrival (or for `duration`).

    Parameters
    ----------
    legs : sequence of Certificate
        The legs' certificates, in order.
    x0 : sequence of 3 float
        The start state.
    v0 : sequence of 3 float
        The start velocity.
    duration : float
        The longest simulated time (s).
    dt : float
        The control period (s).
    stop_at : iterable of int, optional
        Indices of the legs that settle at their goal before handing over.
    stop_on_arrival : bool, optional
        Whether the run ends once the last leg has settled at its goal.

    Returns
    -------
    ChainTrace
        The run.
    """
    chain = ChainedController(legs, stop_at, dt)
    goal = chain.goal

    def arrived(x, v) -> bool:
        return stop_on_arrival and chain.at_last_leg and settled(x, v, goal)

    trace = simulate(chain, x0, v0, duration, dt, stop=arrived)
    count = len(trace.t)
    leg_index = chain.leg_of_step(count)
    handovers = ((0.0, 0), *((float(trace.t[s]), i + 1) for i, s in enumerate(chain.handovers)))
    arrived_at = None
    if chain.at_last_leg:
        last = chain.handovers[-1] if chain.handovers else 0
        xs = np.vstack([trace.x[last:], trace.final_x])
        vs = np.vstack([trace.v[last:], trace.final_v])
        e = np.abs(xs - np.asarray(goal))
        ok = (e[:, 0] <= SETTLE_POSITION) & (e[:, 1] <= SETTLE_POSITION) & (e[:, 2] <= SETTLE_ANGLE)
        ok &= np.linalg.norm(vs, axis=1) <= SETTLE_SPEED
        hits = np.flatnonzero(ok)
        if len(hits):
            arrived_at = float((last + hits[0]) * dt)
    return ChainTrace(trace, leg_index, tuple(legs), handovers, arrived_at)
