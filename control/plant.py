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
import itertools
import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from minifab.control.certify import Certificate, certify
from minifab.control.domain import ConvexDomain
from minifab.control.envelope import Envelope
from minifab.control.errors import ControlError, DomainError
from minifab.control.params import ControllerParams

#: The angle at which a Sawyer motor's force capability reaches zero (§2): 1.8°.
SKEW_ZERO = math.radians(1.8)
DERATING_LAWS = ("cos", "linear", "sinc")


# --- motors and the acceleration envelope ------------------------------------------------------------------------
@dataclass(frozen=True)
class MotorGeometry:
    """Four linear motors in the body frame (default: reproduces Table 1).

    force_limits: F_k in N for (x-motor at +d_y, x-motor at −d_y, y-motor at +d_x, y-motor at −d_x).
    offsets: (d_y, d_x) in m, the lever arms of the x-motors and of the y-motors.
    mass in kg, inertia (about the reference point, the centre of mass) in kg·m².
    """

    force_limits: tuple[float, float, float, float] = (25.0, 25.0, 25.0, 25.0)
    offsets: tuple[float, float] = (0.05, 0.05)
    mass: float = 1.35
    inertia: float = 4.465e-3

    def __post_init__(self) -> None:
        limits = tuple(float(f) for f in self.force_limits)
        offsets = tuple(float(d) for d in self.offsets)
        if len(limits) != 4 or not all(math.isfinite(f) and f > 0 for f in limits):
            raise ControlError(f"motor force_limits must be 4 positive finite numbers (N), got {self.force_limits!r}")
        if len(offsets) != 2 or not all(math.isfinite(d) and d > 0 for d in offsets):
            raise ControlError(f"motor offsets must be 2 positive finite lever arms (m), got {self.offsets!r}")
        for name in ("mass", "inertia"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ControlError(f"{name} must be a positive finite number, got {value!r}")
        object.__setattr__(self, "force_limits", limits)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "inertia", float(self.inertia))

    def wrench_matrix(self) -> np.ndarray:
        """W (3×4): the body wrench (F_x, F_y, τ) of unit motor forces; τ = x F_y − y F_x about the centre."""
        dy, dx = self.offsets
        return np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [-dy, dy, dx, -dx]])

    def accel_matrix(self) -> np.ndarray:
        """A (3×4): body acceleration (ẍ, ÿ, θ̈) per unit motor force, diag(1/m, 1/m, 1/J) W."""
        return np.diag([1.0 / self.mass, 1.0 / self.mass, 1.0 / self.inertia]) @ self.wrench_matrix()

    def generators(self) -> np.ndarray:
        """g_k (4×3): the acceleration of motor k alone at full force; the envelope is Σ_k [−1, 1] g_k."""
        return (self.accel_matrix() * np.asarray(self.force_limits)).T

    def envelope(self) -> Envelope:
        """The 12-face envelope of eq. (4) for the box |f_k| ≤ F_k: the zonotope's faces ±n/h, n = g_i × g_j."""
        return Envelope(tuple(map(tuple, zonotope_faces(self.generators()))))

    def vertex_accelerations(self) -> np.ndarray:
        """All 16 corner accelerations Σ_k ±g_k (the zonotope's vertices are among them)."""
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=4)))
        return signs @ self.generators()


def zonotope_faces(generators: np.ndarray) -> np.ndarray:
    """The 12 face vectors q (Υ = max qᵀu) of the zonotope Σ_k [−1, 1] g_k for 4 generators in general position.

    Each pair (i, j) spans a pair of opposite faces with normal n = g_i × g_j; the support of the zonotope along n is
    h = Σ_k |nᵀg_k| (the pair's own terms vanish), so the face is nᵀu ≤ h, i.e. q = n/h (and −q opposite).
    """
    g = np.asarray(generators, dtype=float)
    faces = []
    for i, j in itertools.combinations(range(len(g)), 2):
        n = np.cross(g[i], g[j])
        h = float(np.sum(np.abs(g @ n)))
        if np.linalg.norm(n) <= 1e-12 * np.linalg.norm(g[i]) * np.linalg.norm(g[j]) or h <= 0.0:
            raise ControlError(
                f"motors {i} and {j} are parallel or the motors do not span (x, y, θ): no 12-face envelope"
            )
        faces += [n / h, -n / h]
    return np.array(faces)


# --- skew derating -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkewDerating:
    """Force capability factor f(θ) ∈ [0, 1], even, non-increasing in |θ|, f(0) = 1, f(±θ₀) = 0 (§2).

    cos: f = cos(π/2 · r); linear: f = 1 − r; sinc: f = sin(πr)/(πr) (the tooth phase averaged over a motor of
    length L = pitch/θ₀); r = |θ|/θ₀.
    """

    law: str = "cos"
    zero_angle: float = SKEW_ZERO

    def __post_init__(self) -> None:
        if self.law not in DERATING_LAWS:
            raise ControlError(f"unknown skew derating law {self.law!r} (known: {', '.join(DERATING_LAWS)})")
        if not (math.isfinite(self.zero_angle) and self.zero_angle > 0):
            raise ControlError(f"skew zero angle must be positive and finite, got {self.zero_angle!r}")

    def factor(self, theta: float) -> float:
        r = abs(float(theta)) / self.zero_angle
        if r >= 1.0:
            return 0.0
        if self.law == "cos":
            return math.cos(0.5 * math.pi * r)
        if self.law == "linear":
            return 1.0 - r
        return 1.0 if r == 0.0 else math.sin(math.pi * r) / (math.pi * r)


# --- sensing and estimation --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SensorModel:
    """y = Q(x + n): bounded uniform noise |n_j| ≤ noise_j, then rounding to the quantum (200 nm, 2 µrad)."""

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
        """|y_j − x_j| ≤ noise_j + quantum_j/2 per axis."""
        return np.array([self.noise + self.quantum / 2] * 2 + [self.angle_noise + self.angle_quantum / 2])

    def measure(self, x, rng: np.random.Generator) -> np.ndarray:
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
    """

    bandwidth: float = 300.0  # ω, rad/s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ControlError(f"observer bandwidth must be a positive finite number (rad/s), got {self.bandwidth!r}")

    def gains(self, dt: float) -> tuple[float, float]:
        p = math.exp(-self.bandwidth * dt)
        return 1.0 - p * p, (1.0 - p) ** 2

    def error_bounds(self, dt: float, measurement: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rigorous bounds (per axis) on |x̂ − x| and |v̂ − v| for |y − x| ≤ measurement, |ẍ − u| ≤ accel.

        The error z = (e, ε dt) obeys z⁺ = A z + b_n n + b_x D_x + b_v D_v with |D_x| ≤ ½ accel dt², |D_v| ≤ accel dt²,
        so sup|z| ≤ Σ_j |A^j b|·bound (the ℓ1 norm of the impulse response) plus the start transient (x̂₀ = y₀,
        v̂₀ = v₀: z₀ = (n₀, 0)).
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
    ‖(F_x, F_y)‖ ≤ force (N) and torque |τ| ≤ torque (N·m) in a random direction."""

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
        """Per-axis bound on the disturbance acceleration: (F/m, F/m, τ/J)."""
        return np.array([self.force / geometry.mass] * 2 + [self.torque / geometry.inertia])

    def draw(self, rng: np.random.Generator, geometry: MotorGeometry) -> list[tuple[float, float, np.ndarray]]:
        """[(t_start, t_end, world acceleration)] sorted, non-overlapping (later starts pushed back if needed)."""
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


# --- the plant -----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant simulation needs. `substep` is the largest integration step (s) inside a control
    period (the force is held, ZOH, over the period; derating and disturbances are evaluated per substep).
    `rotate`: forces act in the body frame, rotated by θ (the drive rotates commands by the sensed θ). `seed`: the
    random stream of a run (noise, pulses)."""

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
        return self.geometry.envelope()

    def unmodelled_accel(self, dt: float, velocity_norm) -> np.ndarray:
        """Bound on |ẍ − u| per axis seen by the observer: the disturbance, plus for x, y the turn of the body-fixed
        force within a period and the commutation angle error, (θ̇_max dt + sensor θ error)·max‖a_xy‖."""
        extra = 0.0
        if self.rotate:
            reach = float(np.max(np.linalg.norm(self.geometry.vertex_accelerations()[:, :2], axis=1)))
            turn = dt / math.sqrt(float(np.asarray(velocity_norm, dtype=float)[2]))
            extra = reach * (turn + float(self.sensor.error_bound()[2]))
        return self.disturbance.accel_bound(self.geometry) + np.array([extra, extra, 0.0]) + 1e-6


class MotorDrive:
    """Allocation of a body acceleration to the four motors: the force vector f with A f = a whose largest
    |f_k|/F_k is least — so a is feasible with capability factor c iff Υ(a) ≤ c (the zonotope's gauge)."""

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
        """s = f/F (4,) with A(F s) = accel and max|s_k| minimal."""
        s = self._pinv @ np.asarray(accel, dtype=float)
        c = np.concatenate([s, -s])
        m = self._slopes
        t = (c[self._j] - c[self._i]) / (m[self._i] - m[self._j])
        values = np.max(c[None, :] + t[:, None] * m[None, :], axis=1)
        best = t[int(np.argmin(values))]
        return s + best * self._null

    def forces(self, accel) -> np.ndarray:
        return self.relative_forces(accel) * self.limits

    def acceleration(self, forces) -> np.ndarray:
        return self.geometry.accel_matrix() @ np.asarray(forces, dtype=float)


def rotation_factor(plant: PlantConfig, theta_max: float) -> float:
    """c_rot ≥ 1 with Υ(R(−φ)u) ≤ c_rot Υ(u) for |φ| ≤ theta_max (R rotates x, y): Υ((R − I)u) ≤ max‖q_xy‖ ·
    2 sin(φ/2) ‖u_xy‖ and ‖u_xy‖ ≤ Υ(u) max_{p ∈ envelope} ‖p_xy‖."""
    if not plant.rotate:
        return 1.0
    q = plant.envelope().q
    reach = float(np.max(np.linalg.norm(plant.geometry.vertex_accelerations()[:, :2], axis=1)))
    return 1.0 + float(np.max(np.linalg.norm(q[:, :2], axis=1))) * 2.0 * math.sin(abs(theta_max) / 2) * reach


def derated_envelope(plant: PlantConfig, theta_bounds) -> tuple[Envelope, float, float]:
    """The envelope the controller may use anywhere with θ in `theta_bounds`: faces q_i · c_rot / f(θ_max).

    Returns (envelope, f(θ_max), c_rot). Every u with Υ_d(u) ≤ 1 is feasible for the motors at every θ in the
    bounds (f is non-increasing in |θ|), after the drive rotates it by a sensed angle within the sensor error.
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


# --- robustness margin and certification ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RobustnessMargin:
    """How far the certified area is shrunk inside 𝒫 (translation faces in m, θ faces in rad) and why."""

    translation: float
    angle: float
    position_error: tuple[float, float, float]  # observer bound on |x̂ − x|
    velocity_error: tuple[float, float, float]  # observer bound on |v̂ − v|
    terms: dict  # name → (translation, angle) contribution

    def as_dict(self) -> dict:
        return {
            "translation": self.translation,
            "angle": self.angle,
            "position_error": list(self.position_error),
            "velocity_error": list(self.velocity_error),
            "terms": {k: list(v) for k, v in self.terms.items()},
        }


def _min_normal_accel(envelope: Envelope) -> tuple[float, float]:
    """Smallest acceleration available along any translation direction (sampled, 1 % slack) and along ±θ."""
    phi = np.linspace(0.0, 2.0 * math.pi, 3601)
    dirs = np.column_stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])
    worst = float(np.max(dirs @ envelope.q.T))
    ups_theta = max(envelope.upsilon((0.0, 0.0, 1.0)), envelope.upsilon((0.0, 0.0, -1.0)))
    return 0.99 / worst, 1.0 / ups_theta


def robustness_margin(
    plant: PlantConfig, envelope: Envelope, velocity_norm, dt: float
) -> RobustnessMargin:
    """The margin m = E + v_n dt + (v_n ΔV + ΔV²/2)/a_n + ½ a_d T_d², per face kind (docs/plant.md).

    E: observer bound on the position error; v_n: the largest speed normal to a face with ‖ẋ‖_V ≤ 1; a_n: the
    smallest derated acceleration along a face normal; ΔV = velocity-estimate bound + a_d T_d (one pulse); a_d T_d²/2:
    the drift during a pulse.
    """
    pos, vel = plant.observer.error_bounds(dt, plant.sensor.error_bound(), plant.unmodelled_accel(dt, velocity_norm))
    V = np.asarray(velocity_norm, dtype=float)
    a_d = plant.disturbance.accel_bound(plant.geometry) if plant.disturbance.count else np.zeros(3)
    T = plant.disturbance.duration if plant.disturbance.count else 0.0
    a_xy, a_th = _min_normal_accel(envelope)
    rows = {
        "estimation": (float(np.hypot(pos[0], pos[1])), float(pos[2])),
        "sampling": (dt / math.sqrt(min(V[0], V[1])), dt / math.sqrt(V[2])),
    }
    dv = (float(np.hypot(vel[0], vel[1]) + np.hypot(a_d[0], a_d[1]) * T), float(vel[2] + a_d[2] * T))
    vn = (1.0 / math.sqrt(min(V[0], V[1])), 1.0 / math.sqrt(V[2]))
    rows["velocity uncertainty"] = tuple((vn[i] * dv[i] + 0.5 * dv[i] ** 2) / (a_xy, a_th)[i] for i in range(2))
    rows["pulse drift"] = (0.5 * float(np.hypot(a_d[0], a_d[1])) * T * T, 0.5 * float(a_d[2]) * T * T)
    trans = sum(r[0] for r in rows.values())
    ang = sum(r[1] for r in rows.values())
    return RobustnessMargin(trans, ang, tuple(map(float, pos)), tuple(map(float, vel)), rows)


def shrink_domain(domain: ConvexDomain, translation: float, angle: float) -> ConvexDomain:
    """𝒫 with every translation face moved inward by `translation` and the θ bounds by `angle`."""
    lo, hi = domain.theta
    if hi - lo <= 2 * angle:
        raise DomainError(f"θ bounds [{lo:g}, {hi:g}] are narrower than twice the robustness margin {angle:.3g} rad")
    inner = Polygon(domain.polygon).buffer(-translation, join_style="mitre") if translation > 0 else \
        Polygon(domain.polygon)
    if inner.is_empty or not isinstance(inner, Polygon) or inner.area <= 0:
        raise DomainError(f"the region is too small for the robustness margin {translation:.3g} m")
    inner = shapely.simplify(inner, 0.0)
    return ConvexDomain.from_polygon(list(inner.exterior.coords)[:-1], (lo + angle, hi - angle))


@dataclass(frozen=True)
class PlantCertificate:
    """A certificate for the plant: the controller's certificate (derated envelope, shrunk area) and its basis.

    `floor`: the guard keeps the estimate at β_i ≥ floor inside the certified area (`plant_sim.SampledDataGuard`);
    floor is the clearance ‖w‖/λ_w that a noise-level w needs and is part of the margin.
    """

    certificate: Certificate
    domain: ConvexDomain  # the real area 𝒫
    derating: float  # f(θ_max)
    rotation: float  # c_rot
    margin: RobustnessMargin
    control_period: float
    floor: float

    def as_dict(self) -> dict:
        return {
            "derating_factor": self.derating,
            "rotation_factor": self.rotation,
            "derated_faces": [list(q) for q in self.certificate.params.envelope.faces],
            "margin": self.margin.as_dict(),
            "clamp_floor": self.floor,
            "certified_polygon": [list(p) for p in self.certificate.domain.polygon],
            "certified_theta": list(self.certificate.domain.theta),
            "control_period": self.control_period,
        }

    def start_ok(self, x) -> bool:
        """Whether a start position has the floor's clearance in the certified area (the plant controller's domain
        adds this to the hybrid controller's)."""
        return bool(self.certificate.domain.margin(x) >= self.floor)


def certify_for_plant(
    domain: ConvexDomain, goal, params: ControllerParams, plant: PlantConfig, dt: float
) -> PlantCertificate:
    """Certify `domain` for the real courier: ControllerParams(envelope=derated) on 𝒫 shrunk by the margin.

    Two passes: the first certificate's λ_w sets the clamp floor (quiet velocity-error bound / λ_w), which is added
    to the margin of the second (the one returned).
    """
    envelope, factor, c_rot = derated_envelope(plant, domain.theta)
    derated = dataclasses.replace(params, envelope=envelope)
    margin = robustness_margin(plant, envelope, params.velocity_norm, dt)
    first = certify(shrink_domain(domain, margin.translation, margin.angle), goal, derated)
    floor = clamp_floor(plant, first, dt)
    margin = with_floor(margin, floor)
    inner = shrink_domain(domain, margin.translation, margin.angle)
    return PlantCertificate(certify(inner, goal, derated), domain, factor, c_rot, margin, dt, floor)


def clamp_floor(plant: PlantConfig, certificate: Certificate, dt: float) -> float:
    """The guard's clamp floor for a certificate: the quiet velocity-error bound over its λ_w (the clearance a
    noise-level w needs to enter Φ_V's domain), at most a quarter of its slab."""
    velocity_norm = certificate.params.velocity_norm
    quiet_accel = plant.unmodelled_accel(dt, velocity_norm) - plant.disturbance.accel_bound(plant.geometry)
    _, quiet = plant.observer.error_bounds(dt, plant.sensor.error_bound(), quiet_accel)
    return min(float(np.linalg.norm(quiet)) / certificate.clearance_rate, 0.25 * certificate.slab)


def with_floor(margin: RobustnessMargin, floor: float) -> RobustnessMargin:
    """`margin` with the clamp floor added to both kinds of face (term "clamp floor")."""
    terms = dict(margin.terms)
    terms["clamp floor"] = (floor, floor)
    return dataclasses.replace(margin, translation=margin.translation + floor, angle=margin.angle + floor,
                               terms=terms)
