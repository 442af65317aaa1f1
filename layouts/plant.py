"""A layout certified for the planar-motor plant (`minifab.control.plant`, docs/plant.md §4, docs/agents.md "Plant").

`certify_layout_for_plant(layout, plant, dt)` takes a loaded `Layout` (its areas' domains are the areas eroded by
the footprint, certified for ẍ = u) and returns a `PlantLayout`: for every area one *certified domain*, the area's
domain shrunk by the plant's robustness margin (`robustness_margin` of the area's derated envelope, plus the
largest clamp floor of the area's goals), and every goal of that area (its stations, the goals of its outgoing
transitions) certified on that one domain with the derated envelope (`derated_envelope`). `PlantLayout.layout` is
the same layout with these domains and certificates, so the `CourierBrain` (routing, start areas, hand-over domains,
retreats) works on it unchanged; `PlantLayout.controller(certificate)` is the guarded controller
(`SampledDataGuard` around the `HybridController` with the control period) the brain must run on the plant, and
`minifab.agents.brain.plant.plant_courier_brain` is the brain that runs it.

One certified domain per area (not one per goal, as `certify_for_plant` would give: its floor depends on the goal)
makes the chaining conditions plain. Checked, each refusal naming the area, goal and numbers:

* the area's θ range keeps motor force (the derating is positive; the loader already refuses ranges reaching the
  real motors' θ₀ = 1.8°, `layouts/validation.py`, so this refuses plants whose force vanishes earlier) and the
  area survives the shrink;
* every goal of the area certifies on its certified domain;
* every point where a courier may be at rest in an area — its stations, the goals of its outgoing transitions (it
  waits there for the next grant) and the goals of the transitions *into* it (it is handed over there) — lies in the
  area's certified domain at least the area's clamp floor inside (`PlantCertificate.start_ok` for every controller
  of the area), so the next controller may take over from rest. In particular a transition goal A → B lies in B's
  certified domain.

Hand-over at speed uses `PlantDomainChecker`: the next controller's domain *and* the floor's clearance.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from minifab.control.certify import Certificate
from minifab.control.domain import ConvexDomain
from minifab.control.errors import ControlError
from minifab.control.hybrid import HybridController
from minifab.control.plant import PlantConfig, derated_envelope
from minifab.control.plant_sim import SampledDataGuard
from minifab.control.robustness import (
    PlantCertificate,
    RobustnessMargin,
    clamp_floor,
    robustness_margin,
    shrink_domain,
    with_floor,
)
from minifab.layouts.errors import LayoutError
from minifab.layouts.model import Area, Layout, Station, Transition, certified

__all__ = [
    "AreaCertification",
    "PlantCertificationError",
    "PlantDomainChecker",
    "PlantLayout",
    "certify_layout_for_plant",
]


class PlantCertificationError(LayoutError):
    """The layout cannot be certified for the plant; `problems` lists every area/goal that fails and why.

    Parameters
    ----------
    message : str
        The one-line summary (the only problem, or a count and the first problem).
    problems : list of str, optional
        Every problem found, each as ``FILE: area 'ID': RULE``; defaults to ``[message]``.
    """


@dataclass(frozen=True)
class AreaCertification:
    """One area on the plant: its certified (shrunk) domain, the margin (with the floor) and the derating.

    Parameters
    ----------
    area : str
        The area's id.
    domain : ConvexDomain
        The area's domain 𝒫 (eqs. 5–7) shrunk by `margin`: every controller of the area is certified on it.
    margin : RobustnessMargin
        The plant's robustness margin of the area's derated envelope, with the clamp floor added.
    floor : float
        The largest clamp floor of the area's goals (included in the margin).
    derating : float
        The derating f(θ_max) of the area's θ range.
    rotation : float
        The rotation factor c_rot.
    rest_clearance : tuple of (float, float)
        The least clearance (m, rad) in `domain` of a point where a courier may rest in the area (≥ floor).
    """

    area: str
    domain: ConvexDomain  # the area's domain shrunk by `margin`: every controller of the area is certified on it
    margin: RobustnessMargin
    floor: float  # the largest clamp floor of the area's goals (included in the margin)
    derating: float  # f(θ_max)
    rotation: float  # c_rot
    rest_clearance: tuple[float, float]  # least clearance (m, rad) of a rest point of the area in `domain` (≥ floor)

    def as_dict(self) -> dict:
        """The certification's numbers as a JSON-ready dict.

        Returns
        -------
        dict
            margin_m, margin_rad, floor, derating, rotation, rest_clearance.
        """
        return {"margin_m": self.margin.translation, "margin_rad": self.margin.angle, "floor": self.floor,
                "derating": self.derating, "rotation": self.rotation, "rest_clearance": list(self.rest_clearance)}


class PlantDomainChecker:
    """The hand-over test for a plant controller: the hybrid controller's domain with the floor's clearance.

    Parameters
    ----------
    pc : PlantCertificate
        The plant certificate of the controller (kept as `plant_certificate`; its controller certificate as
        `certificate`).
    """

    def __init__(self, pc: PlantCertificate) -> None:
        self.plant_certificate = pc
        self.certificate = pc.certificate
        self._hybrid = HybridController(pc.certificate, pc.control_period)
        self._floor = pc.floor
        self._domain = pc.certificate.domain

    def in_domain(self, x, v) -> bool:
        """Whether the plant controller may take over at (x, ẋ): at least the floor inside the certified domain,
        and in the hybrid controller's domain.

        Parameters
        ----------
        x : sequence of 3 float
            The position (x, y, θ).
        v : sequence of 3 float
            The velocity ẋ.

        Returns
        -------
        bool
            Whether min_i β_i(x) ≥ floor and `HybridController.in_domain(x, v)`.
        """
        return self._domain.margin(x) >= self._floor and self._hybrid.in_domain(x, v)


@dataclass(frozen=True)
class PlantLayout:
    """A layout certified for a plant at a control period (see the module docstring).

    Parameters
    ----------
    base : Layout
        The layout as loaded (domains certified for ẍ = u).
    layout : Layout
        `base` with the certified domains and the plant certificates' controller certificates.
    plant : PlantConfig
        The plant.
    control_period : float
        The control period (s).
    areas : Mapping of str to AreaCertification
        Area id → its certification.
    certificates : Mapping of int to PlantCertificate
        id(controller certificate) → its plant certificate.
    """

    base: Layout
    layout: Layout  # `base` with the certified domains and the plant certificates' controller certificates
    plant: PlantConfig
    control_period: float
    areas: Mapping[str, AreaCertification]
    certificates: Mapping[int, PlantCertificate]  # id(controller certificate) → its plant certificate

    def plant_certificate(self, certificate: Certificate) -> PlantCertificate:
        """The plant certificate of one of `layout`'s controller certificates.

        Parameters
        ----------
        certificate : Certificate
            A station's or transition's certificate in `layout` (this very object).

        Returns
        -------
        PlantCertificate
            Its plant certificate.

        Raises
        ------
        KeyError
            If `certificate` is not one of this plant layout's.
        """
        pc = self.certificates.get(id(certificate))
        if pc is None or pc.certificate is not certificate:
            raise KeyError("certificate is not one of this plant layout's")
        return pc

    def controller(self, certificate: Certificate) -> SampledDataGuard:
        """A fresh guarded controller for one leg (`plant_sim.plant_controller`, with the dead-beat period).

        Parameters
        ----------
        certificate : Certificate
            The leg's certificate, one of `layout`'s (`plant_certificate`).

        Returns
        -------
        SampledDataGuard
            The `HybridController` on `certificate` at the control period, guarded with the clamp floor.

        Raises
        ------
        KeyError
            If `certificate` is not one of this plant layout's.
        """
        pc = self.plant_certificate(certificate)
        return SampledDataGuard(HybridController(certificate, pc.control_period), pc.control_period, pc.floor)

    def domain_checkers(self) -> dict[int, PlantDomainChecker]:
        """id(certificate) → hand-over checker, the `controllers` argument of `CourierBrain`.

        Returns
        -------
        dict of int to PlantDomainChecker
            A fresh checker for every plant certificate, keyed as `certificates`.
        """
        return {key: PlantDomainChecker(pc) for key, pc in self.certificates.items()}

    def summary(self) -> dict:
        """The certification's extremes over the areas, as a JSON-ready dict.

        Returns
        -------
        dict
            control_period, the counts of areas and certificates, [min, max] of margin_m, margin_rad and floor,
            the least rest clearance (m, rad) and the least derating.
        """
        translation = [a.margin.translation for a in self.areas.values()]
        angle = [a.margin.angle for a in self.areas.values()]
        floors = [a.floor for a in self.areas.values()]
        rest = [a.rest_clearance for a in self.areas.values()]
        return {"control_period": self.control_period, "areas": len(self.areas),
                "certificates": len(self.certificates),
                "margin_m": [min(translation), max(translation)], "margin_rad": [min(angle), max(angle)],
                "floor": [min(floors), max(floors)],
                "least_rest_clearance": [min(r[0] for r in rest), min(r[1] for r in rest)],
                "derating": min(a.derating for a in self.areas.values())}


def _rest_points(layout: Layout) -> dict[str, list[tuple[str, tuple[float, float, float]]]]:
    """area → [(what, pose)]: where a courier may be at rest in that area."""
    points: dict[str, list] = {a.id: [] for a in layout.areas}
    for s in layout.stations:
        points[s.area].append((f"station {s.id!r}", tuple(s.pose)))
    for t in layout.transitions:
        points[t.source].append((f"the goal of transition {t.source} → {t.target}", tuple(t.goal)))
        points[t.target].append((f"the goal of transition {t.source} → {t.target}", tuple(t.goal)))
    return points


def certify_layout_for_plant(layout: Layout, plant: PlantConfig | None = None,
                             control_period: float = 1e-3) -> PlantLayout:
    """Certify every area and goal of ``layout`` for ``plant`` at ``control_period``; `PlantCertificationError`
    lists every failure (area, goal, condition, numbers).

    Parameters
    ----------
    layout : Layout
        A loaded layout (its domains certified for ẍ = u).
    plant : PlantConfig or None, optional
        The plant; None: the default `PlantConfig()`.
    control_period : float, optional
        The control period (s).

    Returns
    -------
    PlantLayout
        The layout certified for the plant: one certified domain per area, every goal certified on it.

    Raises
    ------
    PlantCertificationError
        Listing every area and goal that fails (module docstring), with the condition and the numbers.
    """
    plant = plant if plant is not None else PlantConfig()
    dt = float(control_period)
    problems: list[str] = []
    where = layout.path

    def problem(place: str, message: str) -> None:
        problems.append(f"{where}: {place}: {message}")

    goals: dict[str, list[tuple[str, tuple[float, float, float]]]] = {a.id: [] for a in layout.areas}
    for s in layout.stations:
        goals[s.area].append((f"station {s.id!r}", tuple(s.pose)))
    for t in layout.transitions:
        goals[t.source].append((f"transition {t.source} → {t.target}", tuple(t.goal)))
    rests = _rest_points(layout)
    areas: dict[str, AreaCertification] = {}
    by_goal: dict[tuple[str, tuple], PlantCertificate] = {}
    for area in layout.areas:
        place = f"area {area.id!r}"
        try:
            envelope, factor, c_rot = derated_envelope(plant, area.theta)
        except ControlError as error:
            problem(place, f"no derated envelope for θ range {list(area.theta)}: {error}")
            continue
        params = dataclasses.replace(layout.params, envelope=envelope)
        margin = robustness_margin(plant, envelope, params.velocity_norm, dt)
        try:
            base = shrink_domain(area.domain, margin.translation, margin.angle)
        except ControlError as error:
            problem(place, f"cannot be shrunk by the plant's margin {margin.translation:.4g} m / "
                    f"{margin.angle:.4g} rad: {error}")
            continue
        floors: dict[tuple, float] = {}
        for what, goal in goals[area.id]:
            try:
                floors[goal] = clamp_floor(plant, certified(base, goal, params), dt)
            except ControlError as error:
                problem(place, f"{what}: goal {[round(g, 6) for g in goal]} cannot be certified on the area's "
                        f"domain shrunk by {margin.translation:.4g} m / {margin.angle:.4g} rad: {error}")
        if not floors:
            continue
        floor = max(floors.values())
        full = with_floor(margin, floor)
        try:
            inner = shrink_domain(area.domain, full.translation, full.angle)
        except ControlError as error:
            problem(place, f"cannot be shrunk by the plant's margin with the clamp floor ({full.translation:.4g} m / "
                    f"{full.angle:.4g} rad): {error}")
            continue
        ok = True
        for what, goal in goals[area.id]:
            if goal not in floors:
                ok = False
                continue
            try:
                cert = certified(inner, goal, params)
            except ControlError as error:
                problem(place, f"{what}: goal {[round(g, 6) for g in goal]} cannot be certified on the certified "
                        f"domain (shrunk by {full.translation:.4g} m / {full.angle:.4g} rad): {error}")
                ok = False
                continue
            by_goal[(area.id, goal)] = PlantCertificate(cert, area.domain, factor, c_rot, full, dt, floors[goal])
        clearance = [math.inf, math.inf]
        faces = len(inner.polygon)  # the translation faces; the last two are the θ faces
        for what, pose in rests[area.id]:
            betas = inner.beta(pose)
            clearance = [min(clearance[0], float(betas[:faces].min())), min(clearance[1], float(betas[faces:].min()))]
            m = float(betas.min())
            if m < floor:
                problem(place, f"{what} at {[round(g, 6) for g in pose]} is not at rest inside the area's certified "
                        f"domain with the clamp floor: its clearance there is {m:.4g} (m or rad) < floor {floor:.4g} "
                        f"(the area's domain shrunk by {full.translation:.4g} m / {full.angle:.4g} rad; clearance in "
                        f"the unshrunk domain {area.domain.margin(pose):.4g})")
                ok = False
        if ok:
            areas[area.id] = AreaCertification(area.id, inner, full, floor, factor, c_rot, tuple(clearance))
    if problems:
        count = len(problems)
        summary = problems[0] if count == 1 else f"{where}: {count} problems for the planar plant, first: " \
            f"{problems[0]}"
        raise PlantCertificationError(summary, problems=problems)
    new_areas = tuple(Area(a.id, a.polygon, a.theta, areas[a.id].domain) for a in layout.areas)
    stations = tuple(Station(s.id, s.pose, s.area, s.dwell, by_goal[(s.area, tuple(s.pose))].certificate)
                     for s in layout.stations)
    transitions = tuple(Transition(t.source, t.target, t.goal, t.clearance, t.overlap,
                                   by_goal[(t.source, tuple(t.goal))].certificate) for t in layout.transitions)
    derived = dataclasses.replace(layout, areas=new_areas, stations=stations, transitions=transitions)
    certificates = {id(pc.certificate): pc for pc in by_goal.values()}
    return PlantLayout(layout, derived, plant, dt, areas, certificates)
