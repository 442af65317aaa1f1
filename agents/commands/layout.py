"""`minifab layout check FILE` and `minifab layout show FILE --out FILE.png` (docs/layout-format.md)."""

from __future__ import annotations

import argparse

from minifab.agents.layout import load_layout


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


def run_check(args: argparse.Namespace) -> int:
    layout = load_layout(args.file)
    oneway = f", {len(layout.oneways)} one-way" if layout.oneways else ""
    print(
        f"{args.file}: layout {layout.name!r} is valid: {len(layout.tiles)} tiles, {len(layout.areas)} areas, "
        f"{len(layout.stations)} stations, {len(layout.transitions)} transitions{oneway}"
    )
    return 0


def run_show(args: argparse.Namespace) -> int:
    from minifab.agents.layout_plot import plot_layout

    layout = load_layout(args.file)
    path = plot_layout(layout, args.out)
    print(f"wrote {path}")
    return 0
