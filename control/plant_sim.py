"""Closed-loop simulation of a controller on the planar-motor plant (`minifab.control.plant`).

Every control period dt: the sensor measures the true pose (noise, quantisation), the observer updates the estimate
with the previous command, the controller steps on the *estimate*, the drive allocates the command (rotated into the
body frame by the sensed θ) to the four motors, and the true state is integrated exactly over substeps with the
motors' actual force — clipped to the derated limit f(θ)·F_k at the true θ — plus any disturbance pulse. The
returned `Trace` records the true state, the commanded u and the controller's mode and scalings.
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

import numpy as np

from minifab.control.hybrid import HybridController
from minifab.control.plant import MotorDrive, PlantConfig
from minifab.control.robustness import PlantCertificate
from minifab.control.simulate import SETTLE_ANGLE, SETTLE_POSITION, SETTLE_SPEED, Trace

__all__ = ["PlantRun", "PlantStepper", "SampledDataGuard", "plant_controller", "run_plant", "settle_time",
           "simulate_plant"]


@dataclass(frozen=True)
class PlantRun:
    """A plant run: the trace (true states), the estimates the controller saw and what the plant did.

    Parameters
    ----------
    trace : Trace
        The trace of the true states.
    estimates : ndarray, shape (n, 3)
        x̂ at every step.
    velocity_estimates : ndarray, shape (n, 3)
        v̂ at every step.
    saturations : int
        Substeps in which some motor force was clipped to its derated limit.
    pulses : tuple of (float, float, tuple of 3 float)
        The disturbance pulses (t_start, t_end, world acceleration).
    """

    trace: Trace
    estimates: np.ndarray  # (n, 3) x̂ at every step
    velocity_estimates: np.ndarray  # (n, 3) v̂
    saturations: int  # substeps in which some motor force was clipped to its derated limit
    pulses: tuple[tuple[float, float, tuple[float, float, float]], ...]

    @property
    def last_pulse_end(self) -> float:
        """The end time of the last disturbance pulse (0 if none)."""
        return max((p[1] for p in self.pulses), default=0.0)

    def max_estimation_error(self) -> tuple[np.ndarray, np.ndarray]:
        """The largest estimation errors over the run, per axis.

        Returns
        -------
        position : ndarray, shape (3,)
            max |x̂ − x|.
        velocity : ndarray, shape (3,)
            max |v̂ − v|.
        """
        n = len(self.trace.t)
        return (np.max(np.abs(self.estimates - self.trace.x[:n]), axis=0),
                np.max(np.abs(self.velocity_estimates - self.trace.v[:n]), axis=0))


class SampledDataGuard:
    """Wraps a `HybridController` for a sampled, noisy loop (docs/plant.md, "robustness"):

    - the estimate is kept strictly inside the certified area (β_i ≥ `TINY`): noise must not turn a join stop at a
      face into δ = ∞, on which (25) cannot act (the join would command u = 0);
    - while Φ_S or Φ_J is active, if the estimate moved `floor` inward would be in Φ_V's domain, that state is
      handed over (a noise-level w needs clearance ‖w‖/λ_w that a join stopped at a face lacks); the join itself
      always sees the unshifted estimate, so its avoidance is never weakened;
    - the join's steering (28)–(31) and braking (26) are capped at one control period's dead-beat value (the
      velocity change over dt never exceeds the velocity being removed), so full-capacity bang-bang terms do not
      chatter at 1 kHz. Scaling these terms down by λ ∈ [0, 1] keeps Υ(u) ≤ 1 and (23), (24).

    Parameters
    ----------
    controller : HybridController
        The guarded controller; other attributes are forwarded to it.
    dt : float
        The control period (s).
    floor : float
        The clamp floor (the plant certificate's).
    """

    TINY = 1e-12

    def __init__(self, controller, dt: float, floor: float) -> None:
        self.controller = controller
        self.dt = dt
        self.floor = floor
        self.mode = None

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def clamp(self, x, floor: float):
        """x moved inward along the normals of the faces it is closer to than `floor`.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        floor : float
            The clearance wanted from every face.

        Returns
        -------
        list of float
            The moved position (at most three passes over the faces).
        """
        c = self.controller
        x = list(x)
        for _ in range(3):
            moved = False
            for (a, b, cc), o in zip(c.normals, c.offsets, strict=True):
                beta = a * x[0] + b * x[1] + cc * x[2] - o
                if beta < floor:
                    shift = floor - beta
                    x = [x[0] + shift * a, x[1] + shift * b, x[2] + shift * cc]
                    moved = True
            if not moved:
                break
        return x

    def step(self, x, v):
        """One guarded control step at the estimate (x̂, v̂).

        Parameters
        ----------
        x : sequence of 3 float
            The estimated position.
        v : sequence of 3 float
            The estimated velocity.

        Returns
        -------
        ControlOutput
            The controller's step, its join braking and steering capped at the dead-beat value.
        """
        c = self.controller
        x = self.clamp(x, self.TINY)
        if c.mode in (None, "j", "s"):
            shifted = self.clamp(x, self.floor)
            if shifted != x and c.velocity_domain_code(shifted, v) is not None:
                x = shifted
        out = c.step(x, v)
        self.mode = c.mode
        if out.mode != "j" or (out.sigma_s <= 0.0 and out.sigma_b <= 0.0):
            return out
        # σ_a u_a of (25), recomputed, so the rest σ_b u_b + σ_s u_s can be capped.
        ua = [0.0, 0.0, 0.0]
        for (a, b, cc), o, acc in zip(c.normals, c.offsets, c.normal_accel, strict=True):
            s = -(a * v[0] + b * v[1] + cc * v[2])
            if s > 0.0:
                beta = a * x[0] + b * x[1] + cc * x[2] - o
                delta = s * s / (2.0 * acc) / beta
                ua = [ua[0] + delta * a * acc, ua[1] + delta * b * acc, ua[2] + delta * cc * acc]
        rest = [out.u[j] - ua[j] for j in range(3)]
        size = math.sqrt(sum(r * r for r in rest)) * self.dt
        if out.sigma_b > 0.0:
            target = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        else:
            vh, _ = c._field(x)
            _, w, _ = c._decompose(vh, v)
            target = math.sqrt(sum(wj * wj for wj in w))
        if size <= target or size == 0.0:
            return out
        lam = target / size
        u = tuple(ua[j] + lam * rest[j] for j in range(3))
        return dataclasses.replace(out, u=u, upsilon=c.upsilon(u), sigma_b=out.sigma_b * lam,
                                   sigma_s=out.sigma_s * lam)


def plant_controller(pc: PlantCertificate) -> SampledDataGuard:
    """The controller for the plant: `HybridController` on the plant certificate, guarded for the control period
    with the certificate's clamp floor.

    Parameters
    ----------
    pc : PlantCertificate
        The plant certificate.

    Returns
    -------
    SampledDataGuard
        The guarded controller.
    """
    return SampledDataGuard(HybridController(pc.certificate), pc.control_period, pc.floor)


def settle_time(trace: Trace, goal, *, after: float = 0.0, position: float = SETTLE_POSITION,
                angle: float = SETTLE_ANGLE, speed: float = SETTLE_SPEED) -> float | None:
    """First time t ≥ `after` from which the true state stays settled (|e_x|, |e_y| ≤ position, |e_θ| ≤ angle,
    ‖ẋ‖ ≤ speed) to the end of the run, or None.

    Parameters
    ----------
    trace : Trace
        The run.
    goal : sequence of 3 float
        The goal x*.
    after : float, optional
        The earliest time counted (s).
    position : float, optional
        The tolerance on |e_x| and |e_y| (m).
    angle : float, optional
        The tolerance on |e_θ| (rad).
    speed : float, optional
        The tolerance on the Euclidean ‖ẋ‖.

    Returns
    -------
    float or None
        The settling time, None if the final state is not settled.
    """
    ts, ok = trace.settled_mask(goal, position=position, angle=angle, speed=speed)
    ok &= ts >= after - 1e-12
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    first = bad[-1] + 1 if len(bad) else 0
    return float(ts[first])


class PlantStepper:
    """The planar-motor plant stepped period by period, for a real-time loop (the agent's `ControlLoop`).

    Same model and order as `run_plant`, driven from outside: `advance(u, seconds)` holds the command u over
    ``round(seconds / dt)`` control periods (ZOH); each period the drive rotates u into the body frame by the
    last *sensed* θ, the motors deliver it (clipped per motor to f(θ)·F_k at the true θ, evaluated per substep),
    the true state is integrated exactly over the substeps with any disturbance pulse, then the sensor measures the
    new pose and the observer updates its estimate with u. `x`, `v` are the observer's estimate (what the controller
    sees); `true_x`, `true_v` the simulated truth (what the monitor audits).

    Pure Python on floats (no numpy per period). The motors can deliver a body acceleration a without clipping iff
    Υ(a) ≤ f(θ) (Υ of the undrated zonotope is the least max_k |f_k|/F_k over allocations, docs/plant.md §1), so the
    allocation `MotorDrive.forces` is only computed when that fails (a saturation, never expected under a plant
    certificate). Noise comes from ``random.Random(seed)``; pulses from ``numpy.random.default_rng(seed)``, with
    times counted from the stepper's creation.

    Parameters
    ----------
    plant : PlantConfig
        The plant.
    dt : float
        The control period (s), > 0.
    x0 : sequence of 3 float
        The true start state.
    v0 : sequence of 3 float, optional
        The true start velocity (also the estimate's v̂₀).
    seed : int, optional
        The seed of the noise and pulse streams.

    Raises
    ------
    ValueError
        If dt is not positive.
    """

    exact = False  # the estimate is not the truth: the drive cannot zero a velocity it only estimates

    def __init__(self, plant: PlantConfig, dt: float, x0, v0=(0.0, 0.0, 0.0), seed: int = 0) -> None:
        if not dt > 0:
            raise ValueError(f"control period must be positive, got {dt!r}")
        self.config = plant
        self.dt = float(dt)
        geometry = plant.geometry
        self._rng = random.Random(seed)
        self._drive: MotorDrive | None = None
        self._A = geometry.accel_matrix().tolist()
        self._limits = list(geometry.force_limits)
        self._faces = [tuple(float(c) for c in q) for q in plant.envelope().q]
        self._factor = plant.derating.factor
        self._rotate = plant.rotate
        self.pulses = [(t0, t1, tuple(float(c) for c in d))
                       for t0, t1, d in plant.disturbance.draw(np.random.default_rng(seed), geometry)]
        self._sub = max(1, math.ceil(self.dt / plant.substep - 1e-9))
        self._h = self.dt / self._sub
        self._gain_a, self._gain_b = plant.observer.gains(self.dt)
        sensor = plant.sensor
        self._noise = (sensor.noise, sensor.noise, sensor.angle_noise)
        self._quantum = (sensor.quantum, sensor.quantum, sensor.angle_quantum)
        self.t = 0.0
        self.periods = 0
        self.saturations = 0  # substeps in which some motor force was clipped to its derated limit
        self.true_x = [float(c) for c in x0]
        self.true_v = [float(c) for c in v0]
        self._y = self.measure(self.true_x)
        self.x = list(self._y)  # x̂₀ = y₀
        self.v = list(self.true_v)  # v̂₀ = v₀ (at rest, or handed over by the previous estimator)

    def measure(self, x) -> list[float]:
        """y = Q(x + n), |n_j| ≤ noise_j uniform, Q rounding to the quantum (`SensorModel.measure`).

        Parameters
        ----------
        x : sequence of 3 float
            The true pose.

        Returns
        -------
        list of float
            The measurement y.
        """
        uniform = self._rng.uniform
        y = []
        for j in range(3):
            value = x[j] + uniform(-1.0, 1.0) * self._noise[j] if self._noise[j] > 0 else x[j]
            q = self._quantum[j]
            y.append(round(value / q) * q if q > 0 else value)
        return y

    def advance(self, u, seconds: float) -> None:
        """Hold the command u over ``round(seconds / dt)`` control periods (at least one).

        Parameters
        ----------
        u : sequence of 3 float
            The world-frame acceleration command.
        seconds : float
            How long to hold it (s).
        """
        for _ in range(max(1, round(seconds / self.dt))):
            self._period(u)

    def _period(self, u) -> None:
        u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
        if self._rotate:  # the drive: world command → body frame by the sensed angle
            c, s = math.cos(self._y[2]), math.sin(self._y[2])
            body = (c * u0 + s * u1, -s * u0 + c * u1, u2)
        else:
            body = (u0, u1, u2)
        need = max(a * body[0] + b * body[1] + cc * body[2] for a, b, cc in self._faces)
        x, v = self.true_x, self.true_v
        h = self._h
        half = 0.5 * h * h
        t = self.t
        for i in range(self._sub):
            ti = t + i * h
            cap = self._factor(x[2])
            ab = body if need <= cap else self._clipped(body, cap)
            if self._rotate:
                c, s = math.cos(x[2]), math.sin(x[2])
                a0, a1, a2 = c * ab[0] - s * ab[1], s * ab[0] + c * ab[1], ab[2]
            else:
                a0, a1, a2 = ab
            for t0, t1, d in self.pulses:
                if t0 <= ti < t1:
                    a0, a1, a2 = a0 + d[0], a1 + d[1], a2 + d[2]
            x[0] += v[0] * h + half * a0
            x[1] += v[1] * h + half * a1
            x[2] += v[2] * h + half * a2
            v[0] += h * a0
            v[1] += h * a1
            v[2] += h * a2
        self.periods += 1
        self.t = self.periods * self.dt
        # The sensor and the observer, driven by the command u of the period just held.
        y = self.measure(x)
        self._y = y
        dt = self.dt
        ga, gb = self._gain_a, self._gain_b / dt
        xh, vh = self.x, self.v
        for j, uj in enumerate((u0, u1, u2)):
            xp = xh[j] + vh[j] * dt + 0.5 * dt * dt * uj
            r = y[j] - xp
            xh[j] = xp + ga * r
            vh[j] = vh[j] + uj * dt + gb * r

    def _clipped(self, body, cap: float) -> tuple[float, float, float]:
        """The body acceleration the motors actually deliver: allocate, clip each motor to cap·F_k."""
        if self._drive is None:
            self._drive = MotorDrive(self.config.geometry)
        applied = []
        clipped = False
        for f, lim in zip(self._drive.forces(body).tolist(), self._limits, strict=True):
            bound = cap * lim
            if f > bound or f < -bound:
                clipped = clipped or abs(f) > bound * (1 + 1e-9) + 1e-12
                f = bound if f > 0 else -bound
            applied.append(f)
        self.saturations += clipped
        A = self._A
        return tuple(row[0] * applied[0] + row[1] * applied[1] + row[2] * applied[2] + row[3] * applied[3]
                     for row in A)


def run_plant(controller, plant: PlantConfig, x0, v0, duration: float, dt: float, seed: int = 0) -> PlantRun:
    """Run `controller.step(x̂, v̂)` every `dt` on the plant from the true state (x0, v0); see the module doc.

    The observer starts at x̂₀ = y₀ (the first measurement) and v̂₀ = v0 (handed over by the previous area's
    controller, whose estimator runs continuously).

    Parameters
    ----------
    controller : object
        Anything with ``step(x, v)`` returning a `ControlOutput`, e.g. `plant_controller`'s guard.
    plant : PlantConfig
        The plant.
    x0 : sequence of 3 float
        The true start state.
    v0 : sequence of 3 float
        The true start velocity (also the observer's v̂₀).
    duration : float
        The simulated time (s), > 0.
    dt : float
        The control period (s), > 0.
    seed : int, optional
        The seed of the noise and pulse draws.

    Returns
    -------
    PlantRun
        The run.

    Raises
    ------
    ValueError
        If duration or dt is not positive.
    """
    if not dt > 0 or not duration > 0:
        raise ValueError(f"duration and control period must be positive (got {duration}, {dt})")
    rng = np.random.default_rng(seed)
    geometry = plant.geometry
    drive = MotorDrive(geometry)
    A = geometry.accel_matrix().tolist()
    limits = list(geometry.force_limits)
    factor = plant.derating.factor
    rotate = plant.rotate
    pulses = plant.disturbance.draw(rng, geometry)
    steps = round(duration / dt)
    sub = max(1, math.ceil(dt / plant.substep - 1e-9))
    h = dt / sub
    half = 0.5 * h * h
    gain_a, gain_b = plant.observer.gains(dt)
    x = [float(c) for c in x0]
    v = [float(c) for c in v0]
    xh = vh = None
    u_prev = (0.0, 0.0, 0.0)
    saturations = 0
    ts, xs, vs, us, modes, sig, ups, est, vest = [], [], [], [], [], [], [], [], []
    for k in range(steps):
        t = k * dt
        y = plant.sensor.measure(x, rng)
        if xh is None:
            xh, vh = [float(c) for c in y], list(v)
        else:
            up = u_prev
            xp = [xh[j] + vh[j] * dt + 0.5 * dt * dt * up[j] for j in range(3)]
            r = [float(y[j]) - xp[j] for j in range(3)]
            xh = [xp[j] + gain_a * r[j] for j in range(3)]
            vh = [vh[j] + up[j] * dt + gain_b / dt * r[j] for j in range(3)]
        out = controller.step(xh, vh)
        u = out.u
        ts.append(t)
        xs.append(tuple(x))
        vs.append(tuple(v))
        est.append(tuple(xh))
        vest.append(tuple(vh))
        us.append(u)
        modes.append(out.mode)
        sig.append((out.sigma, out.sigma_a, out.sigma_b, out.sigma_s))
        ups.append(out.upsilon)
        # The drive: world command → body frame by the sensed angle → motor forces.
        if rotate:
            c, s = math.cos(float(y[2])), math.sin(float(y[2]))
            body = (c * u[0] + s * u[1], -s * u[0] + c * u[1], u[2])
        else:
            body = u
        forces = drive.forces(body).tolist()
        for i in range(sub):
            ti = t + i * h
            cap = factor(x[2])
            applied = []
            clipped = False
            for f, lim in zip(forces, limits, strict=True):
                bound = cap * lim
                if f > bound or f < -bound:
                    clipped = clipped or abs(f) > bound * (1 + 1e-9) + 1e-12
                    f = bound if f > 0 else -bound
                applied.append(f)
            saturations += clipped
            ab = [row[0] * applied[0] + row[1] * applied[1] + row[2] * applied[2] + row[3] * applied[3] for row in A]
            if rotate:
                c, s = math.cos(x[2]), math.sin(x[2])
                acc = [c * ab[0] - s * ab[1], s * ab[0] + c * ab[1], ab[2]]
            else:
                acc = ab
            for t0, t1, d in pulses:
                if t0 <= ti < t1:
                    acc = [acc[0] + d[0], acc[1] + d[1], acc[2] + d[2]]
            x = [x[j] + v[j] * h + half * acc[j] for j in range(3)]
            v = [v[j] + h * acc[j] for j in range(3)]
        u_prev = u
    trace = Trace(
        t=np.asarray(ts), x=np.asarray(xs).reshape(-1, 3), v=np.asarray(vs).reshape(-1, 3),
        u=np.asarray(us).reshape(-1, 3), modes=tuple(modes), sigmas=np.asarray(sig).reshape(-1, 4),
        upsilon=np.asarray(ups), final_x=np.asarray(x), final_v=np.asarray(v), dt=dt,
    )
    return PlantRun(
        trace, np.asarray(est).reshape(-1, 3), np.asarray(vest).reshape(-1, 3), saturations,
        tuple((t0, t1, tuple(float(c) for c in d)) for t0, t1, d in pulses),
    )


def simulate_plant(controller, plant: PlantConfig, x0, v0, duration: float, dt: float, seed: int = 0) -> Trace:
    """The `Trace` of `run_plant` (true states; same type as `minifab.control.simulate.simulate`).

    Parameters
    ----------
    controller : object
        Anything with ``step(x, v)`` returning a `ControlOutput`, e.g. `plant_controller`'s guard.
    plant : PlantConfig
        The plant.
    x0 : sequence of 3 float
        The true start state.
    v0 : sequence of 3 float
        The true start velocity (also the observer's v̂₀).
    duration : float
        The simulated time (s), > 0.
    dt : float
        The control period (s), > 0.
    seed : int, optional
        The seed of the noise and pulse draws.

    Returns
    -------
    Trace
        The trace of the true states.
    """
    return run_plant(controller, plant, x0, v0, duration, dt, seed).trace
