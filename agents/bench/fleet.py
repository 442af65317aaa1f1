"""`minifab bench fleet [--json OUT]`: fleet throughput (missions per minute) against the no-contention bound.

For each fleet size N (1, 2, 4, 8, 16) the virtual-time fleet simulation runs N couriers with random lifelong
missions; the bound is the sum of each courier's throughput when it runs *alone* from the same start place with the
same mission seed. Sizes the layout cannot seat (every courier holds its start area; conflicting areas exclude each
other) are reported as such. The real-time figure of issue 6 ("the largest number of agents this machine runs in real
time with under 1 % control-loop overruns") comes from `minifab.agents.runtime.realtime_capacity` (skip it with
``--no-realtime``). ``--seeds K`` runs K seeds per size and adds their mean (``means``: throughput, bound,
efficiency, deadlocks, ``lowest_vs_mean``); ``--blocks`` runs the brain's block reservation, ``--avoid-cycles``
its cycle avoidance and ``--push`` its priority push with pass-through requests (issue 16,
`minifab.agents.brain.policy`, `minifab.agents.brain.priority`). Each row
carries ``deadlocks_detected`` / ``deadlocks_resolved`` (the safety net's uses), ``cycles_avoided`` (requests the
policy did not make because they would have closed a wait-for cycle), ``gave_way`` (couriers that withdrew and
stepped aside for an older request, the priority push), ``wait_p50_s`` / ``wait_p99_s`` and ``efficiency``.
``--plot OUT.png`` draws missions per minute against couriers beside the bound, with the layouts of
earlier ``--json`` results given to ``--plot-with`` (`minifab.agents.fleet.throughput_plot`).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from minifab.agents.brain.config import BrainConfig
from minifab.agents.errors import InputError
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.fleet.throughput_plot import throughput_figure
from minifab.agents.planning.missions import RandomMissions, start_places
from minifab.agents.progress import progress_bar
from minifab.agents.runtime.realtime_capacity import realtime_bench
from minifab.agents.targets import Target, add_check_option, exit_status, report, targets_json
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout, resolve_layout

SIZES = (1, 2, 4, 8, 16)
#: Issue 14's goal for the real-time capacity figure (couriers on the project's 2-core machine).
REALTIME_GOAL = 32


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
    parser.add_argument("--seeds", type=int, default=1, metavar="K",
                        help="run seeds SEED … SEED+K-1 per fleet size and report their mean (default 1)")
    parser.add_argument("--blocks", action="store_true",
                        help="the brain's block reservation (BrainConfig.blocks; docs/fleet-sim.md)")
    parser.add_argument("--avoid-cycles", action="store_true",
                        help="make no request that closes a known wait-for cycle (BrainConfig.avoid_cycles)")
    parser.add_argument("--push", action="store_true",
                        help="priority push, pass-through requests (BrainConfig.push, .through; docs/fleet-sim.md)")
    parser.add_argument("--no-realtime", action="store_true", help="skip the real-time capacity figure")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), metavar="N,N,…")
    parser.add_argument("--json", metavar="OUT.json", help="write the rows as JSON")
    parser.add_argument("--plot", metavar="OUT.png",
                        help="draw missions per minute against couriers beside the no-contention bound")
    parser.add_argument("--plot-with", nargs="+", default=[], metavar="RUN.json",
                        help="with --plot: also draw these earlier --json results (e.g. the other layouts)")
    add_check_option(parser)
    parser.set_defaults(func=run)


def bench_row(layout, count: int, seconds: float, seed: int, brain: BrainConfig | None = None,
              progress: Callable[[str], None] | None = None) -> dict:
    brain = brain or BrainConfig()
    sim_config = FleetConfig(couriers=count, sim_seconds=seconds, seed=seed, audit="fast", brain=brain,
                             progress=progress)
    try:
        places = start_places(layout, count, FleetSim.conflicts_of(layout), seed)
    except InputError as error:
        return {"couriers": count, "seated": False, "reason": str(error)}
    start = time.perf_counter()
    sim = FleetSim(layout, sim_config, places=places, missions=RandomMissions(layout, seed))
    fleet = sim.run()
    gave_way = sum(unit.brain.stats["give_way"] for unit in sim.units.values())
    wall = time.perf_counter() - start
    alone = 0.0
    for index, place in enumerate(places):
        solo = FleetSim(layout, FleetConfig(couriers=1, sim_seconds=seconds, seed=seed, audit="fast", brain=brain),
                        places=[place], missions=_Renamed(RandomMissions(layout, seed), f"C{index + 1}")).run()
        alone += solo["throughput_per_min"]
    latency = fleet["acquire_latency_ms"]
    return {
        "couriers": count, "seated": True, "sim_seconds": seconds, "seed": seed,
        "throughput_per_min": fleet["throughput_per_min"], "no_contention_per_min": round(alone, 4),
        "efficiency": round(fleet["throughput_per_min"] / alone, 4) if alone else None,
        "missions_completed": fleet["missions_completed"], "deadlocks_detected": fleet["deadlocks_detected"],
        "deadlocks_resolved": fleet["deadlocks_resolved"], "cycles_avoided": fleet["brain"]["avoided"],
        "gave_way": gave_way,
        "wait_p50_s": None if latency["p50"] is None else round(latency["p50"] / 1000.0, 6),
        "wait_p99_s": None if latency["p99"] is None else round(latency["p99"] / 1000.0, 6),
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


def _earlier_results(paths: list[str]) -> list[dict]:
    """The ``--plot-with`` results (earlier ``--json`` outputs), checked enough to draw."""
    results = []
    for name in paths:
        try:
            result = json.loads(Path(name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise InputError(f"bench fleet: --plot-with {name}: not a readable bench fleet JSON ({error})") from None
        if not isinstance(result, dict) or not isinstance(result.get("virtual_time"), list):
            raise InputError(f"bench fleet: --plot-with {name}: no 'virtual_time' rows (not a bench fleet --json)")
        results.append(result)
    return results


def run(args: argparse.Namespace) -> int:
    if args.grid and args.layout:
        raise InputError("bench fleet: give --layout or --grid, not both")
    if args.plot_with and not args.plot:
        raise InputError("bench fleet: --plot-with needs --plot OUT.png")
    if args.grid:
        with tempfile.TemporaryDirectory() as folder:
            return _run(args, _grid_layout(args.grid, Path(folder)))
    return _run(args, load_layout(resolve_layout(args.layout) if args.layout else bundled_layout("grid")))


def mean_row(runs: list[dict]) -> dict:
    """The mean of one fleet size's seeded runs (``runs``: `bench_row` rows, all seated), with the lowest
    throughput relative to the mean (``lowest_vs_mean``: the issue's "no seed below 0.7× the mean")."""
    mean = {"couriers": runs[0]["couriers"], "seated": True, "seeds": [r["seed"] for r in runs]}
    for key in ("throughput_per_min", "no_contention_per_min", "deadlocks_detected", "deadlocks_resolved",
                "cycles_avoided", "gave_way"):
        mean[key] = round(sum(r[key] for r in runs) / len(runs), 4)
    mean["efficiency"] = round(mean["throughput_per_min"] / mean["no_contention_per_min"], 4) \
        if mean["no_contention_per_min"] else None
    low = min(r["throughput_per_min"] for r in runs)
    mean["lowest_vs_mean"] = round(low / mean["throughput_per_min"], 4) if mean["throughput_per_min"] else None
    mean["longest_wait_s"] = max(r["longest_wait_s"] for r in runs)
    mean["violations"] = sum(r["violations"] for r in runs)
    return mean


def _run(args: argparse.Namespace, layout) -> int:
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"bench fleet: --sizes must be comma-separated integers, got {args.sizes!r}") from None
    if args.seeds < 1:
        raise InputError(f"bench fleet: --seeds must be ≥ 1, got {args.seeds}")
    brain = BrainConfig(blocks=args.blocks, avoid_cycles=args.avoid_cycles, push=args.push, through=args.push)
    earlier = _earlier_results(args.plot_with)
    rows, means = [], []
    seeds = range(args.seed, args.seed + args.seeds)
    print(f"{layout.name}: {args.sim_seconds:g} simulated s per run, seeds {seeds.start}…{seeds.stop - 1}"
          f"{', block reservation' if args.blocks else ''}{', cycle avoidance' if args.avoid_cycles else ''}"
          f"{', priority push' if args.push else ''}")
    # One updating line (stderr): simulated seconds of the fleet runs done, their rate and the time left.
    bar = progress_bar(math.ceil(args.sim_seconds) * len(sizes) * len(seeds), "bench fleet", unit="sim s")
    say = bar.write  # the result lines go above the bar
    for count in sizes:
        runs = []
        for seed in seeds:
            done = bar.done

            def advanced(line: str, done: int = done) -> None:
                match = re.match(r"t=\s*([-0-9.]+)s", line)
                if match:
                    bar(done + min(math.ceil(args.sim_seconds), math.floor(float(match.group(1)))))

            row = bench_row(layout, count, args.sim_seconds, seed, brain, progress=advanced)
            bar(done + math.ceil(args.sim_seconds))
            rows.append(row)
            if not row["seated"]:
                say(f"{count:3d} couriers: not seatable on this layout ({row['reason'].split(': ', 1)[-1]})")
                bar(done + math.ceil(args.sim_seconds) * (seeds.stop - seed))
                break
            runs.append(row)
            say(f"{count:3d} couriers, seed {seed}: {row['throughput_per_min']:8.2f} missions/min vs bound "
                f"{row['no_contention_per_min']:8.2f} (efficiency {row['efficiency']}), deadlocks "
                f"{row['deadlocks_detected']} ({row['deadlocks_resolved']} resolved), waits p50/p99 "
                f"{row['wait_p50_s']}/{row['wait_p99_s']} s, longest {row['longest_wait_s']} s, violations "
                f"{row['violations']}, wall {row['wall_seconds']} s, cache hit rate {row['cache_hit_rate']}")
        if len(runs) > 1:
            mean = mean_row(runs)
            means.append(mean)
            say(f"{count:3d} couriers, mean of {len(runs)}: {mean['throughput_per_min']:8.2f} vs "
                f"{mean['no_contention_per_min']:8.2f} (efficiency {mean['efficiency']}, lowest seed "
                f"{mean['lowest_vs_mean']} × the mean)")
    bar.close()
    result: dict = {"layout": str(layout.path), "blocks": args.blocks, "avoid_cycles": args.avoid_cycles,
                    "push": args.push, "virtual_time": rows}
    if means:
        result["means"] = means
    if not args.no_realtime:
        result["realtime"] = realtime_bench(Path(layout.path))
    checks = [Target(f"{r['couriers']} couriers, seed {r['seed']}: no collision, area violation or overlap",
                     f"{r['violations']} violations", r["violations"] == 0) for r in rows if r["seated"]]
    if "realtime" in result:
        rt = result["realtime"]
        checks.append(Target(f"largest real-time fleet ≥ {REALTIME_GOAL} couriers (< {100 * rt['threshold']:g} % "
                             "overruns)", f"{rt['max_agents']} agents", rt["max_agents"] >= REALTIME_GOAL))
    report(checks)
    result["targets"] = targets_json(checks)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        print(throughput_figure([*earlier, result], Path(args.plot)))
    return exit_status(checks, args.check)
