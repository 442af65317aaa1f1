"""A planar (Sawyer) motor plant (§2): four linear motors, skew derating, a quantised noisy sensor, disturbances.

The ideal model of eq. (1) is ẍ = u. A real courier (docs/plant.md derives everything here):

- Four linear motors in the body frame: two x-motors at y = ±d_y and two y-motors at x = ±d_x, motor k pushing
  with |f_k| ≤ F_k. The wrench is (F_x, F_y, τ) = W f and the acceleration a = (F_x/m, F_y/m, τ/J). The image of
  the box of motor forces is a zonotope with 4 generators g_k = a(F_k e_k), i.e. a rhombic dodecahedron (§2): its
  12 faces come in ± pairs, one per pair of generators, with normal n = g_i × g_j and support h = Σ_k |nᵀg_k|, so
  q = ±n/h in the form of eq. (4). `MotorGeometry()` reproduces Table 1's x, y and θ coefficients exactly; the
  x–y coefficients of the 8 mixed faces are provably 0.0135 (Table 1 prints 0.014: see docs/plant.md).
- Force capability falls with skew |θ| to zero at θ₀ = 1.8° (§2): every motor's limit is f(θ)·F_k with the
  documented law `cos` (default, f = cos(π/2 · |θ|/θ₀)), `linear` or `sinc`.
- The controller never asks for more than the plant can give anywhere in the area: it is certified with the
  derated envelope Υ_d(u) = Υ(u)·c_rot/f(θ_max) (`derated_envelope`), where c_rot ≥ 1 covers the rotation of the
  body frame by θ.
- Sensor: position quantised to 200 nm (θ to 2 µrad) after bounded uniform noise; an α–β observer driven by the
  commanded acceleration estimates the state, with a rigorous ℓ1 bound on its error (`Observer.error_bounds`).
- Bounded force/torque disturbance pulses.
- Robustness: the area is certified shrunk by `robustness_margin` (estimation error, one control period of travel,
  the extra stopping distance of the velocity uncertainty and of one pulse).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from minifab.control.envelope import Envelope
from minifab.control.errors import ControlError
from minifab.control.motors import MotorGeometry, SkewDerating
from minifab.control.sensing import DisturbancePulses, Observer, SensorModel

__all__ = ["MotorDrive", "PlantConfig", "derated_envelope", "rotation_factor"]


# --- the plant -----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant simulation needs. `substep` is the largest integration step (s) inside a control
    period (the force is held, ZOH, over the period; derating and disturbances are evaluated per substep).
    `rotate`: forces act in the body frame, rotated by θ (the drive rotates commands by the sensed θ). `seed`: the
    random stream of a run (noise, pulses).

    Parameters
    ----------
    geometry : MotorGeometry, optional
        The motors, mass and inertia.
    derating : SkewDerating, optional
        The skew derating law.
    sensor : SensorModel, optional
        The position sensor.
    observer : Observer, optional
        The state observer.
    disturbance : DisturbancePulses, optional
        The disturbance pulses.
    substep : float, optional
        The largest integration step inside a control period (s).
    rotate : bool, optional
        Whether forces act in the body frame, rotated by θ.
    seed : int, optional
        The random stream of a run (noise, pulses).

    Raises
    ------
    ControlError
        If substep is not positive and finite.
    """

    geometry: MotorGeometry = dataclasses.field(default_factory=MotorGeometry)
    derating: SkewDerating = dataclasses.field(default_factory=SkewDerating)
    sensor: SensorModel = dataclasses.field(default_factory=SensorModel)
    observer: Observer = dataclasses.field(default_factory=Observer)
    disturbance: DisturbancePulses = dataclasses.field(default_factory=DisturbancePulses)
    substep: float = 1e-4
    rotate: bool = True
    seed: int = 0  # noise and disturbance draws of a run

    def __post_init__(self) -> None:
        if not (math.isfinite(self.substep) and self.substep > 0):
            raise ControlError(f"plant substep must be a positive number of seconds, got {self.substep!r}")

    def envelope(self) -> Envelope:
        """The motors' (undrated) envelope, `MotorGeometry.envelope`.

        Returns
        -------
        Envelope
            The 12-face envelope of eq. (4).
        """
        return self.geometry.envelope()

    def unmodelled_accel(self, dt: float, velocity_norm) -> np.ndarray:
        """Bound on |ẍ − u| per axis seen by the observer: the disturbance, plus for x, y the turn of the body-fixed
        force within a period and the commutation angle error, (θ̇_max dt + sensor θ error)·max‖a_xy‖.

        Parameters
        ----------
        dt : float
            The control period (s).
        velocity_norm : sequence of 3 float
            The diagonal of V of eq. (3) (its θ entry bounds θ̇).

        Returns
        -------
        ndarray, shape (3,)
            The bound per axis.
        """
        extra = 0.0
        if self.rotate:
            reach = float(np.max(np.linalg.norm(self.geometry.vertex_accelerations()[:, :2], axis=1)))
            turn = dt / math.sqrt(float(np.asarray(velocity_norm, dtype=float)[2]))
            extra = reach * (turn + float(self.sensor.error_bound()[2]))
        return self.disturbance.accel_bound(self.geometry) + np.array([extra, extra, 0.0]) + 1e-6


class MotorDrive:
    """Allocation of a body acceleration to the four motors: the force vector f with A f = a whose largest
    |f_k|/F_k is least — so a is feasible with capability factor c iff Υ(a) ≤ c (the zonotope's gauge).

    Parameters
    ----------
    geometry : MotorGeometry
        The motors.
    """

    def __init__(self, geometry: MotorGeometry) -> None:
        self.geometry = geometry
        self.limits = np.asarray(geometry.force_limits)
        M = geometry.accel_matrix() * self.limits  # acceleration per unit *relative* force s_k = f_k/F_k
        self._pinv = np.linalg.pinv(M)
        null = np.linalg.svd(M)[2][-1]
        self._null = null
        # min_t max_k |s_k + t n_k| is the least of the 8 lines ±(s_k + t n_k) at their pairwise crossings.
        slopes = np.concatenate([null, -null])
        i, j = np.triu_indices(8, 1)
        keep = np.abs(slopes[i] - slopes[j]) > 1e-12
        self._i, self._j = i[keep], j[keep]
        self._slopes = slopes

    def relative_forces(self, accel) -> np.ndarray:
        """s = f/F (4,) with A(F s) = accel and max|s_k| minimal.

        Parameters
        ----------
        accel : array_like, shape (3,)
            The body acceleration.

        Returns
        -------
        ndarray, shape (4,)
            The relative forces s_k = f_k/F_k.
        """
        s = self._pinv @ np.asarray(accel, dtype=float)
        c = np.concatenate([s, -s])
        m = self._slopes
        t = (c[self._j] - c[self._i]) / (m[self._i] - m[self._j])
        values = np.max(c[None, :] + t[:, None] * m[None, :], axis=1)
        best = t[int(np.argmin(values))]
        return s + best * self._null

    def forces(self, accel) -> np.ndarray:
        """The motor forces f = F s of `relative_forces`.

        Parameters
        ----------
        accel : array_like, shape (3,)
            The body acceleration.

        Returns
        -------
        ndarray, shape (4,)
            The forces f_k (N).
        """
        return self.relative_forces(accel) * self.limits

    def acceleration(self, forces) -> np.ndarray:
        """The body acceleration A f of motor forces.

        Parameters
        ----------
        forces : array_like, shape (4,)
            The forces f_k (N).

        Returns
        -------
        ndarray, shape (3,)
            (ẍ, ÿ, θ̈) in the body frame.
        """
        return self.geometry.accel_matrix() @ np.asarray(forces, dtype=float)


def rotation_factor(plant: PlantConfig, theta_max: float) -> float:
    """c_rot ≥ 1 with Υ(R(−φ)u) ≤ c_rot Υ(u) for |φ| ≤ theta_max (R rotates x, y): Υ((R − I)u) ≤ max‖q_xy‖ ·
    2 sin(φ/2) ‖u_xy‖ and ‖u_xy‖ ≤ Υ(u) max_{p ∈ envelope} ‖p_xy‖.

    Parameters
    ----------
    plant : PlantConfig
        The plant (1 if it does not rotate forces).
    theta_max : float
        The largest |φ| (rad).

    Returns
    -------
    float
        c_rot ≥ 1.
    """
    if not plant.rotate:
        return 1.0
    q = plant.envelope().q
    reach = float(np.max(np.linalg.norm(plant.geometry.vertex_accelerations()[:, :2], axis=1)))
    return 1.0 + float(np.max(np.linalg.norm(q[:, :2], axis=1))) * 2.0 * math.sin(abs(theta_max) / 2) * reach


def derated_envelope(plant: PlantConfig, theta_bounds) -> tuple[Envelope, float, float]:
    """The envelope the controller may use anywhere with θ in `theta_bounds`: faces q_i · c_rot / f(θ_max).

    Returns (envelope, f(θ_max), c_rot). Every u with Υ_d(u) ≤ 1 is feasible for the motors at every θ in the
    bounds (f is non-increasing in |θ|), after the drive rotates it by a sensed angle within the sensor error.

    Parameters
    ----------
    plant : PlantConfig
        The plant.
    theta_bounds : sequence of 2 float
        [θ_min, θ_max] of the area (rad).

    Returns
    -------
    envelope : Envelope
        The derated envelope Υ_d.
    factor : float
        f(θ_max).
    rotation : float
        c_rot.

    Raises
    ------
    ControlError
        If the θ bounds reach the skew angle θ₀, where the motors have no force.
    """
    theta_max = max(abs(float(theta_bounds[0])), abs(float(theta_bounds[1])))
    factor = plant.derating.factor(theta_max)
    if factor <= 0.0:
        raise ControlError(
            f"θ bound {theta_max:.4g} rad reaches the skew angle {plant.derating.zero_angle:.4g} rad where the motors "
            "have no force (§2): narrow the area's θ bounds"
        )
    c_rot = rotation_factor(plant, theta_max + float(plant.sensor.error_bound()[2]))
    q = plant.envelope().q * (c_rot / factor)
    return Envelope(tuple(map(tuple, q))), factor, c_rot


