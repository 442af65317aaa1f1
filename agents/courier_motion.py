"""Leg trajectories of the real hybrid controller, computed once per (leg, exact entry state) and cached.

The fleet simulation (docs/fleet-sim.md) moves couriers along these: a `Trajectory` is the exact zero-order-hold
motion (eq. 1, ẍ = u held over each control period) of one leg's `HybridController` from an entry state until the
simulator's settling rule holds (`minifab.control.chain.settled`), at the agent's control period. Entry states repeat
exactly (a courier at rest at a station or a transition goal is snapped to the goal; at-speed hand-overs with on-time
grants happen at the same step of the same parent trajectory), so the cache turns most legs into a dictionary
look-up. For hand-overs the simulation asks `domain_flags(next certificate)`: at which steps the next leg's
controller may take over (`HybridController.in_domain`, the test `CourierBrain.handover_ready` makes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from minifab.control.certify import Certificate
from minifab.control.chain import settled
from minifab.control.errors import ControlError
from minifab.control.hybrid import HybridController

#: Longest leg (s) before the simulation gives up on settling.
MAX_LEG_SECONDS = 60.0
MODE_CODES = ("j", "vw", "v", "s")
_MODE_INDEX = {m: i for i, m in enumerate(MODE_CODES)}


@dataclass
class Trajectory:
    """States x[k], ẋ[k] after k control steps (k = 0 … n); state n satisfies the settling rule."""

    certificate: Certificate
    x: np.ndarray  # (n + 1, 3)
    v: np.ndarray  # (n + 1, 3)
    modes: np.ndarray  # (n + 1,) int8 index into MODE_CODES of the step taken from state k (last: "s")
    margins: np.ndarray  # (n + 1,) min_i β_i(x[k]) in the leg's domain: ≥ 0 keeps the footprint in the area
    flags: dict[int, np.ndarray] = field(default_factory=dict)  # id(next certificate) -> in_domain at each k

    @property
    def steps(self) -> int:
        return len(self.x) - 1

    def state(self, k: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The exact state at step k (Python floats, as a controller would see them)."""
        x, v = self.x[k], self.v[k]
        return (float(x[0]), float(x[1]), float(x[2])), (float(v[0]), float(v[1]), float(v[2]))


def compute_trajectory(certificate: Certificate, x0, v0, dt: float) -> Trajectory:
    """Run the leg's hybrid controller from (x0, ẋ0) until settled at its goal (ZOH-exact, period dt; the join's
    dead-beat caps use dt: without them the join can chatter at the period and never settle)."""
    controller = HybridController(certificate, dt)
    goal = certificate.goal
    x = [float(c) for c in x0]
    v = [float(c) for c in v0]
    half = 0.5 * dt * dt
    xs, vs, modes = [tuple(x)], [tuple(v)], []
    limit = round(MAX_LEG_SECONDS / dt)
    index = _MODE_INDEX
    while not settled(x, v, goal):
        if len(modes) >= limit:
            raise ControlError(f"leg to goal {goal} did not settle within {MAX_LEG_SECONDS:g} s from {x0}, {v0}")
        out = controller.step(x, v)
        u = out.u
        modes.append(index[out.mode])
        x = [x[0] + v[0] * dt + half * u[0], x[1] + v[1] * dt + half * u[1], x[2] + v[2] * dt + half * u[2]]
        v = [v[0] + dt * u[0], v[1] + dt * u[1], v[2] + dt * u[2]]
        xs.append(tuple(x))
        vs.append(tuple(v))
    modes.append(_MODE_INDEX["s"])
    xa = np.asarray(xs, dtype=float)
    margins = np.min(certificate.domain.beta(xa), axis=1)
    return Trajectory(certificate, xa, np.asarray(vs, dtype=float), np.asarray(modes, dtype=np.int8), margins)


class TrajectoryCache:
    """Trajectories keyed by (certificate, exact entry state); counts hits and misses."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self._legs: dict[tuple, Trajectory] = {}
        self._checkers: dict[int, HybridController] = {}
        self.hits = 0
        self.misses = 0
        self.flag_hits = 0
        self.flag_misses = 0
        self.steps_computed = 0

    def get(self, certificate: Certificate, x0, v0) -> Trajectory:
        key = (id(certificate), tuple(x0), tuple(v0))
        found = self._legs.get(key)
        if found is not None:
            self.hits += 1
            return found
        self.misses += 1
        found = compute_trajectory(certificate, x0, v0, self.dt)
        self.steps_computed += found.steps
        self._legs[key] = found
        return found

    def checker(self, certificate: Certificate) -> HybridController:
        checker = self._checkers.get(id(certificate))
        if checker is None:
            checker = self._checkers[id(certificate)] = HybridController(certificate)
        return checker

    def domain_flags(self, trajectory: Trajectory, nxt: Certificate) -> np.ndarray:
        """in_domain of ``nxt``'s controller at every step of ``trajectory`` (the last step: at rest at the goal)."""
        flags = trajectory.flags.get(id(nxt))
        if flags is not None:
            self.flag_hits += 1
            return flags
        self.flag_misses += 1
        checker = self.checker(nxt)
        xs, vs = trajectory.x.tolist(), trajectory.v.tolist()
        flags = np.fromiter((checker.in_domain(x, v) for x, v in zip(xs[:-1], vs[:-1], strict=True)), dtype=bool,
                            count=len(xs) - 1)
        rest = checker.in_domain(trajectory.certificate.goal, (0.0, 0.0, 0.0))
        flags = np.append(flags, rest)
        trajectory.flags[id(nxt)] = flags
        return flags

    @property
    def legs(self) -> int:
        return len(self._legs)

    def stats(self) -> dict:
        total = self.hits + self.misses
        return {"leg_hits": self.hits, "leg_misses": self.misses,
                "hit_rate": round(self.hits / total, 4) if total else None,
                "flag_hits": self.flag_hits, "flag_misses": self.flag_misses,
                "steps_computed": self.steps_computed, "trajectories": len(self._legs)}
