"""Sensing of the planar plant (docs/plant.md): the quantised noisy position sensor, the α–β observer with its rigorous
ℓ1 error bound (`Observer.error_bounds`), and bounded force/torque disturbance pulses."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from minifab.control.errors import ControlError
from minifab.control.motors import MotorGeometry

__all__ = ["DisturbancePulses", "Observer", "SensorModel"]


# --- sensing and estimation --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SensorModel:
    """y = Q(x + n): bounded uniform noise |n_j| ≤ noise_j, then rounding to the quantum (200 nm, 2 µrad).

    Parameters
    ----------
    quantum : float, optional
        The position quantum (m); 0: no rounding.
    angle_quantum : float, optional
        The θ quantum (rad); 0: no rounding.
    noise : float, optional
        The bound of the uniform position noise (m).
    angle_noise : float, optional
        The bound of the uniform θ noise (rad).

    Raises
    ------
    ControlError
        If a value is negative or not finite.
    """

    quantum: float = 2e-7
    angle_quantum: float = 2e-6
    noise: float = 1e-7
    angle_noise: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("quantum", "angle_quantum", "noise", "angle_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ControlError(f"sensor {name} must be a finite number ≥ 0, got {value!r}")

    def error_bound(self) -> np.ndarray:
        """|y_j − x_j| ≤ noise_j + quantum_j/2 per axis.

        Returns
        -------
        ndarray, shape (3,)
            The measurement error bound per axis.
        """
        return np.array([self.noise + self.quantum / 2] * 2 + [self.angle_noise + self.angle_quantum / 2])

    def measure(self, x, rng: np.random.Generator) -> np.ndarray:
        """One measurement y = Q(x + n) of the true pose.

        Parameters
        ----------
        x : array_like, shape (3,)
            The true pose (x, y, θ).
        rng : numpy.random.Generator
            The noise stream.

        Returns
        -------
        ndarray, shape (3,)
            The measurement y.
        """
        bound = np.array([self.noise, self.noise, self.angle_noise])
        quantum = np.array([self.quantum, self.quantum, self.angle_quantum])
        noisy = np.asarray(x, dtype=float) + rng.uniform(-1.0, 1.0, 3) * bound
        safe = np.where(quantum > 0, quantum, 1.0)
        return np.where(quantum > 0, np.round(noisy / safe) * safe, noisy)


@dataclass(frozen=True)
class Observer:
    """α–β observer with the commanded acceleration as input, a double pole at p = exp(−ω dt) per axis.

    Predict x̂⁻ = x̂ + v̂ dt + ½u dt², v̂⁻ = v̂ + u dt; correct with r = y − x̂⁻: x̂ = x̂⁻ + a r, v̂ = v̂⁻ + (b/dt) r,
    a = 1 − p², b = (1 − p)². Without noise and disturbance the estimate is exact (no lag from the commands).

    Parameters
    ----------
    bandwidth : float, optional
        ω (rad/s).

    Raises
    ------
    ControlError
        If the bandwidth is not positive and finite.
    """

    bandwidth: float = 300.0  # ω, rad/s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ControlError(f"observer bandwidth must be a positive finite number (rad/s), got {self.bandwidth!r}")

    def gains(self, dt: float) -> tuple[float, float]:
        """The correction gains for the control period dt.

        Parameters
        ----------
        dt : float
            The control period (s).

        Returns
        -------
        tuple of (float, float)
            (a, b) = (1 − p², (1 − p)²) with p = exp(−ω dt).
        """
        p = math.exp(-self.bandwidth * dt)
        return 1.0 - p * p, (1.0 - p) ** 2

    def error_bounds(self, dt: float, measurement: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rigorous bounds (per axis) on |x̂ − x| and |v̂ − v| for |y − x| ≤ measurement, |ẍ − u| ≤ accel.

        The error z = (e, ε dt) obeys z⁺ = A z + b_n n + b_x D_x + b_v D_v with |D_x| ≤ ½ accel dt², |D_v| ≤ accel dt²,
        so sup|z| ≤ Σ_j |A^j b|·bound (the ℓ1 norm of the impulse response) plus the start transient (x̂₀ = y₀,
        v̂₀ = v₀: z₀ = (n₀, 0)).

        Parameters
        ----------
        dt : float
            The control period (s).
        measurement : ndarray, shape (3,)
            The bound on |y − x| per axis.
        accel : ndarray, shape (3,)
            The bound on |ẍ − u| per axis.

        Returns
        -------
        position : ndarray, shape (3,)
            The bound on |x̂ − x| per axis.
        velocity : ndarray, shape (3,)
            The bound on |v̂ − v| per axis.
        """
        a, b = self.gains(dt)
        A = np.array([[1.0 - a, 1.0 - a], [-b, 1.0 - b]])
        inputs = [np.array([a, b]), np.array([-(1.0 - a), b - 1.0]), np.array([0.0, -1.0])]
        sums = [np.zeros(2) for _ in inputs]
        start = np.zeros(2)
        M = np.eye(2)
        for _ in range(200000):
            for s, vec in zip(sums, inputs, strict=True):
                s += np.abs(M @ vec)
            start = np.maximum(start, np.abs(M[:, 0]))
            M = A @ M
            if np.abs(M).max() < 1e-17:
                break
        meas, acc = np.asarray(measurement, dtype=float), np.asarray(accel, dtype=float)
        z = np.outer(sums[0] + start, meas) + np.outer(sums[1], 0.5 * acc * dt * dt) + np.outer(sums[2], acc * dt * dt)
        return z[0], z[1] / dt


# --- disturbances ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DisturbancePulses:
    """`count` non-overlapping pulses of `duration` s starting in `window`, each a constant world-frame force
    ‖(F_x, F_y)‖ ≤ force (N) and torque |τ| ≤ torque (N·m) in a random direction.

    Parameters
    ----------
    force : float, optional
        The bound on the pulse force (N).
    torque : float, optional
        The bound on the pulse torque (N·m).
    duration : float, optional
        The length of each pulse (s), > 0.
    count : int, optional
        The number of pulses (0: none).
    window : tuple of (float, float), optional
        [start, end] (s) of the pulses' start times.

    Raises
    ------
    ControlError
        If a value is out of range.
    """

    force: float = 0.0
    torque: float = 0.0
    duration: float = 0.005
    count: int = 0
    window: tuple[float, float] = (0.0, 0.2)

    def __post_init__(self) -> None:
        for name in ("force", "torque"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ControlError(f"disturbance {name} must be a finite number ≥ 0, got {value!r}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ControlError(f"disturbance pulse duration must be > 0, got {self.duration!r}")
        if not (isinstance(self.count, int) and self.count >= 0):
            raise ControlError(f"disturbance pulse count must be an integer ≥ 0, got {self.count!r}")
        lo, hi = (float(self.window[0]), float(self.window[1]))
        if not (0 <= lo <= hi and math.isfinite(hi)):
            raise ControlError(f"disturbance window must be [start, end] with 0 ≤ start ≤ end, got {self.window!r}")
        object.__setattr__(self, "window", (lo, hi))

    def accel_bound(self, geometry: MotorGeometry) -> np.ndarray:
        """Per-axis bound on the disturbance acceleration: (F/m, F/m, τ/J).

        Parameters
        ----------
        geometry : MotorGeometry
            The courier's mass and inertia.

        Returns
        -------
        ndarray, shape (3,)
            The bound per axis.
        """
        return np.array([self.force / geometry.mass] * 2 + [self.torque / geometry.inertia])

    def draw(self, rng: np.random.Generator, geometry: MotorGeometry) -> list[tuple[float, float, np.ndarray]]:
        """[(t_start, t_end, world acceleration)] sorted, non-overlapping (later starts pushed back if needed).

        Parameters
        ----------
        rng : numpy.random.Generator
            The random stream.
        geometry : MotorGeometry
            The courier's mass and inertia.

        Returns
        -------
        list of (float, float, ndarray)
            The pulses (empty if there are none or they are zero).
        """
        if self.count == 0 or (self.force == 0 and self.torque == 0):
            return []
        starts = np.sort(rng.uniform(self.window[0], self.window[1], self.count))
        pulses, free = [], 0.0
        for t0 in starts:
            t0 = max(float(t0), free)
            phi = rng.uniform(0.0, 2.0 * math.pi)
            force = self.force * rng.uniform(0.5, 1.0)
            torque = self.torque * rng.uniform(-1.0, 1.0)
            accel = np.array([force * math.cos(phi) / geometry.mass, force * math.sin(phi) / geometry.mass,
                              torque / geometry.inertia])
            pulses.append((t0, t0 + self.duration, accel))
            free = t0 + self.duration
        return pulses
