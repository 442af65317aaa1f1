"""Layout generators (docs/layout-format.md, "Capacity"): checkerboard grids of any size and the minifactory line.

Conflicts are geometric (two areas conflict when their interiors intersect) and consecutive areas of a route must
overlap (a transition goal lies in both domains), so a held area blocks every area overlapping it. The generators
therefore build layouts in which each area overlaps as few others as possible:

* **Checkerboard grid** (`grid_toml`): cell (i, j) of size ``cell`` is extended by ``overlap`` (e) into its
  horizontal neighbours when i + j is even and into its vertical neighbours when i + j is odd (clipped to the
  platen). Two orthogonal neighbours then overlap by e × cell, diagonal cells and cells two apart only touch
  (needs e < cell / 2), so each area conflicts with its ≤ 4 orthogonal neighbours. A transition needs
  e > footprint + 2 · margin (the domains are the areas eroded by half the footprint on each side).
* **Minifactory line** (`minifactory_toml`): two one-way lanes of short overlapping areas (length ``2 · stride``,
  so areas two apart only touch) joined at both ends into a loop, stations in one-way sidings south of the work
  lane (a dwelling courier blocks no lane area) and parking sidings north of the bypass lane.

Both return TOML text in the format `minifab.layouts.loader.load_layout` loads (nothing new in the format).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Rect", "default_grid_stations", "grid_cell", "grid_cell_id", "grid_toml", "minifactory_toml"]

#: An axis-aligned rectangle (x0, y0, x1, y1) in metres.
Rect = tuple[float, float, float, float]


def _r(value: float) -> float:
    return round(value, 9)


def _polygon(rect: Rect) -> str:
    x0, y0, x1, y1 = (_r(v) for v in rect)
    return f"[[{x0}, {y0}], [{x1}, {y0}], [{x1}, {y1}], [{x0}, {y1}]]"


@dataclass(frozen=True)
class _Station:
    id: str
    pose: tuple[float, float, float]
    area: str
    dwell: float = 0.0
    description: str = ""


def _emit(name: str, description: str, header: str, tiles: list[Rect], areas: list[tuple[str, Rect, str]],
          stations: list[_Station], oneways: list[tuple[str, str]]) -> str:
    lines = [f"# {line}" if line else "#" for line in header.strip().splitlines()]
    lines += [f'name = "{name}"', f'description = "{description}"', "", "[platen]", "tiles = ["]
    lines += [f"    [{_r(a)}, {_r(b)}, {_r(c)}, {_r(d)}]," for a, b, c, d in tiles]
    lines += ["]", "", "[courier]", "footprint = [0.12, 0.12]", "theta = [-0.01, 0.01]"]
    for area_id, rect, text in areas:
        lines += ["", "[[area]]", f'id = "{area_id}"', f"polygon = {_polygon(rect)}"]
        if text:
            lines.append(f'description = "{text}"')
    for s in stations:
        x, y, th = (_r(v) for v in s.pose)
        lines += ["", "[[station]]", f'id = "{s.id}"', f"pose = [{x}, {y}, {th}]", f'area = "{s.area}"']
        if s.dwell:
            lines.append(f"dwell = {s.dwell:g}")
        if s.description:
            lines.append(f'description = "{s.description}"')
    for a, b in oneways:
        lines += ["", "[[oneway]]", f'from = "{a}"', f'to = "{b}"']
    return "\n".join(lines) + "\n"


# --- checkerboard grid --------------------------------------------------------------------------------------------
def grid_cell_id(i: int, j: int, cols: int, rows: int) -> str:
    """"Cij" (column i, row j) with each index zero-padded to the width of the largest one.

    Parameters
    ----------
    i : int
        The cell's column, from 0 (west).
    j : int
        The cell's row, from 0 (south).
    cols : int
        The grid's number of columns.
    rows : int
        The grid's number of rows.

    Returns
    -------
    str
        The area id, e.g. ``"C0312"`` for (3, 12) in a grid with more than 10 columns or rows.
    """
    width = len(str(max(cols, rows) - 1))
    return f"C{i:0{width}d}{j:0{width}d}"


def grid_cell(i: int, j: int, cols: int, rows: int, cell: float, overlap: float) -> Rect:
    """Cell (i, j) extended by ``overlap`` along x (i + j even) or y (odd), clipped to the platen.

    Parameters
    ----------
    i : int
        The cell's column, from 0.
    j : int
        The cell's row, from 0.
    cols : int
        The grid's number of columns (the platen is ``cell · cols`` wide).
    rows : int
        The grid's number of rows (the platen is ``cell · rows`` deep).
    cell : float
        The cell size (m).
    overlap : float
        How far (m) the cell extends into its horizontal (i + j even) or vertical (odd) neighbours.

    Returns
    -------
    Rect
        The area's rectangle (x0, y0, x1, y1) (m).
    """
    x0, y0, x1, y1 = cell * i, cell * j, cell * (i + 1), cell * (j + 1)
    if (i + j) % 2 == 0:
        x0, x1 = max(0.0, x0 - overlap), min(cell * cols, x1 + overlap)
    else:
        y0, y1 = max(0.0, y0 - overlap), min(cell * rows, y1 + overlap)
    return x0, y0, x1, y1


def default_grid_stations(cols: int, rows: int, step: tuple[int, int] = (4, 2)) -> list[tuple[str, int, int]]:
    """Stations of a generated grid: cells (i, j) with i ≡ 1 (mod step[0]) and j ≡ 1 (mod step[1]) — columns of
    stations two cells apart (pairwise non-conflicting) with free transit columns between them — named
    "S<i>-<j>"; grids thinner than 2 cells get their corner cells.

    Parameters
    ----------
    cols : int
        The grid's number of columns.
    rows : int
        The grid's number of rows.
    step : tuple of (int, int), optional
        The spacing of the stations along columns and rows (cells).

    Returns
    -------
    list of (str, int, int)
        (station id, i, j) for each station, row by row; ``S0-0`` and the opposite corner if no cell qualifies.
    """
    found = [(f"S{i}-{j}", i, j) for j in range(1, rows, step[1]) for i in range(1, cols, step[0])]
    return found or [("S0-0", 0, 0), (f"S{cols - 1}-{rows - 1}", cols - 1, rows - 1)]


def grid_toml(rows: int, cols: int, *, cell: float = 0.4, overlap: float = 0.16, tile: float = 0.8,
              stations: list[tuple[str, int, int]] | None = None, dwell: float = 2.0, name: str | None = None,
              header: str | None = None) -> str:
    """A ``cols`` × ``rows`` checkerboard grid (module docstring) on tiles of ``tile`` metres; ``stations``:
    (id, i, j) at cell centres (default `default_grid_stations`), each with ``dwell`` seconds.

    Parameters
    ----------
    rows : int
        The number of rows (along y).
    cols : int
        The number of columns (along x); the grid needs at least two cells.
    cell : float, optional
        The cell size (m).
    overlap : float, optional
        How far (m) each area extends into its neighbours (`grid_cell`), in (0, cell / 2).
    tile : float, optional
        The platen tile size (m); the last tiles of a row or column are cut to the grid.
    stations : list of (str, int, int) or None, optional
        (id, i, j) of each station, placed at the centre of cell (i, j) with θ = 0; None: `default_grid_stations`.
    dwell : float, optional
        Every station's dwell time (s).
    name : str or None, optional
        The layout's name; None: ``"grid-<cols>x<rows>"``.
    header : str or None, optional
        The comment at the top of the file; None: a description of the grid.

    Returns
    -------
    str
        The layout's TOML text.

    Raises
    ------
    ValueError
        If the grid has fewer than two cells, or ``overlap`` is not in (0, cell / 2).
    """
    if rows < 1 or cols < 1 or rows * cols < 2:
        raise ValueError("a grid needs at least two cells")
    if not 0.0 < overlap < cell / 2:
        raise ValueError(f"overlap {overlap} must lie in (0, cell / 2 = {cell / 2})")
    width, height = cell * cols, cell * rows
    tiles = []
    y = 0.0
    while y < height - 1e-9:
        x = 0.0
        while x < width - 1e-9:
            tiles.append((x, y, min(x + tile, width), min(y + tile, height)))
            x += tile
        y += tile
    areas = [(grid_cell_id(i, j, cols, rows), grid_cell(i, j, cols, rows, cell, overlap), "")
             for j in range(rows) for i in range(cols)]
    station_list = [_Station(sid, (cell * (i + 0.5), cell * (j + 0.5), 0.0), grid_cell_id(i, j, cols, rows), dwell)
                    for sid, i, j in (stations if stations is not None else default_grid_stations(cols, rows))]
    name = name or f"grid-{cols}x{rows}"
    header = header or (
        f"A {cols} × {rows} checkerboard grid of overlapping areas (generated: minifab layout grid).\n"
        f"Cell (i, j) is [{cell:g} i, {cell:g} (i + 1)] × [{cell:g} j, {cell:g} (j + 1)] extended by {overlap:g} m "
        "into its horizontal\nneighbours when i + j is even, into its vertical ones when odd (clipped to the "
        "platen): each area\nconflicts only with its ≤ 4 orthogonal neighbours. Areas are named \"Cij\" "
        "(column i, row j).")
    return _emit(name, f"{cols} × {rows} checkerboard grid of overlapping areas", header, tiles, areas,
                 station_list, [])


# --- the minifactory line -----------------------------------------------------------------------------------------
def minifactory_toml(*, tiles_long: int = 6, stride: float = 0.15, lane: float = 0.3,
                     work: tuple[tuple[str, float, str], ...] = (
                         ("load", 1.0, "loading dock"), ("screw", 2.0, "screwing manipulator overhead"),
                         ("glue", 2.0, "gluing manipulator overhead"), ("inspect", 1.0, "inspection camera overhead"),
                         ("unload", 1.0, "unloading dock")),
                     parks: tuple[str, ...] = ("park1", "park2")) -> str:
    """The minifactory line (module docstring): ``tiles_long`` × 2 platen tiles of 0.6 m; from south to north:
    station sidings (y 0–0.3), the work lane (0.3–0.6, eastbound), the bypass lane (0.6–0.9, westbound), parking
    sidings (0.9–1.2). Lane areas are ``2 · stride`` long, one every ``stride``; the end areas span both lanes.

    Parameters
    ----------
    tiles_long : int, optional
        The line's length in platen tiles of 0.6 m.
    stride : float, optional
        The spacing (m) of the lane areas, each ``2 · stride`` long.
    lane : float, optional
        The width (m) of a lane and of a siding's areas.
    work : tuple of (str, float, str), optional
        The work stations, west to east, each (id, dwell in s, description), each in a siding south of the work
        lane.
    parks : tuple of str, optional
        The ids of the parking stations (dwell 0), spread along the bypass in sidings north of it.

    Returns
    -------
    str
        The layout's TOML text.
    """
    length = 0.6 * tiles_long
    tiles = [(0.6 * i, 0.6 * r, 0.6 * (i + 1), 0.6 * (r + 1)) for r in (0, 1) for i in range(tiles_long)]
    y_work, y_bypass = (lane, 2 * lane), (2 * lane, 3 * lane)
    count = round((length - lane) / stride) - 1  # lane areas, the first and last overlapping the end areas
    areas: list[tuple[str, Rect, str]] = [
        ("west", (0.0, lane, lane, 3 * lane), "west end: bypass → work lane"),
        ("east", (length - lane, lane, length, 3 * lane), "east end: work lane → bypass"),
    ]
    oneways: list[tuple[str, str]] = []
    for k in range(1, count + 1):
        x0 = stride * k
        areas.append((f"w{k:02d}", (x0, y_work[0], x0 + 2 * stride, y_work[1]), ""))
        areas.append((f"b{k:02d}", (x0, y_bypass[0], x0 + 2 * stride, y_bypass[1]), ""))
        if k < count:
            oneways += [(f"w{k:02d}", f"w{k + 1:02d}"), (f"b{k + 1:02d}", f"b{k:02d}")]
    oneways += [("west", "w01"), (f"w{count:02d}", "east"), ("east", f"b{count:02d}"), ("b01", "west")]

    def lane_areas_over(prefix: str, x0: float, x1: float) -> list[str]:
        return [f"{prefix}{k:02d}" for k in range(1, count + 1)
                if stride * k < x1 - 1e-9 and stride * k + 2 * stride > x0 + 1e-9]

    stations: list[_Station] = []

    def siding(sid: str, a: float, dwell: float, text: str, north: bool) -> None:
        """Entry connector, dock, exit connector; one-way lane → entry → dock → exit → lane."""
        if north:  # beside the westbound bypass: enter from the east
            y_conn, y_dock, prefix = (2.5 * lane, 3.5 * lane), (3 * lane, 4 * lane), "b"
            entry, exit_ = (a + lane, a + 2 * lane), (a, a + lane)
        else:
            y_conn, y_dock, prefix = (0.5 * lane, 1.5 * lane), (0.0, lane), "w"
            entry, exit_ = (a, a + lane), (a + lane, a + 2 * lane)
        dock = (a + 0.5 * lane, a + 1.5 * lane)
        ids = (f"{sid}-in", f"{sid}-dock", f"{sid}-out")
        areas.append((ids[0], (entry[0], y_conn[0], entry[1], y_conn[1]), f"siding entry of {sid}"))
        areas.append((ids[1], (dock[0], y_dock[0], dock[1], y_dock[1]), f"dock of {sid}"))
        areas.append((ids[2], (exit_[0], y_conn[0], exit_[1], y_conn[1]), f"siding exit of {sid}"))
        oneways.extend((lane_id, ids[0]) for lane_id in lane_areas_over(prefix, *entry))
        oneways.extend([(ids[0], ids[1]), (ids[1], ids[2])])
        oneways.extend((ids[2], lane_id) for lane_id in lane_areas_over(prefix, *exit_))
        stations.append(_Station(sid, (0.5 * (dock[0] + dock[1]), 0.5 * (y_dock[0] + y_dock[1]), 0.0), ids[1],
                                 dwell, text))

    # south sidings one every 2 · lane from x = lane; north (parking) sidings spread along the bypass
    for index, (sid, dwell, text) in enumerate(work):
        siding(sid, lane + 2 * lane * index, dwell, text, north=False)
    spacing = (length - 2 * lane) / max(1, len(parks))
    for index, sid in enumerate(parks):
        a = lane + spacing * index + 0.5 * (spacing - 2 * lane)
        a = round(a / stride) * stride
        siding(sid, a, 0.0, "parking siding", north=True)
    header = (
        f"The minifactory line (generated by minifab.layouts.generators.minifactory_toml): {tiles_long} × 2 platen "
        "tiles of 0.6 m.\nSouth to north: station sidings, the work lane (eastbound), the bypass lane (westbound), "
        "parking sidings.\nThe end areas `west` and `east` join the lanes into a one-way loop (no head-on meetings). "
        f"Lane areas are\n{2 * stride:g} m long, one every {stride:g} m: consecutive ones overlap by {stride:g} m, "
        "areas two apart only touch, so a\nheld lane area blocks just its two lane neighbours. Each station is a "
        "dock in a one-way siding\n(lane → entry → dock → exit → lane): a courier dwelling or parked there blocks no "
        "lane area.")
    return _emit("minifactory", "line of platen tiles: one-way loop of two lanes, station and parking sidings",
                 header, tiles, areas, stations, oneways)
