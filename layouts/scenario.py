"""Scenario files for `minifab sim`: one courier in one convex region (TOML; see docs/scenario-format.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from minifab.control.domain import ConvexDomain
from minifab.control.errors import DomainError
from minifab.control.motors import SKEW_ZERO
from minifab.control.params import ControllerParams
from minifab.control.plant import PlantConfig
from minifab.layouts.errors import LayoutError
from minifab.layouts.plant_table import parse_plant
from minifab.layouts.tables import COURIER_CONTROL_KEYS, check_keys, number, parse_params, vector
from minifab.layouts.validation import (
    MAX_LONG_RUN_STEPS,
    MAX_RUN_SECONDS,
    MAX_SPEED,
    PLATEN_EXTENT,
    read_toml_file,
    shown,
    theta_problem,
)

__all__ = ["REGION_KEYS", "RUN_KEYS", "START_KEYS", "TOP_KEYS", "Scenario", "bundled_scenarios", "load_scenario",
           "read_toml", "resolve_scenario"]

#: The keys each table of a scenario file may hold (docs/scenario-format.md); any other key is refused.
TOP_KEYS = {"courier", "controller", "region", "start", "run", "plant"}
REGION_KEYS = {"polygon", "theta", "goal"}
START_KEYS = {"x", "v"}
RUN_KEYS = {"duration", "control_period", "allow_long"}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file: one courier in one convex region, its start and the run (docs/scenario-format.md).

    Parameters
    ----------
    path : str
        The file it was loaded from.
    params : ControllerParams
        The controller parameters (`[courier]`, `[controller]`; Table 1 defaults).
    domain : ConvexDomain
        The region: the domain 𝒫 of eqs. (5)–(7) of the courier's reference point (`[region]` polygon and θ).
    goal : tuple of (float, float, float)
        The goal x* = (x, y, θ) (`[region] goal`).
    x0 : tuple of (float, float, float)
        The start position (`[start] x`), inside the region.
    v0 : tuple of (float, float, float)
        The start velocity (`[start] v`).
    duration : float
        The simulated time (s).
    control_period : float
        The control period (s).
    plant : PlantConfig or None, optional
        The `[plant]` table (`minifab.layouts.plant_table.parse_plant`); None: the ideal plant ẍ = u.
    """

    path: str
    params: ControllerParams
    domain: ConvexDomain
    goal: tuple[float, float, float]
    x0: tuple[float, float, float]
    v0: tuple[float, float, float]
    duration: float
    control_period: float
    plant: PlantConfig | None = None  # the `[plant]` table (layouts/plant_table.py), None: the ideal ẍ = u


def read_toml(path: str | Path) -> dict:
    """Read a TOML file (`minifab.layouts.validation.read_toml_file`); syntax errors name the file and the line.

    Parameters
    ----------
    path : str or Path
        The file (UTF-8).

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    LayoutError
        If the file cannot be read (missing, a directory, too large, not UTF-8) or is not valid TOML.
    """
    return read_toml_file(path, "scenario")


def _on_platen(values: tuple[float, ...], where: str) -> tuple[float, ...]:
    """`values` (x, y[, θ]) if x and y lie within the platen extent, else a LayoutError naming `where`."""
    if any(abs(c) > PLATEN_EXTENT for c in values[:2]):
        raise LayoutError(f"{where}: x, y must lie within ±{PLATEN_EXTENT:g} m of the origin (the platen extent), "
                          f"got {list(values)}")
    return values


def _table(doc: dict, key: str, file: str, *, required: bool) -> dict:
    if key not in doc:
        if required:
            raise LayoutError(f"{file}: missing table [{key}]")
        return {}
    if not isinstance(doc[key], dict):
        raise LayoutError(f"{file}: [{key}] must be a table")
    return doc[key]


def bundled_scenarios() -> dict[str, Path]:
    """The scenario files shipped in `minifab.layouts` (package data, ``examples/*.toml``), by name.

    Returns
    -------
    dict of str to Path
        Each bundled scenario's name (its file name without ``.toml``, e.g. ``example``) and its path.
    """
    from importlib import resources

    folder = Path(str(resources.files("minifab.layouts").joinpath("examples")))
    return {path.stem: path for path in sorted(folder.glob("*.toml"))}


def resolve_scenario(name: str | Path) -> Path:
    """A scenario named on the command line: a path if it exists or ends in ``.toml``, else a bundled scenario.

    Parameters
    ----------
    name : str or Path
        A path to a scenario file, or the name of a bundled scenario (`bundled_scenarios`, e.g. ``example``).

    Returns
    -------
    Path
        The scenario file (a path ending in ``.toml`` is returned even if it does not exist).

    Raises
    ------
    LayoutError
        If `name` is neither an existing file nor a ``.toml`` path nor a bundled scenario (the message lists the
        bundled ones).
    """
    path = Path(name)
    if path.exists() or path.suffix == ".toml":
        return path
    bundled = bundled_scenarios()
    if str(name) not in bundled:
        raise LayoutError(f"{name}: no such scenario file (and no bundled scenario of that name; bundled: "
                          f"{', '.join(bundled) or 'none'})")
    return bundled[str(name)]


def load_scenario(path: str | Path) -> Scenario:
    """Parse and validate a scenario file; every error names the file, the key and the rule broken.

    Parameters
    ----------
    path : str or Path
        The scenario file (TOML, docs/scenario-format.md).

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    LayoutError
        At the first problem: unreadable file, TOML syntax, unknown or missing tables and keys, bad values, values
        out of their physical bounds (docs/scenario-format.md "Bounds": coordinates within the platen extent, θ
        inside the motors' ±θ₀, controller parameters in range, a run of at most 3600 s unless `allow_long`), a
        region that is not a convex domain, a start outside the region, a run of more than 5e7 steps.
    """
    file = str(path)
    doc = read_toml(path)
    check_keys(doc, TOP_KEYS, f"{file} (top level)")
    courier = _table(doc, "courier", file, required=False)
    check_keys(courier, COURIER_CONTROL_KEYS, f"{file} [courier]")
    params = parse_params(courier, _table(doc, "controller", file, required=False), file)

    region = _table(doc, "region", file, required=True)
    check_keys(region, REGION_KEYS, f"{file} [region]")
    for key in ("polygon", "theta", "goal"):
        if key not in region:
            raise LayoutError(f"{file} [region]: missing key {shown(key)}")
    polygon = region["polygon"]
    if not isinstance(polygon, list):
        raise LayoutError(f"{file} [region].polygon: must be a list of [x, y] vertices")
    points = [_on_platen(vector(p, f"{file} [region].polygon[{i}]", 2), f"{file} [region].polygon[{i}]")
              for i, p in enumerate(polygon)]
    theta = vector(region["theta"], f"{file} [region].theta", 2)
    try:
        domain = ConvexDomain.from_polygon(points, theta)
    except DomainError as error:
        raise LayoutError(f"{file} [region]: {error}") from None
    plant = parse_plant(_table(doc, "plant", file, required=False), f"{file} [plant]") if "plant" in doc else None
    problem = theta_problem(domain.theta, plant.derating.zero_angle if plant is not None else SKEW_ZERO)
    if problem is not None:
        raise LayoutError(f"{file} [region].theta: {problem}")
    goal = _on_platen(vector(region["goal"], f"{file} [region].goal", 3), f"{file} [region].goal")

    start = _table(doc, "start", file, required=True)
    check_keys(start, START_KEYS, f"{file} [start]")
    if "x" not in start:
        raise LayoutError(f"{file} [start]: missing key 'x'")
    x0 = vector(start["x"], f"{file} [start].x", 3)
    v0 = vector(start.get("v", [0.0, 0.0, 0.0]), f"{file} [start].v", 3)
    if any(abs(c) > MAX_SPEED for c in v0):
        raise LayoutError(f"{file} [start].v: each component must be at most {MAX_SPEED:g} (m/s, m/s, rad/s) in "
                          f"magnitude, got {list(v0)}")
    if not domain.contains(x0):
        raise LayoutError(f"{file} [start].x: {x0} lies outside the region (min β = {domain.margin(x0):.3g})")

    run = _table(doc, "run", file, required=False)
    check_keys(run, RUN_KEYS, f"{file} [run]")
    duration = number(run.get("duration", 1.5), f"{file} [run].duration", positive=True)
    dt = number(run.get("control_period", 1e-4), f"{file} [run].control_period", positive=True)
    allow_long = run.get("allow_long", False)
    if not isinstance(allow_long, bool):
        raise LayoutError(f"{file} [run].allow_long: must be true or false, got {shown(allow_long)}")
    if duration > MAX_RUN_SECONDS and not allow_long:
        raise LayoutError(f"{file} [run].duration: {duration:g} s exceeds {MAX_RUN_SECONDS:g} s (set "
                          "[run] allow_long = true for a longer run)")
    if dt > duration:
        raise LayoutError(f"{file} [run].control_period: {dt} exceeds the duration {duration}")
    if duration / dt > MAX_LONG_RUN_STEPS:
        raise LayoutError(f"{file} [run]: duration/control_period = {duration / dt:.3g} steps exceeds "
                          f"{MAX_LONG_RUN_STEPS:.3g}")
    return Scenario(file, params, domain, goal, x0, v0, duration, dt, plant)
