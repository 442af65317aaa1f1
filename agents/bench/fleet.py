"""`minifab bench fleet [--json OUT]`: fleet throughput (missions per minute) against the no-contention bound.

For each fleet size N (1, 2, 4, 8, 16) the virtual-time fleet simulation runs N couriers with random lifelong
missions; the bound is the sum of each courier's throughput when it runs *alone* from the same start place with the
same mission seed. Sizes the layout cannot seat (every courier holds its start area; conflicting areas exclude each
other) are reported as such. The real-time figure of issue 6 ("the largest number of agents this machine runs in real
time with under 1 % control-loop overruns") comes from `minifab.agents.runtime.realtime_capacity`.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.planning.missions import RandomMissions, start_places
from minifab.agents.runtime.realtime_capacity import realtime_bench
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout, resolve_layout

SIZES = (1, 2, 4, 8, 16)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("fleet", help="fleet throughput vs the no-contention bound (virtual time)")
    parser.add_argument("--layout", default=None, metavar="FILE", help="layout file (default: the grid)")
    parser.add_argument(
        "--grid",
        default=None,
        metavar="ROWSxCOLS",
        help="instead of --layout, a generated checkerboard grid of this size (e.g. 8x8, which seats 16 couriers)",
    )
    parser.add_argument("--sim-seconds", type=float, default=300.0, metavar="S")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), metavar="N,N,…")
    parser.add_argument("--json", metavar="OUT.json", help="write the rows as JSON")
    parser.set_defaults(func=run)


def bench_row(layout, count: int, seconds: float, seed: int) -> dict:
    sim_config = FleetConfig(couriers=count, sim_seconds=seconds, seed=seed, audit="fast")
    try:
        places = start_places(layout, count, FleetSim.conflicts_of(layout), seed)
    except InputError as error:
        return {"couriers": count, "seated": False, "reason": str(error)}
    start = time.perf_counter()
    fleet = FleetSim(layout, sim_config, places=places, missions=RandomMissions(layout, seed)).run()
    wall = time.perf_counter() - start
    alone = 0.0
    for index, place in enumerate(places):
        solo = FleetSim(layout, FleetConfig(couriers=1, sim_seconds=seconds, seed=seed, audit="fast"),
                        places=[place], missions=_Renamed(RandomMissions(layout, seed), f"C{index + 1}")).run()
        alone += solo["throughput_per_min"]
    return {
        "couriers": count, "seated": True, "sim_seconds": seconds,
        "throughput_per_min": fleet["throughput_per_min"], "no_contention_per_min": round(alone, 4),
        "efficiency": round(fleet["throughput_per_min"] / alone, 4) if alone else None,
        "missions_completed": fleet["missions_completed"], "deadlocks_detected": fleet["deadlocks_detected"],
        "longest_wait_s": fleet["longest_wait_s"],
        "violations": fleet["collisions"] + fleet["area_violations"] + fleet["reservation_overlaps"],
        "wall_seconds": round(wall, 3), "cache_hit_rate": fleet["cache"]["hit_rate"],
    }


class _Renamed:
    """A solo courier (always "C1") draws the missions of courier ``name`` of the fleet."""

    def __init__(self, missions: RandomMissions, name: str) -> None:
        self.missions, self.name = missions, name

    def next(self, courier: str, here: str | None) -> str:
        return self.missions.next(self.name, here)


def _grid_layout(spec: str, folder: Path):
    """A generated checkerboard grid (`layouts.generators.grid_toml`) written to ``folder`` and loaded."""
    rows, sep, cols = spec.lower().partition("x")
    if not sep or not rows.isdigit() or not cols.isdigit() or int(rows) * int(cols) < 2:
        raise InputError(f"bench fleet: --grid {spec!r}: expected ROWSxCOLS with at least two cells, e.g. 8x8")
    path = folder / f"grid-{int(rows)}x{int(cols)}.toml"
    path.write_text(grid_toml(int(rows), int(cols)), encoding="utf-8")
    return load_layout(path)


def run(args: argparse.Namespace) -> int:
    if args.grid and args.layout:
        raise InputError("bench fleet: give --layout or --grid, not both")
    if args.grid:
        with tempfile.TemporaryDirectory() as folder:
            return _run(args, _grid_layout(args.grid, Path(folder)))
    return _run(args, load_layout(resolve_layout(args.layout) if args.layout else bundled_layout("grid")))


def _run(args: argparse.Namespace, layout) -> int:
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"bench fleet: --sizes must be comma-separated integers, got {args.sizes!r}") from None
    rows = []
    print(f"{layout.name}: {args.sim_seconds:g} simulated s per run, seed {args.seed}")
    for count in sizes:
        row = bench_row(layout, count, args.sim_seconds, args.seed)
        rows.append(row)
        if not row["seated"]:
            print(f"{count:3d} couriers: not seatable on this layout ({row['reason'].split(': ', 1)[-1]})")
            continue
        print(f"{count:3d} couriers: {row['throughput_per_min']:8.2f} missions/min vs bound "
              f"{row['no_contention_per_min']:8.2f} (efficiency {row['efficiency']}), deadlocks "
              f"{row['deadlocks_detected']}, longest wait {row['longest_wait_s']} s, violations {row['violations']}, "
              f"wall {row['wall_seconds']} s, cache hit rate {row['cache_hit_rate']}")
    result: dict = {"layout": str(layout.path), "virtual_time": rows}
    result["realtime"] = realtime_bench(Path(layout.path))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0
