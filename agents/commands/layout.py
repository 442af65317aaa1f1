"""`minifab layout check FILE`, `minifab layout show FILE --out FILE.png` and `minifab layout grid --rows R --cols C
--out FILE.toml` (a checkerboard grid of any size, `agents/layout_gen.py`; docs/layout-format.md)."""

from __future__ import annotations

import argparse

from minifab.layouts.loader import load_layout, resolve_layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("layout", help="validate or draw a factory layout file")
    inner = parser.add_subparsers(dest="layout_command", metavar="ACTION", required=True)
    check = inner.add_parser("check", help="validate a layout; exit 2 listing every problem")
    check.add_argument("file", help="layout TOML file")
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
    layout = load_layout(resolve_layout(args.file))
    oneway = f", {len(layout.oneways)} one-way" if layout.oneways else ""
    print(
        f"{args.file}: layout {layout.name!r} is valid: {len(layout.tiles)} tiles, {len(layout.areas)} areas, "
        f"{len(layout.stations)} stations, {len(layout.transitions)} transitions{oneway}"
    )
    return 0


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
