"""Leg trajectories of the real hybrid controller, computed once per (translation class, entry state) and cached.

The fleet simulation (docs/fleet-sim.md) moves couriers along these: a `Trajectory` is the exact zero-order-hold
motion (eq. 1, ẍ = u held over each control period) of one leg's `HybridController` from an entry state until the
simulator's settling rule holds (`minifab.control.chain.settled`), at the agent's control period. Areas that are
translates of each other share motions (`translation_class`; entry states relative to the goal, rounded to 1e-10, so
a hit's first state can differ from the true entry by ≈ 5e-11). Entry states repeat exactly (a courier at rest at a
station or a transition goal is snapped to the goal; at-speed hand-overs with on-time grants happen at the same step
of the same parent trajectory), so the cache turns most legs into a dictionary look-up. For hand-overs the
simulation asks `domain_flags(next certificate)`: at which steps the next leg's controller may take over
(`HybridController.in_domain`, the test `CourierBrain.handover_ready` makes), decided lazily: only up to the first step
that a hand-over can use.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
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
    flags: dict = field(default_factory=dict)  # (next certificate's class, goal offset) -> in_domain at each k
    base: Trajectory | None = None  # the cached motion this one is a translate of (None: itself)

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
        if controller.rolls_out and controller.mode in ("v", "vw"):  # Φ_V to the end (never left): fused, same numbers
            more_x, more_v, more_modes = controller.rollout_velocity(x, v, dt, lambda a, b: settled(a, b, goal),
                                                                     limit - len(modes))
            if more_modes:
                xs.extend(more_x)
                vs.extend(more_v)
                modes.extend(index[m] for m in more_modes)
                x, v = list(more_x[-1]), list(more_v[-1])
            continue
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


#: States kept in the cache (least recently used legs go first): about 50 bytes each, so ≈ 300 MB.
MAX_CACHED_STEPS = 6_000_000
#: Rounding (m, m/s, rad) of goal-relative entry states and of certificate numbers in cache keys. Two keys that
#: agree are taken as the same motion; `TrajectoryCache.stats` reports the largest entry-state difference this hid.
KEY_DIGITS = 10
#: Steps whose vectorised margin in the next domain is below −this are outside it (the exact test is not needed).
SCREEN_TOLERANCE = 1e-9


_NO_MARGINS = np.empty(0)


def _num(value: float) -> float:
    """A certificate number rounded to 12 significant digits (classes of translates ignore float noise)."""
    return float(f"{float(value):.12g}")


def translation_class(certificate: Certificate) -> tuple:
    """What the hybrid controller of ``certificate`` depends on, relative to its goal in the plane: equal classes
    mean controllers that are translates of each other in (x, y) (same faces relative to the goal, same field, same
    certified numbers), so their motions from goal-relative entry states are translates too (ẍ = u, eq. 1, and
    every law of the controller is invariant under the translation). Numbers are rounded (`_num`, `KEY_DIGITS`)."""
    c = certificate
    gx, gy, gt = (float(g) for g in c.goal)
    normals = c.domain.normals
    offsets = c.domain.offsets
    faces = tuple(sorted((_num(n[0]), _num(n[1]), _num(n[2]), round(float(o - n[0] * gx - n[1] * gy), KEY_DIGITS))
                         for n, o in zip(normals, offsets, strict=True)))
    fld = c.field
    if dataclasses.is_dataclass(fld):
        field_key = (type(fld).__name__, *((f.name, tuple(_num(v) for v in getattr(fld, f.name)))
                                           for f in dataclasses.fields(fld) if f.name != "goal"))
    else:  # pragma: no cover - every field family of minifab.control is a dataclass
        field_key = ("certificate", id(c))  # unknown field: a class of its own (the cache keeps c alive)
    p = c.params
    params_key = (_num(p.k), _num(p.eps_s), tuple(_num(v) for v in p.velocity_norm),
                  tuple(_num(v) for v in np.asarray(p.envelope.q, dtype=float).ravel()))
    return (faces, len(c.domain.polygon), _num(gt), field_key, params_key, _num(c.eps_v), _num(c.eps_w),
            _num(c.clearance_rate))


class HandoverFlags:
    """Where the next leg's controller may take over along one trajectory: `HybridController.in_domain` at each
    step, decided only where `first` needs it and remembered. Every branch of `in_domain` needs the state in 𝒫
    (min β ≥ 0, eqs. 5-7), so the steps are screened vectorised first (with a tolerance against rounding); the exact
    test (a stop plan at worst) runs for candidates only, in step order, until the first that is in the domain. The
    answers equal the exhaustive scan's (`all`)."""

    def __init__(self, checker: HybridController, nxt: Certificate, trajectory: Trajectory) -> None:
        self._checker = checker
        self._x, self._v = trajectory.x, trajectory.v
        self._goal = trajectory.certificate.goal
        inside = np.min(nxt.domain.beta(trajectory.x[:-1]), axis=1) >= -SCREEN_TOLERANCE
        self._candidates = np.flatnonzero(inside)
        self._known = np.full(len(trajectory.x), -1, dtype=np.int8)  # -1 undecided, 0 no, 1 yes
        self._known[:-1][~inside] = 0

    def _at(self, k: int) -> bool:
        known = self._known[k]
        if known < 0:
            if k == len(self._known) - 1:
                value = self._checker.in_domain(self._goal, (0.0, 0.0, 0.0))
            else:
                value = self._checker.in_domain(self._x[k].tolist(), self._v[k].tolist())
            self._known[k] = known = int(value)
        return bool(known)

    def first(self, start: int, quantum: int = 1) -> int | None:
        """The first step k ≥ ``start`` before the last with k a multiple of ``quantum`` where the next controller
        may take over, or None."""
        candidates = self._candidates[self._candidates >= start]
        if quantum > 1:
            candidates = candidates[candidates % quantum == 0]
        for k in candidates.tolist():
            if self._at(k):
                return k
        return None

    def all(self) -> np.ndarray:
        """Every step's answer (the exhaustive scan; tests compare `first` with it)."""
        return np.array([self._at(k) for k in range(len(self._known))], dtype=bool)


class TrajectoryCache:
    """Trajectories keyed by (certificate's `translation_class`, goal-relative entry state): a leg's motion is
    computed once for all areas that are translates of each other (the cells of a grid, the lanes of a line) and
    shifted to the asking certificate's goal; its margins are always those of the asking certificate's own domain.
    Counts hits and misses."""

    def __init__(self, dt: float, max_steps: int = MAX_CACHED_STEPS) -> None:
        self.dt = dt
        self.max_steps = max_steps
        self._legs: OrderedDict[tuple, Trajectory] = OrderedDict()  # (class, relative entry) -> motion relative to
        # the goal (x, y), least recently used first
        self._cached_steps = 0
        self.evictions = 0
        self._classes: dict[int, tuple] = {}  # id(certificate) -> its translation class
        self._held: list[Certificate] = []  # keeps the certificates of `_classes` alive (ids stay unique)
        self._checkers: dict[int, HybridController] = {}
        self.hits = 0
        self.misses = 0
        self.flag_hits = 0
        self.flag_misses = 0
        self.steps_computed = 0
        self.largest_entry_shift = 0.0  # max |exact entry − cached entry| over hits (m, m/s, rad)

    def class_of(self, certificate: Certificate) -> tuple:
        key = self._classes.get(id(certificate))
        if key is None:
            key = self._classes[id(certificate)] = translation_class(certificate)
            self._held.append(certificate)
        return key

    def get(self, certificate: Certificate, x0, v0) -> Trajectory:
        gx, gy = float(certificate.goal[0]), float(certificate.goal[1])
        rel = (float(x0[0]) - gx, float(x0[1]) - gy, float(x0[2]))
        key = (self.class_of(certificate), tuple(round(c, KEY_DIGITS) for c in rel),
               tuple(round(float(c), KEY_DIGITS) for c in v0))
        base = self._legs.get(key)
        if base is None:
            self.misses += 1
            found = compute_trajectory(certificate, x0, v0, self.dt)
            self.steps_computed += found.steps
            relative = found.x.copy()
            relative[:, 0] -= gx
            relative[:, 1] -= gy
            # (margins are not kept: every use computes them in its own certificate's domain)
            found.base = self._legs[key] = Trajectory(certificate, relative, found.v, found.modes, _NO_MARGINS)
            self._cached_steps += found.steps + 1
            while self._cached_steps > self.max_steps and len(self._legs) > 1:
                _, old = self._legs.popitem(last=False)
                self._cached_steps -= old.steps + 1
                self.evictions += 1
            return found
        self._legs.move_to_end(key)
        self.hits += 1
        x = base.x.copy()
        x[:, 0] += gx
        x[:, 1] += gy
        shift = max(abs(float(x[0, i]) - float(x0[i])) for i in range(3))
        shift = max(shift, *(abs(float(base.v[0, i]) - float(v0[i])) for i in range(3)))
        self.largest_entry_shift = max(self.largest_entry_shift, shift)
        margins = np.min(certificate.domain.beta(x), axis=1)
        return Trajectory(certificate, x, base.v, base.modes, margins, base=base)

    def checker(self, certificate: Certificate) -> HybridController:
        checker = self._checkers.get(id(certificate))
        if checker is None:
            checker = self._checkers[id(certificate)] = HybridController(certificate)
            self._held.append(certificate)
        return checker

    def domain_flags(self, trajectory: Trajectory, nxt: Certificate) -> HandoverFlags:
        """in_domain of ``nxt``'s controller along ``trajectory`` (the last step: at rest at the goal), decided lazily
        step by step as `HandoverFlags.first` asks; shared by every translate of the pair (same classes, same goal
        offset)."""
        store = trajectory.base if trajectory.base is not None else trajectory
        goal = trajectory.certificate.goal
        offset = (round(float(nxt.goal[0]) - float(goal[0]), KEY_DIGITS),
                  round(float(nxt.goal[1]) - float(goal[1]), KEY_DIGITS))
        key = (self.class_of(nxt), offset)
        flags = store.flags.get(key)
        if flags is not None:
            self.flag_hits += 1
            return flags
        self.flag_misses += 1
        flags = store.flags[key] = HandoverFlags(self.checker(nxt), nxt, trajectory)
        return flags

    @property
    def legs(self) -> int:
        return len(self._legs)

    def stats(self) -> dict:
        total = self.hits + self.misses
        return {"leg_hits": self.hits, "leg_misses": self.misses,
                "hit_rate": round(self.hits / total, 4) if total else None,
                "flag_hits": self.flag_hits, "flag_misses": self.flag_misses,
                "steps_computed": self.steps_computed, "trajectories": len(self._legs),
                "certificate_classes": len(set(self._classes.values())), "cached_steps": self._cached_steps,
                "evictions": self.evictions,
                "largest_entry_shift": self.largest_entry_shift}
