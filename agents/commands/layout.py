"""`minifab layout check FILE`, `minifab layout show FILE --out FILE.png` and `minifab layout grid --rows R --cols C
--out FILE.toml` (a checkerboard grid of any size, `agents/layout_gen.py`; docs/layout-format.md)."""

from __future__ import annotations

import argparse

from minifab.agents.options import add_cache_options, cache_settings
from minifab.layouts.cache import load_layout_cached
from minifab.layouts.loader import load_layout, resolve_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("layout", help="validate or draw a factory layout file")
    inner = parser.add_subparsers(dest="layout_command", metavar="ACTION", required=True)
    check = inner.add_parser("check", help="validate a layout; exit 2 listing every problem")
    check.add_argument("file", help="layout TOML file")
    add_cache_options(check)
    check.add_argument("--json", metavar="OUT.json", help="write the liveness analysis (layouts/analysis.py) as JSON")
    check.set_defaults(func=run_check)
    show = inner.add_parser("show", help="draw platen, areas, overlaps, stations and transitions")
    show.add_argument("file", help="layout TOML file")
    show.add_argument("--out", required=True, metavar="FILE.png", help="where to write the drawing")
    show.set_defaults(func=run_show)
    grid = inner.add_parser("grid", help="generate a checkerboard grid layout (each area conflicts with ≤ 4 others)")
    grid.add_argument("--rows", type=int, required=True, metavar="R")
    grid.add_argument("--cols", type=int, required=True, metavar="C")
    grid.add_argument("--out", required=True, metavar="FILE.toml", help="where to write the layout")
    grid.add_argument("--cell", type=float, default=0.4, metavar="M", help="cell size (m), default 0.4")
    grid.add_argument("--overlap", type=float, default=0.16, metavar="M",
                      help="overlap depth e (m), footprint + 2 · margin < e < cell / 2; default 0.16")
    grid.add_argument("--dwell", type=float, default=2.0, metavar="S", help="dwell at each station (s), default 2")
    grid.add_argument("--no-check", action="store_true", help="do not load (validate and certify) the result")
    grid.set_defaults(func=run_grid)


def run_check(args: argparse.Namespace) -> int:
    """Validate (every goal certified for ẍ = u), then certify for the agents' default plant; both go into the
    certification cache, so agents started afterwards load them (`minifab.layouts.cache`)."""
    from minifab.layouts.cache import plant_layout_cached
    from minifab.layouts.plant import PlantCertificationError

    path = resolve_layout(args.file)
    cache = cache_settings(args).open()
    loaded = load_layout_cached(path, cache=cache)
    layout = loaded.value
    oneway = f", {len(layout.oneways)} one-way" if layout.oneways else ""
    print(
        f"{args.file}: layout {layout.name!r} is valid: {len(layout.tiles)} tiles, {len(layout.areas)} areas, "
        f"{len(layout.stations)} stations, {len(layout.transitions)} transitions{oneway}"
    )
    try:
        plant = plant_layout_cached(path, cache=cache)
        print(f"certified for the planar plant at 1 ms: {plant.value.summary()['certificates']} certificates "
              f"(certification cache: {loaded.state} / {plant.state}"
              f"{f', {cache.directory}' if cache is not None else ''})")
    except PlantCertificationError as error:  # valid for ẍ = u; agents need --plant ideal
        print(f"not certifiable for the planar plant (agents need --plant ideal): {error}")
    _print_analysis(args, layout)
    return 0


def _print_analysis(args: argparse.Namespace, layout) -> None:
    """The liveness analysis (`minifab.layouts.analysis`, docs/fleet-sim.md "Layout analysis"), and ``--json``."""
    import json
    from pathlib import Path

    from minifab.layouts.analysis import analyse

    found = analyse(layout)
    bound = "" if found.seats_exact else " (at least; search budget reached)"
    print(f"seats {found.seats} couriers{bound}; waiting places ({len(found.waiting_places)}, "
          f"{found.waiting_seats} at once): {', '.join(found.waiting_places) or 'none'}")
    for corridor in found.corridors:
        way = "two-way" if corridor.two_way else "one-way"
        print(f"corridor without passing ({corridor.kind}, {way}): {'-'.join(corridor.areas)}")
    for warning in found.warnings:
        print(f"warning: {args.file}: {warning}")
    if getattr(args, "json", None):
        Path(args.json).write_text(json.dumps(found.as_dict(), indent=2) + "\n", encoding="utf-8")


def run_show(args: argparse.Namespace) -> int:
    from minifab.agents.viz.layouts import plot_layout

    layout = load_layout(resolve_layout(args.file))
    path = plot_layout(layout, args.out)
    print(f"wrote {path}")
    return 0


def run_grid(args: argparse.Namespace) -> int:
    from pathlib import Path

    from minifab.agents.errors import InputError
    from minifab.layouts.generators import grid_toml

    try:
        text = grid_toml(args.rows, args.cols, cell=args.cell, overlap=args.overlap, dwell=args.dwell)
    except ValueError as error:
        raise InputError(f"layout grid: {error}") from None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    if not args.no_check:
        layout = load_layout(out)
        print(f"wrote {out}: {len(layout.areas)} areas, {len(layout.stations)} stations, "
              f"{len(layout.transitions)} transitions (valid)")
    else:
        print(f"wrote {out}")
    return 0
