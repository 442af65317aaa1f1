"""Factory layout files (`layouts/*.toml`, docs/layout-format.md): loading, validation, domains and transitions.

`load_layout(path)` parses a layout with `tomllib`, validates everything (collecting *all* problems, each naming
the file, the place and the rule broken) and returns a frozen `Layout`, or raises `LayoutError` listing every
problem: nothing is half-loaded. Each area's controller domain 𝒫 (eqs. 5–7) is the area eroded by the courier's
footprint over the area's θ range (`layouts.geometry`); a transition A → B exists where the two domains overlap with
margin; its goal (`layouts.geometry.transition_goal`: the centroid of the overlap shrunk by 0.9 × its inscribed
radius) is certified for A's controller. Rules and formulas: docs/layout-format.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import networkx as nx
from shapely.geometry import Point, Polygon

from minifab.control.domain import ConvexDomain
from minifab.control.errors import ControlError
from minifab.control.params import DEFAULT_PARAMS, ControllerParams
from minifab.layouts import geometry as geo
from minifab.layouts import tables
from minifab.layouts.conflicts import TOUCH_AREA
from minifab.layouts.errors import LayoutError
from minifab.layouts.model import (
    DEFAULT_FOOTPRINT,
    DEFAULT_THETA,
    DEFAULT_THETA_MARGIN,
    DEFAULT_TRANSITION_MARGIN,
    PLATEN_TOLERANCE,
    Area,
    Courier,
    Layout,
    Station,
    Transition,
    certified,
)
from minifab.layouts.validation import (
    MAX_DWELL,
    MAX_FOOTPRINT,
    PLATEN_EXTENT,
    finite,
    parse_toml_text,
    read_text_file,
    shown,
    theta_problem,
)

__all__ = [
    "AREA_KEYS",
    "COURIER_LAYOUT_KEYS",
    "ONEWAY_KEYS",
    "PLATEN_KEYS",
    "STATION_KEYS",
    "TOP_KEYS",
    "TRANSITIONS_KEYS",
    "bundled_layout",
    "load_layout",
    "parse_layout",
    "resolve_layout",
]

#: The keys each table of a layout file may hold (docs/layout-format.md); any other key is a problem.
TOP_KEYS = {"name", "description", "platen", "courier", "area", "station", "oneway", "controller", "transitions"}
PLATEN_KEYS = {"tiles"}
COURIER_LAYOUT_KEYS = {"footprint", "theta"}
AREA_KEYS = {"id", "polygon", "theta", "description"}
STATION_KEYS = {"id", "pose", "area", "dwell", "description"}
ONEWAY_KEYS = {"from", "to"}
TRANSITIONS_KEYS = {"margin", "theta_margin"}


class _Problems:
    """Collects every problem of one file, each as 'FILE: PLACE: RULE'."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.items: list[str] = []

    def add(self, place: str, message: str) -> None:
        self.items.append(f"{self.path}: {place}: {message}")

    def raise_if_any(self) -> None:
        if self.items:
            count = len(self.items)
            summary = self.items[0] if count == 1 else f"{self.path}: {count} problems, first: {self.items[0]}"
            raise LayoutError(summary, problems=list(self.items))


# --- value readers ------------------------------------------------------------------------------------------------
def _is_number(value: Any) -> bool:
    return finite(value)


def _on_platen(values: list[float]) -> bool:
    """Whether every coordinate lies within the platen extent (±PLATEN_EXTENT m)."""
    return all(abs(v) <= PLATEN_EXTENT for v in values)


def _numbers(value: Any, count: int | None = None) -> list[float] | None:
    if not isinstance(value, list) or not all(_is_number(v) for v in value):
        return None
    if count is not None and len(value) != count:
        return None
    return [float(v) for v in value]


def _unknown_keys(problems: _Problems, place: str, table: Mapping, allowed: set[str]) -> None:
    for key in table:
        if key not in allowed:
            problems.add(place, f"unknown key {shown(key)} (allowed: {', '.join(sorted(allowed))})")


def _read_range(problems: _Problems, place: str, value: Any) -> tuple[float, float] | None:
    pair = _numbers(value, 2)
    if pair is None or not pair[0] < pair[1]:
        problems.add(place, f"must be [min, max] with min < max, two finite numbers, got {shown(value)}")
        return None
    return (pair[0], pair[1])


def _read_polygon(problems: _Problems, place: str, value: Any) -> tuple[tuple[float, float], ...] | None:
    if not isinstance(value, list) or not all(_numbers(p, 2) is not None for p in value):
        problems.add(place, f"must be a list of [x, y] pairs of finite numbers, got {shown(value)}")
        return None
    points = [(float(p[0]), float(p[1])) for p in value]
    if not _on_platen([c for p in points for c in p]):
        problems.add(place, f"vertices must lie within ±{PLATEN_EXTENT:g} m of the origin (the platen extent)")
        return None
    if len(points) >= 2 and points[0] == points[-1]:
        points = points[:-1]
    problem = geo.polygon_problem(points)
    if problem is not None:
        problems.add(place, problem)
        return None
    return geo.ccw_points(points)


def _read_table(problems: _Problems, data: Mapping, key: str, required: bool = False) -> dict:
    value = data.get(key)
    if value is None:
        if required:
            problems.add(f"[{key}]", "missing table")
        return {}
    if not isinstance(value, dict):
        problems.add(f"[{key}]", f"must be a table, got {type(value).__name__}")
        return {}
    return value


def _read_array_of_tables(problems: _Problems, data: Mapping, key: str) -> list[dict]:
    value = data.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        problems.add(f"[[{key}]]", "must be an array of tables")
        return []
    return value


def _read_id(problems: _Problems, place: str, table: Mapping) -> str | None:
    value = table.get("id")
    if not isinstance(value, str) or not value.strip():
        problems.add(place, f"'id' must be a non-empty string, got {shown(value)}")
        return None
    return value


# --- loading ------------------------------------------------------------------------------------------------------
def load_layout(path: str | Path, *, certify_goals: bool = True) -> Layout:
    """Parse and validate a layout file; raise LayoutError listing every problem (nothing is half-loaded).

    Parameters
    ----------
    path : str or Path
        The layout file (TOML, docs/layout-format.md).
    certify_goals : bool, optional
        Whether to certify every station and transition goal for its area's controller (`certified`); without,
        the stations' and transitions' certificates are None.

    Returns
    -------
    Layout
        The validated layout: every area with its domain 𝒫 (eqs. 5–7), every transition with its goal.

    Raises
    ------
    LayoutError
        If the file cannot be read or breaks any rule; its `problems` list every problem found.
    """
    path = Path(path)
    return parse_layout(read_text_file(path, "layout"), str(path), certify_goals=certify_goals)


def parse_layout(text: str, path: str = "<layout>", *, certify_goals: bool = True) -> Layout:
    """Validate the TOML text of a layout (see `load_layout`); `path` names it in errors.

    Parameters
    ----------
    text : str
        The layout's TOML text.
    path : str, optional
        The name errors give the file (and the layout's `path`).
    certify_goals : bool, optional
        Whether to certify every station and transition goal (as in `load_layout`).

    Returns
    -------
    Layout
        The validated layout.

    Raises
    ------
    LayoutError
        If the text is not TOML or breaks any rule; its `problems` list every problem found.
    """
    data = parse_toml_text(text, path, "layout")  # a syntax error names "TOML syntax" and the line and column
    return _Builder(data, _Problems(path), certify_goals).build()


def _parse_courier_and_controller(
    problems: _Problems, courier_table: Mapping, controller_table: Mapping | None
) -> ControllerParams:
    """The envelope/velocity-norm keys of [courier] and the [controller] table, via the scenario-file parsers."""
    _unknown_keys(problems, "[courier]", courier_table, COURIER_LAYOUT_KEYS | tables.COURIER_CONTROL_KEYS)
    envelope_table = {k: v for k, v in courier_table.items() if k in tables.COURIER_CONTROL_KEYS}
    try:
        return tables.parse_params(envelope_table, controller_table or {}, problems.path)
    except LayoutError as error:
        problems.items.extend(error.problems)
    return DEFAULT_PARAMS


class _Builder:
    """One pass over the parsed TOML, collecting problems; builds the Layout only if there are none."""

    def __init__(self, data: dict, problems: _Problems, certify_goals: bool) -> None:
        self.data = data
        self.problems = problems
        self.certify_goals = certify_goals

    def build(self) -> Layout:
        data, problems = self.data, self.problems
        _unknown_keys(problems, "top level", data, TOP_KEYS)
        name = data.get("name")
        if not isinstance(name, str) or not name.strip():
            problems.add("name", f"must be a non-empty string, got {shown(name)}")
            name = ""
        description = data.get("description", "")
        if not isinstance(description, str):
            problems.add("description", "must be a string")
            description = ""

        tiles = self._tiles()
        courier, params = self._courier()
        margin, theta_margin = self._transition_settings()
        areas = self._areas(tiles, courier)
        stations = self._stations(areas)
        oneways = self._oneways(areas)
        transitions = self._transitions(areas, oneways, margin, theta_margin, params)
        self._check_reachability(stations, transitions, areas)
        if self.certify_goals and not problems.items:
            stations = self._certify_stations(stations, areas, params)
            transitions = self._certify_transitions(transitions, areas, params)
        problems.raise_if_any()
        return Layout(
            name=name,
            path=problems.path,
            tiles=tuple(tiles),
            courier=courier,
            params=params,
            areas=tuple(areas.values()),
            stations=tuple(stations),
            oneways=tuple(oneways),
            transitions=tuple(transitions),
            transition_margin=margin,
            theta_margin=theta_margin,
            description=description,
        )

    # --- sections ---------------------------------------------------------------------------------------------
    def _tiles(self) -> list[tuple[float, float, float, float]]:
        platen = _read_table(self.problems, self.data, "platen", required=True)
        _unknown_keys(self.problems, "[platen]", platen, PLATEN_KEYS)
        raw = platen.get("tiles")
        if raw is None:
            if "platen" in self.data:
                self.problems.add("[platen] tiles", "missing: list the platen tiles as [x0, y0, x1, y1]")
            return []
        if not isinstance(raw, list) or not raw:
            self.problems.add("[platen] tiles", "must be a non-empty list of [x0, y0, x1, y1] rectangles")
            return []
        tiles = []
        for index, tile in enumerate(raw):
            values = _numbers(tile, 4)
            if values is None or not (values[0] < values[2] and values[1] < values[3]):
                self.problems.add(
                    f"[platen] tiles[{index}]", f"must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1, got {shown(tile)}"
                )
                continue
            if not _on_platen(values):
                self.problems.add(f"[platen] tiles[{index}]",
                                  f"must lie within ±{PLATEN_EXTENT:g} m of the origin (the platen extent), "
                                  f"got {shown(tile)}")
                continue
            tiles.append((values[0], values[1], values[2], values[3]))
        return tiles

    def _courier(self) -> tuple[Courier, ControllerParams]:
        table = _read_table(self.problems, self.data, "courier")
        footprint = DEFAULT_FOOTPRINT
        if "footprint" in table:
            pair = _numbers(table["footprint"], 2)
            if pair is None or not all(v > 0 for v in pair):
                self.problems.add("[courier] footprint",
                                  f"must be [width, depth], two positive numbers, got {shown(table['footprint'])}")
            elif not all(v <= MAX_FOOTPRINT for v in pair):
                self.problems.add("[courier] footprint", f"sides must be at most {MAX_FOOTPRINT:g} m, got {pair}")
            else:
                footprint = (pair[0], pair[1])
        theta = DEFAULT_THETA
        if "theta" in table:
            theta = _read_range(self.problems, "[courier] theta", table["theta"]) or DEFAULT_THETA
            problem = theta_problem(theta)
            if problem is not None:
                self.problems.add("[courier] theta", problem)
                theta = DEFAULT_THETA
        controller = self.data.get("controller")
        if controller is not None and not isinstance(controller, dict):
            self.problems.add("[controller]", "must be a table")
            controller = None
        params = _parse_courier_and_controller(self.problems, table, controller)
        return Courier(footprint, theta), params

    def _transition_settings(self) -> tuple[float, float]:
        table = _read_table(self.problems, self.data, "transitions")
        _unknown_keys(self.problems, "[transitions]", table, TRANSITIONS_KEYS)
        values = []
        for key, default in (("margin", DEFAULT_TRANSITION_MARGIN), ("theta_margin", DEFAULT_THETA_MARGIN)):
            value = table.get(key, default)
            if not _is_number(value) or value <= 0:
                self.problems.add(f"[transitions] {key}", f"must be a positive number, got {shown(value)}")
                value = default
            values.append(float(value))
        return values[0], values[1]

    def _areas(self, tiles, courier: Courier) -> dict[str, Area]:
        platen = geo.tiles_union(tiles) if tiles else None
        areas: dict[str, Area] = {}
        seen: set[str] = set()
        raw_areas = _read_array_of_tables(self.problems, self.data, "area")
        if not raw_areas and "area" not in self.data:
            self.problems.add("[[area]]", "a layout needs at least one area")
        for index, table in enumerate(raw_areas):
            area_id = _read_id(self.problems, f"area #{index + 1}", table)
            place = f"area {shown(area_id)}" if area_id else f"area #{index + 1}"
            _unknown_keys(self.problems, place, table, AREA_KEYS)
            if area_id is not None:
                if area_id in seen:
                    self.problems.add(place, "duplicate area id")
                    continue
                seen.add(area_id)
            if "polygon" not in table:
                self.problems.add(place, "missing 'polygon'")
                continue
            polygon = _read_polygon(self.problems, f"{place} polygon", table["polygon"])
            theta = courier.theta
            if "theta" in table:
                theta = _read_range(self.problems, f"{place} theta", table["theta"])
                if theta is not None and not (courier.theta[0] <= theta[0] and theta[1] <= courier.theta[1]):
                    self.problems.add(
                        f"{place} theta",
                        f"range {list(theta)} must lie within the courier's θ range {list(courier.theta)}",
                    )
                    theta = None
            if polygon is None or theta is None or area_id is None:
                continue
            shape = Polygon(polygon)
            if platen is not None:
                outside = shape.difference(platen)
                if outside.area > PLATEN_TOLERANCE:
                    x0, y0, x1, y1 = outside.bounds
                    self.problems.add(
                        place,
                        f"off the platen: {outside.area:.4g} m² of it lie outside the tiles "
                        f"(within [{x0:g}, {y0:g}, {x1:g}, {y1:g}])",
                    )
                    continue
            domain = self._domain(place, polygon, theta, courier)
            if domain is not None:
                areas[area_id] = Area(area_id, polygon, theta, domain)
        return areas

    def _domain(self, place: str, polygon, theta, courier: Courier) -> ConvexDomain | None:
        planes = geo.eroded_half_planes(polygon, courier.footprint, theta)
        xs, ys = [p[0] for p in polygon], [p[1] for p in polygon]
        eroded = geo.intersect_half_planes(planes, (min(xs), min(ys), max(xs), max(ys)))
        too_small = f"too small to hold the footprint {list(courier.footprint)} m over its θ range {list(theta)}: "
        if eroded.is_empty or eroded.area <= 1e-12:
            self.problems.add(place, too_small + "the eroded domain is empty")
            return None
        _, radius = geo.inscribed_circle(eroded)
        if radius <= 1e-6:
            self.problems.add(place, too_small + f"the eroded domain is only {2 * radius:.3g} m wide")
            return None
        try:
            return ConvexDomain.from_polygon(list(eroded.exterior.coords)[:-1], theta)
        except ControlError as error:  # pragma: no cover - the erosion yields convex polygons
            self.problems.add(place, f"eroded domain rejected: {error}")
            return None

    def _area_ids(self) -> set[str]:
        """The ids the `[[area]]` tables declare (string ids only: the others are reported by `_areas`)."""
        raw = self.data.get("area", [])
        if not isinstance(raw, list):
            return set()
        return {t["id"] for t in raw if isinstance(t, dict) and isinstance(t.get("id"), str)}

    def _stations(self, areas: dict[str, Area]) -> list[Station]:
        stations: list[Station] = []
        seen: set[str] = set()
        area_ids = self._area_ids()
        for index, table in enumerate(_read_array_of_tables(self.problems, self.data, "station")):
            station_id = _read_id(self.problems, f"station #{index + 1}", table)
            place = f"station {shown(station_id)}" if station_id else f"station #{index + 1}"
            _unknown_keys(self.problems, place, table, STATION_KEYS)
            ok = station_id is not None
            if station_id is not None:
                if station_id in seen:
                    self.problems.add(place, "duplicate station id")
                    continue
                seen.add(station_id)
            pose = _numbers(table.get("pose"), 3)
            if pose is None:
                self.problems.add(
                    f"{place} pose", f"must be [x, y, θ], three finite numbers, got {shown(table.get('pose'))}"
                )
                ok = False
            elif not _on_platen(pose[:2]):
                self.problems.add(f"{place} pose",
                                  f"x, y must lie within ±{PLATEN_EXTENT:g} m of the origin (the platen extent)")
                ok = False
            dwell = table.get("dwell", 0.0)
            if not _is_number(dwell) or not 0 <= dwell <= MAX_DWELL:
                self.problems.add(f"{place} dwell", f"must be a number of seconds ≥ 0 and ≤ {MAX_DWELL:g}, "
                                  f"got {shown(dwell)}")
                ok = False
            area_id = table.get("area")
            if not isinstance(area_id, str):
                self.problems.add(f"{place} area", f"must name an area, got {shown(area_id)}")
                continue
            if area_id not in area_ids:
                self.problems.add(f"{place} area", f"unknown area {shown(area_id)}")
                continue
            if not ok or area_id not in areas:
                continue  # the area itself is broken (reported there)
            area = areas[area_id]
            x = (pose[0], pose[1], pose[2])
            if not area.shape.covers(Point(x[0], x[1])):
                self.problems.add(place, f"pose {list(x)} lies outside its area {shown(area_id)}")
                continue
            if not area.theta[0] < x[2] < area.theta[1]:
                self.problems.add(place, f"pose θ = {x[2]:g} is outside area {shown(area_id)}'s θ range "
                                  f"{list(area.theta)}")
                continue
            if area.domain.margin(x) <= 0.0:
                self.problems.add(
                    place,
                    f"the footprint at pose {list(x)} leaves its area {shown(area_id)}: the reference point must "
                    f"lie inside the eroded domain (margin {area.domain.margin(x):.4g} m)",
                )
                continue
            stations.append(Station(station_id, x, area_id, float(dwell)))
        return stations

    def _oneways(self, areas: dict[str, Area]) -> list[tuple[str, str]]:
        oneways: list[tuple[str, str]] = []
        area_ids = self._area_ids()
        for index, table in enumerate(_read_array_of_tables(self.problems, self.data, "oneway")):
            place = f"oneway #{index + 1}"
            _unknown_keys(self.problems, place, table, ONEWAY_KEYS)
            ends = [table.get("from"), table.get("to")]
            bad = False
            for key, value in zip(("from", "to"), ends, strict=True):
                if not isinstance(value, str):
                    self.problems.add(f"{place} {key}", f"must name an area, got {shown(value)}")
                    bad = True
                elif value not in area_ids:
                    self.problems.add(f"{place} {key}", f"unknown area {shown(value)}")
                    bad = True
            if bad:
                continue
            if ends[0] == ends[1]:
                self.problems.add(place, f"from and to are the same area {shown(ends[0])}")
                continue
            pair = (ends[0], ends[1])
            if pair in oneways:
                self.problems.add(place, f"duplicate oneway {pair[0]} → {pair[1]}")
                continue
            if (pair[1], pair[0]) in oneways:
                self.problems.add(
                    place,
                    f"{pair[0]} → {pair[1]} and {pair[1]} → {pair[0]} are both one-way: that forbids both "
                    "directions (remove both to allow both)",
                )
                continue
            oneways.append(pair)
        return oneways

    def _transitions(self, areas, oneways, margin, theta_margin, params) -> list[Transition]:
        transitions: list[Transition] = []
        ids = list(areas)
        linked: set[frozenset[str]] = set()
        shapes = {area_id: area.shape for area_id, area in areas.items()}
        boxes = {area_id: shape.bounds for area_id, shape in shapes.items()}
        for i, a_id in enumerate(ids):
            ax0, ay0, ax1, ay1 = boxes[a_id]
            for b_id in ids[i + 1 :]:
                bx0, by0, bx1, by1 = boxes[b_id]
                if min(ax1, bx1) <= max(ax0, bx0) or min(ay1, by1) <= max(ay0, by0):
                    continue  # bounding boxes at most touch: so do the polygons (overlap area 0)
                a, b = areas[a_id], areas[b_id]
                if shapes[a_id].intersection(shapes[b_id]).area <= TOUCH_AREA:
                    continue
                place = f"areas {shown(a_id)} and {shown(b_id)}"
                centre, radius, overlap = geo.transition_goal(a.domain.polygon, b.domain.polygon)
                lo, hi = max(a.theta[0], b.theta[0]), min(a.theta[1], b.theta[1])
                if hi - lo < 2 * theta_margin:
                    self.problems.add(
                        place,
                        f"overlap too thin to hold a transition goal with margin: their θ ranges share "
                        f"[{lo:g}, {hi:g}], narrower than 2 × theta_margin = {2 * theta_margin:g} rad",
                    )
                    continue
                if radius <= 0.0:
                    self.problems.add(
                        place,
                        "overlap too thin to hold a transition goal with margin: the areas overlap but "
                        "their domains (eroded by the footprint) do not",
                    )
                    continue
                if radius < margin:
                    self.problems.add(
                        place,
                        f"overlap too thin to hold a transition goal with margin: the goal's clearance to "
                        f"the domains' faces is only {radius:.4g} m < margin {margin:g} m",
                    )
                    continue
                goal = (centre[0], centre[1], 0.5 * (lo + hi))
                ring = tuple(geo.ccw_points(list(overlap.exterior.coords)[:-1]))
                linked.add(frozenset((a_id, b_id)))
                for source, target in ((a_id, b_id), (b_id, a_id)):
                    if (target, source) in oneways:
                        continue
                    transitions.append(Transition(source, target, goal, radius, ring))
        for source, target in oneways:
            if source in areas and target in areas and frozenset((source, target)) not in linked:
                self.problems.add(
                    f"oneway {source} → {target}", "the two areas have no transition between them (they must overlap)"
                )
        return transitions

    def _check_reachability(self, stations: list[Station], transitions: list[Transition], areas) -> None:
        graph = nx.DiGraph()
        graph.add_nodes_from(areas)
        graph.add_edges_from((t.source, t.target) for t in transitions)
        for target in stations:
            for source in stations:
                if source.id == target.id:
                    continue
                if not nx.has_path(graph, source.area, target.area):
                    self.problems.add(
                        f"station {shown(target.id)}",
                        f"not reachable from station {shown(source.id)} (no chain of "
                        f"transitions from area {shown(source.area)} to area {shown(target.area)})",
                    )
                    break

    def _certify_stations(self, stations, areas, params) -> list[Station]:
        done = []
        for station in stations:
            try:
                cert = certified(areas[station.area].domain, station.pose, params)
            except ControlError as error:
                self.problems.add(
                    f"station {shown(station.id)}",
                    f"pose cannot be certified as a goal of area {shown(station.area)}'s controller: {error}",
                )
                continue
            done.append(Station(station.id, station.pose, station.area, station.dwell, cert))
        return done

    def _certify_transitions(self, transitions, areas, params) -> list[Transition]:
        done = []
        for t in transitions:
            try:
                cert = certified(areas[t.source].domain, t.goal, params)
            except ControlError as error:
                self.problems.add(
                    f"transition {t.source} → {t.target}",
                    f"goal {[round(g, 6) for g in t.goal]} cannot be "
                    f"certified for area {shown(t.source)}'s controller: {error}",
                )
                continue
            done.append(Transition(t.source, t.target, t.goal, t.clearance, t.overlap, cert))
        return done


def bundled_layout(name: str) -> Path:
    """Path of a layout shipped in `minifab.layouts` (e.g. 'l-corridor').

    Parameters
    ----------
    name : str
        The bundled layout's name, without ``.toml``.

    Returns
    -------
    Path
        Where that file is (or would be: the path is not checked).
    """
    from importlib import resources

    return Path(str(resources.files("minifab.layouts").joinpath(f"{name}.toml")))


def resolve_layout(name: str) -> Path:
    """A layout file named on the command line: a path if it exists or ends in ``.toml``, else a bundled layout.

    Parameters
    ----------
    name : str
        A path to a layout file, or the name of a bundled layout (`bundled_layout`).

    Returns
    -------
    Path
        The layout file (a path ending in ``.toml`` is returned even if it does not exist).

    Raises
    ------
    LayoutError
        If `name` is neither an existing file nor a ``.toml`` path nor a bundled layout.
    """
    path = Path(name)
    if path.exists() or path.suffix == ".toml":
        return path
    bundled = bundled_layout(name)
    if not bundled.exists():
        known = ", ".join(sorted(p.stem for p in bundled.parent.glob("*.toml")))
        raise LayoutError(f"{name}: no such layout file (and no bundled layout of that name; bundled: {known})")
    return bundled
