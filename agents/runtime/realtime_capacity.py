"""Real-time capacity: the largest fleet of agent processes this machine runs with under 1 % control-loop overruns.

For each fleet size N (ascending) it launches N real agent processes (a full Zenoh mesh on loopback, the same as
`minifab run`, without the monitor) with random lifelong missions, lets them run ``seconds`` after the start gate,
stops them and sums their control-loop counters (`control_loop.LoopStats`: a period is an overrun when the loop did
not run in it). N passes when overruns / periods < ``threshold`` over all agents. The answer is the largest passing N
below the first failing one. Layout: the one given if it seats N couriers, else the bundled minifactory (the figure
is about CPU, not floor space). Used by `minifab bench realtime` and `minifab bench fleet`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.planning.missions import start_places
from minifab.agents.runtime.defaults import DEFAULT_REALTIME
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import bundled_layout, load_layout

SIZES = (1, 2, 4, 6, 8, 12, 16)


THRESHOLD = 0.01


def seats(layout_path: Path, count: int) -> bool:
    layout = load_layout(layout_path, certify_goals=False)
    try:
        start_places(layout, count, conflict_relation(layout))
    except InputError:
        return False
    return True


def measure(layout_path: Path, count: int, seconds: float, *, realtime: int, seed: int = 0) -> dict[str, Any]:
    """Run ``count`` agents for ``seconds`` of missions; their summed control-loop counters."""
    spec = FleetSpec(layout=layout_path, couriers=count, seed=seed, monitor=False, realtime=realtime)
    fleet = Fleet(spec)
    load_before = os.getloadavg()[0]
    with fleet:
        fleet.go(timeout=60 + 10 * count)
        began = time.monotonic()
        fleet.wait_for(lambda: time.monotonic() - began >= seconds, seconds + 5, "the measurement window")
        codes = fleet.stop()
    stats = fleet.loop_stats()
    lives = [life for cid in fleet.ids for life in stats[cid]]
    total = stats["total"]
    worst = max((life["overrun_fraction"] for life in lives), default=None)
    return {
        "agents": count, "layout": str(layout_path), "seconds": seconds,
        "overruns": total["overruns"], "periods": total["periods"], "overrun_fraction": total["overrun_fraction"],
        "worst_agent_overrun_fraction": worst,
        "max_lateness_ms": max((life["max_lateness_ms"] for life in lives), default=None),
        "mean_step_us": round(sum(life["mean_step_us"] or 0 for life in lives) / len(lives), 1) if lives else None,
        "watchdog_stops": sum(life["watchdog_stops"] for life in lives),
        "missions_done": sum(fleet.missions_done(c) for c in fleet.ids),
        "scheduling": sorted({life.get("scheduling", "?") for life in lives}),
        "clean_exits": all(code == 0 for code in codes.values()), "load_average_1min_before": round(load_before, 2),
        "reported_by": len(lives),
    }


def realtime_bench(layout_path: Path | None = None, *, sizes=SIZES, seconds: float = 15.0,
                   threshold: float = THRESHOLD, realtime: int = DEFAULT_REALTIME,
                   progress=print) -> dict[str, Any]:
    """Rows for each size until the first failing one; ``max_agents`` = the largest passing size below it."""
    default = bundled_layout("minifactory")
    rows: list[dict[str, Any]] = []
    best = 0
    for count in sorted(sizes):
        path = Path(layout_path) if layout_path is not None and seats(Path(layout_path), count) else default
        row = measure(path, count, seconds, realtime=realtime)
        row["passes"] = row["overrun_fraction"] is not None and row["overrun_fraction"] < threshold \
            and row["reported_by"] == count
        rows.append(row)
        if progress is not None:
            fraction = row["overrun_fraction"]
            progress(f"{count:3d} agents: {100 * (fraction or 0):.3f} % overruns ({row['overruns']} of "
                     f"{row['periods']} periods; worst agent {100 * (row['worst_agent_overrun_fraction'] or 0):.3f} "
                     f"%, max lateness {row['max_lateness_ms']} ms, {row['watchdog_stops']} watchdog stops), "
                     f"{row['missions_done']} missions, {', '.join(row['scheduling'])}, load before "
                     f"{row['load_average_1min_before']} -> {'pass' if row['passes'] else 'FAIL'}")
        if not row["passes"]:
            break
        best = count
    passing = [r for r in rows if r["agents"] == best]
    return {"max_agents": best, "threshold": threshold, "control_period_s": 1e-3,
            "overrun_fraction": passing[0]["overrun_fraction"] if passing else None,
            "realtime_priority": realtime, "cpus": os.cpu_count(), "rows": rows}
