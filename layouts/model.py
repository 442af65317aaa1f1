"""The factory layout model (docs/layout-format.md): frozen values for the courier, areas, stations, transitions.

A `Layout` is what `minifab.layouts.loader.load_layout` returns once a file is fully validated: every area carries
its controller domain 𝒫 (eqs. 5–7: the area eroded by the footprint over its θ range), every station and transition
goal its certificate (`certified`, memoised `minifab.control.certify.certify`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

from shapely.geometry import Polygon

from minifab.control.certify import Certificate, certify
from minifab.control.domain import ConvexDomain
from minifab.control.params import ControllerParams
from minifab.layouts import geometry as geo
from minifab.layouts.errors import LayoutError

__all__ = [
    "DEFAULT_FOOTPRINT",
    "DEFAULT_THETA",
    "DEFAULT_THETA_MARGIN",
    "DEFAULT_TRANSITION_MARGIN",
    "PLATEN_TOLERANCE",
    "Area",
    "Courier",
    "Layout",
    "Station",
    "Transition",
    "certified",
]

#: Default clearance (m) a transition goal keeps from every translation face of both domains.
DEFAULT_TRANSITION_MARGIN = 0.01
#: Default clearance (rad) a transition goal's θ keeps from the θ bounds of both domains.
DEFAULT_THETA_MARGIN = 0.002
#: Default courier footprint (m) and θ range (rad).
DEFAULT_FOOTPRINT = (0.12, 0.12)
DEFAULT_THETA = (-0.01, 0.01)
#: Area (m²) of an area's polygon allowed outside the platen (rounding).
PLATEN_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Courier:
    """The courier's footprint (width along x, depth along y, centred on the reference point) and θ range.

    Parameters
    ----------
    footprint : tuple of (float, float)
        The footprint rectangle's width along x and depth along y (m), centred on the reference point.
    theta : tuple of (float, float)
        The courier's θ range [θ_min, θ_max] (rad); every area's θ range lies within it.
    """

    footprint: tuple[float, float]
    theta: tuple[float, float]


@dataclass(frozen=True)
class Area:
    """A convex reservation area and its controller domain 𝒫 (the area eroded by the footprint over `theta`).

    Parameters
    ----------
    id : str
        The area's id, unique in its layout.
    polygon : tuple of (float, float)
        The vertices (m) of the area's convex polygon, counter-clockwise, not closed.
    theta : tuple of (float, float)
        The area's θ range [θ_min, θ_max] (rad), within the courier's.
    domain : ConvexDomain
        The controller domain 𝒫 of eqs. (5)–(7): the polygon eroded by the courier's footprint over `theta`
        (`minifab.layouts.geometry.eroded_half_planes`), with the θ faces; not compared.
    """

    id: str
    polygon: tuple[tuple[float, float], ...]  # counter-clockwise
    theta: tuple[float, float]
    domain: ConvexDomain = field(compare=False)

    @property
    def shape(self) -> Polygon:
        """The area's polygon as a shapely `Polygon` (a new one on every access)."""
        return Polygon(self.polygon)


@dataclass(frozen=True)
class Station:
    """A named pose in an area, with an optional dwell time (e.g. under an overhead manipulator).

    Parameters
    ----------
    id : str
        The station's id, unique in its layout.
    pose : tuple of (float, float, float)
        The pose (x, y, θ) (m, m, rad), strictly inside its area's domain.
    area : str
        The id of the area the station lies in.
    dwell : float
        How long (s) a courier stays at the station, ≥ 0.
    certificate : Certificate or None, optional
        The certificate of `pose` as a goal of the area's controller (`certified`); None if not certified
        (``load_layout(..., certify_goals=False)``). Neither compared nor shown in the repr.
    """

    id: str
    pose: tuple[float, float, float]
    area: str
    dwell: float
    certificate: Certificate | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Transition:
    """A → B: `goal` lies in both domains with `clearance` (m) to their faces; `certificate` is A's controller's.

    Parameters
    ----------
    source : str
        The id of the area A the courier leaves.
    target : str
        The id of the area B it enters.
    goal : tuple of (float, float, float)
        The goal (x, y, θ) (m, m, rad) in both domains (`minifab.layouts.geometry.transition_goal`; θ the middle
        of the shared θ range).
    clearance : float
        The goal's clearance (m) to every translation face of both domains.
    overlap : tuple of (float, float)
        The overlap of the two domains (translation part), counter-clockwise, not closed.
    certificate : Certificate or None, optional
        The certificate of `goal` as a goal of A's controller (`certified`); None if not certified. Neither
        compared nor shown in the repr.
    """

    source: str
    target: str
    goal: tuple[float, float, float]
    clearance: float
    overlap: tuple[tuple[float, float], ...]  # the overlap of the two domains (translation part), ccw
    certificate: Certificate | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Layout:
    """A validated factory layout (docs/layout-format.md), as `minifab.layouts.loader.load_layout` returns it.

    Parameters
    ----------
    name : str
        The layout's name (top-level ``name``).
    path : str
        The file it was loaded from (``"<layout>"`` for text); errors name it.
    tiles : tuple of (float, float, float, float)
        The platen tiles, each [x0, y0, x1, y1] (m).
    courier : Courier
        The courier's footprint and θ range.
    params : ControllerParams
        The controller parameters (`[courier]` envelope and velocity norm, `[controller]`; Table 1 defaults).
    areas : tuple of Area
        The areas, in file order, each with its domain 𝒫 (eqs. 5–7).
    stations : tuple of Station
        The stations, in file order.
    oneways : tuple of (str, str)
        The one-way pairs (from, to): the transition to → from does not exist.
    transitions : tuple of Transition
        Every transition between overlapping areas (both directions unless one-way).
    transition_margin : float
        The clearance (m) a transition goal must keep from the translation faces of both domains.
    theta_margin : float
        The clearance (rad) a transition goal's θ must keep from the θ bounds of both domains.
    description : str, optional
        The layout's description (top-level ``description``).
    """

    name: str
    path: str
    tiles: tuple[tuple[float, float, float, float], ...]
    courier: Courier
    params: ControllerParams
    areas: tuple[Area, ...]
    stations: tuple[Station, ...]
    oneways: tuple[tuple[str, str], ...]
    transitions: tuple[Transition, ...]
    transition_margin: float
    theta_margin: float
    description: str = ""

    def area(self, area_id: str) -> Area:
        """The area of that id.

        Parameters
        ----------
        area_id : str
            The area's id.

        Returns
        -------
        Area
            The area.

        Raises
        ------
        KeyError
            If the layout has no area of that id.
        """
        for area in self.areas:
            if area.id == area_id:
                return area
        raise KeyError(area_id)

    def station(self, station_id: str) -> Station:
        """The station of that id.

        Parameters
        ----------
        station_id : str
            The station's id.

        Returns
        -------
        Station
            The station.

        Raises
        ------
        LayoutError
            If the layout has no station of that id (the message lists the stations).
        """
        for station in self.stations:
            if station.id == station_id:
                return station
        raise LayoutError(
            f"{self.path}: unknown station {station_id!r} (stations: {', '.join(s.id for s in self.stations)})"
        )

    def transition(self, source: str, target: str) -> Transition:
        """The transition from one area to another.

        Parameters
        ----------
        source : str
            The id of the area left.
        target : str
            The id of the area entered.

        Returns
        -------
        Transition
            The transition source → target.

        Raises
        ------
        KeyError
            If there is no such transition (the areas do not overlap, or the direction is one-way the other way).
        """
        for transition in self.transitions:
            if transition.source == source and transition.target == target:
                return transition
        raise KeyError((source, target))

    def transitions_from(self, source: str) -> tuple[Transition, ...]:
        """The transitions out of an area.

        Parameters
        ----------
        source : str
            The id of the area left.

        Returns
        -------
        tuple of Transition
            Every transition source → B, in the layout's order (empty for an unknown id).
        """
        return tuple(t for t in self.transitions if t.source == source)

    @property
    def platen(self):
        """The platen: the union of the tiles (a shapely geometry, `minifab.layouts.geometry.tiles_union`)."""
        return geo.tiles_union(self.tiles)


@functools.lru_cache(maxsize=4096)
def certified(domain: ConvexDomain, goal: tuple[float, float, float], params: ControllerParams) -> Certificate:
    """`certify`, memoised: domains, goals, parameters and certificates are immutable values, so a layout loaded
    again (or another layout sharing areas and goals) reuses its certificates.

    Parameters
    ----------
    domain : ConvexDomain
        The domain 𝒫 (eqs. 5–7) of the controller.
    goal : tuple of (float, float, float)
        The goal x* = (x, y, θ), strictly inside `domain` (a tuple: it is a cache key).
    params : ControllerParams
        The controller parameters.

    Returns
    -------
    Certificate
        The certificate of `minifab.control.certify.certify` (the same object for equal arguments).

    Raises
    ------
    CertificationError
        If the domain and goal cannot be certified (a `ControlError`).
    """
    return certify(domain, goal, params)
