"""Robustness of a certificate on the planar plant (docs/plant.md §4): the margin by which an area is shrunk
(estimation error, one control period of travel, the extra stopping distance of the velocity uncertainty and of one
pulse), and certification of the shrunk area with the derated envelope."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from minifab.control.certify import Certificate, certify
from minifab.control.domain import ConvexDomain
from minifab.control.envelope import Envelope
from minifab.control.errors import DomainError
from minifab.control.params import ControllerParams
from minifab.control.plant import PlantConfig, derated_envelope

__all__ = [
    "PlantCertificate",
    "RobustnessMargin",
    "certify_for_plant",
    "clamp_floor",
    "robustness_margin",
    "shrink_domain",
    "with_floor",
]


# --- robustness margin and certification ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RobustnessMargin:
    """How far the certified area is shrunk inside 𝒫 (translation faces in m, θ faces in rad) and why.

    Parameters
    ----------
    translation : float
        The margin of the translation faces (m).
    angle : float
        The margin of the θ faces (rad).
    position_error : tuple of 3 float
        The observer bound on |x̂ − x|.
    velocity_error : tuple of 3 float
        The observer bound on |v̂ − v|.
    terms : dict
        name → (translation, angle) contribution.
    """

    translation: float
    angle: float
    position_error: tuple[float, float, float]  # observer bound on |x̂ − x|
    velocity_error: tuple[float, float, float]  # observer bound on |v̂ − v|
    terms: dict  # name → (translation, angle) contribution

    def as_dict(self) -> dict:
        """The margin as a JSON-ready dict.

        Returns
        -------
        dict
            translation, angle, position_error, velocity_error and terms (lists).
        """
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

    Parameters
    ----------
    plant : PlantConfig
        The plant.
    envelope : Envelope
        The derated envelope.
    velocity_norm : sequence of 3 float
        The diagonal of V of eq. (3).
    dt : float
        The control period (s).

    Returns
    -------
    RobustnessMargin
        The margin and its terms.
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
    """𝒫 with every translation face moved inward by `translation` and the θ bounds by `angle`.

    Parameters
    ----------
    domain : ConvexDomain
        The area 𝒫.
    translation : float
        How far each translation face moves inward (m).
    angle : float
        How far each θ bound moves inward (rad).

    Returns
    -------
    ConvexDomain
        The shrunk area.

    Raises
    ------
    DomainError
        If the area or its θ bounds are too small for the margin.
    """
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

    Parameters
    ----------
    certificate : Certificate
        The controller's certificate (derated envelope, shrunk area).
    domain : ConvexDomain
        The real area 𝒫.
    derating : float
        f(θ_max).
    rotation : float
        c_rot.
    margin : RobustnessMargin
        How far the certified area is shrunk inside 𝒫.
    control_period : float
        The control period (s).
    floor : float
        The guard's clamp floor.
    """

    certificate: Certificate
    domain: ConvexDomain  # the real area 𝒫
    derating: float  # f(θ_max)
    rotation: float  # c_rot
    margin: RobustnessMargin
    control_period: float
    floor: float

    def as_dict(self) -> dict:
        """The plant certificate's basis as a JSON-ready dict.

        Returns
        -------
        dict
            derating_factor, rotation_factor, derated_faces, margin, clamp_floor, certified_polygon,
            certified_theta, control_period.
        """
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
        adds this to the hybrid controller's).

        Parameters
        ----------
        x : array_like, shape (3,)
            The start position (x, y, θ).

        Returns
        -------
        bool
            Whether min_i β_i(x) ≥ floor in the certified area.
        """
        return bool(self.certificate.domain.margin(x) >= self.floor)


def certify_for_plant(
    domain: ConvexDomain, goal, params: ControllerParams, plant: PlantConfig, dt: float
) -> PlantCertificate:
    """Certify `domain` for the real courier: ControllerParams(envelope=derated) on 𝒫 shrunk by the margin.

    Two passes: the first certificate's λ_w sets the clamp floor (quiet velocity-error bound / λ_w), which is added
    to the margin of the second (the one returned).

    Parameters
    ----------
    domain : ConvexDomain
        The real area 𝒫.
    goal : sequence of 3 float
        The goal x* = (x, y, θ).
    params : ControllerParams
        The controller parameters (their envelope is replaced by the derated one).
    plant : PlantConfig
        The plant.
    dt : float
        The control period (s).

    Returns
    -------
    PlantCertificate
        The certificate and its basis.

    Raises
    ------
    CertificationError
        If the shrunk area and goal cannot be certified.
    ControlError
        If the θ bounds reach the skew angle, or (DomainError) the area is too small for the margin.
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
    noise-level w needs to enter Φ_V's domain), at most a quarter of its slab.

    Parameters
    ----------
    plant : PlantConfig
        The plant.
    certificate : Certificate
        The certificate whose λ_w and slab bound the floor.
    dt : float
        The control period (s).

    Returns
    -------
    float
        The clamp floor.
    """
    velocity_norm = certificate.params.velocity_norm
    quiet_accel = plant.unmodelled_accel(dt, velocity_norm) - plant.disturbance.accel_bound(plant.geometry)
    _, quiet = plant.observer.error_bounds(dt, plant.sensor.error_bound(), quiet_accel)
    return min(float(np.linalg.norm(quiet)) / certificate.clearance_rate, 0.25 * certificate.slab)


def with_floor(margin: RobustnessMargin, floor: float) -> RobustnessMargin:
    """`margin` with the clamp floor added to both kinds of face (term "clamp floor").

    Parameters
    ----------
    margin : RobustnessMargin
        The margin.
    floor : float
        The clamp floor.

    Returns
    -------
    RobustnessMargin
        A new margin (the argument is unchanged).
    """
    terms = dict(margin.terms)
    terms["clamp floor"] = (floor, floor)
    return dataclasses.replace(margin, translation=margin.translation + floor, angle=margin.angle + floor,
                               terms=terms)
