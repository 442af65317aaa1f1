"""`minifab bench WHAT`: benchmarks, discovered in `minifab.agents.bench` (each module defines `register`)."""

from __future__ import annotations

import argparse
import importlib
import pkgutil

from minifab.agents import bench


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark and print measured figures")
    inner = parser.add_subparsers(dest="bench", metavar="WHAT", required=True)
    for info in sorted(pkgutil.iter_modules(bench.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{bench.__name__}.{info.name}")
        register_bench = getattr(module, "register", None)
        if register_bench is not None:
            register_bench(inner)
