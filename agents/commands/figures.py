"""`minifab figures --out DIR`: regenerate every figure (PNG) from the modules in `minifab.agents.viz.figures`."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
from pathlib import Path

from minifab.agents.viz import figures


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("figures", help="regenerate the documentation figures as PNG")
    parser.add_argument("--out", default="docs/figures", help="output folder (default: docs/figures)")
    parser.add_argument("--only", nargs="*", metavar="NAME", help="only these figure modules (e.g. paper)")
    parser.set_defaults(func=run)


def make_all(out_dir: Path, only: list[str] | None = None) -> list[Path]:
    paths: list[Path] = []
    for info in sorted(pkgutil.iter_modules(figures.__path__), key=lambda m: m.name):
        if only and info.name not in only:
            continue
        module = importlib.import_module(f"{figures.__name__}.{info.name}")
        if hasattr(module, "make"):
            paths.extend(module.make(out_dir))
    return paths


def run(args: argparse.Namespace) -> int:
    for path in make_all(Path(args.out), args.only):
        print(path)
    return 0
