"""Real-time capacity: the largest fleet of courier agents this machine runs with under 1 % control-loop overruns.

For each fleet size N (ascending) it launches N real agents (a full Zenoh mesh on loopback, the same as
`minifab run`, without the monitor) with random lifelong missions, lets them run ``seconds`` after the start gate,
stops them and sums their control-loop counters (`control_loop.LoopStats`: a period is an overrun when the loop did
not run in it). N passes when overruns / periods < ``threshold`` over all agents. The answer is the largest passing N
below the first failing one. Two ways to run them (`realtime_bench`'s ``per_process``): one process per courier
(``1``), or K couriers per agent host process (`runtime.host`: one control thread, the planar plants batched).

Layout: the one given if it seats 2·N couriers, else a generated square checkerboard grid (`layouts.generators`)
that does (written to ``workdir``), so every size drives lifelong missions with room to pass. Used by
`minifab bench realtime` and `minifab bench fleet`.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.planning.missions import start_places
from minifab.agents.runtime import thread_cpu
from minifab.agents.runtime.control_loop import next_period, schedule_fifo
from minifab.agents.runtime.defaults import DEFAULT_REALTIME
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import load_layout

SIZES = (1, 2, 4, 6, 8, 12, 16, 24, 32)
THRESHOLD = 0.01
#: Couriers per agent host process in the hosted runs (`minifab bench realtime --per-process`).
PER_PROCESS = 8
#: Seats a layout must offer per courier of the run (room to pass on lifelong missions).
ROOM = 2


def seats(layout_path: Path, count: int) -> bool:
    layout = load_layout(layout_path, certify_goals=False)
    try:
        start_places(layout, count, conflict_relation(layout))
    except InputError:
        return False
    return True


def grid_for(count: int, workdir: Path) -> Path:
    """The smallest square checkerboard grid (side ≥ 4) that seats ``ROOM``·count couriers, written to workdir."""
    side = 4
    while True:
        path = workdir / f"grid-{side}x{side}.toml"
        if not path.exists():
            workdir.mkdir(parents=True, exist_ok=True)
            path.write_text(grid_toml(side, side), encoding="utf-8")
        if seats(path, ROOM * count) or side >= 40:
            return path
        side += 2


def measure(layout_path: Path, count: int, seconds: float, *, realtime: int, seed: int = 0,
            per_process: int = 1) -> dict[str, Any]:
    """Run ``count`` agents (``per_process`` to a process) for ``seconds`` of missions; their summed control-loop
    counters, the missions done and the audit of the run."""
    spec = FleetSpec(layout=layout_path, couriers=count, seed=seed, monitor=False, realtime=realtime,
                     per_process=min(per_process, count))
    fleet = Fleet(spec)
    load_before = os.getloadavg()[0]
    with fleet:
        fleet.go(timeout=60 + 10 * count)
        pids = [p.popen.pid for p in fleet.procs.values() if p.popen is not None]
        began = time.monotonic()
        cpu_before = thread_cpu.sample(pids)
        fleet.wait_for(lambda: time.monotonic() - began >= seconds, seconds + 5, "the measurement window")
        cpu_after, window = thread_cpu.sample(pids), time.monotonic() - began
        codes = fleet.stop()
    try:
        summary = fleet.merged_audit()
        audit = {k: summary.get(k) for k in ("clean", "collisions", "area_violations", "reservation_overlaps")}
    except Exception as error:  # an unreadable recording is an unclean run, said so
        audit = {"clean": False, "error": str(error)}
    stats = fleet.loop_stats()
    lives = [life for cid in fleet.ids for life in stats[cid]]
    total = stats["total"]
    worst = max((life["overrun_fraction"] for life in lives), default=None)
    return {
        "agents": count, "per_process": spec.per_process, "processes": len(fleet.procs), "layout": str(layout_path),
        "seconds": seconds, "audit": audit,
        "overruns": total["overruns"], "periods": total["periods"], "overrun_fraction": total["overrun_fraction"],
        "worst_agent_overrun_fraction": worst,
        "max_lateness_ms": max((life["max_lateness_ms"] for life in lives), default=None),
        **{key: round(sum(life[key] or 0 for life in lives) / len(lives), 1) if lives else None
           for key in ("mean_step_us", "mean_plant_us", "mean_tick_us")},  # per courier and tick (µs)
        "watchdog_stops": sum(life["watchdog_stops"] for life in lives),
        "missions_done": sum(fleet.missions_done(c) for c in fleet.ids),
        "scheduling": sorted({life.get("scheduling", "?") for life in lives}),
        "clean_exits": all(code == 0 for code in codes.values()), "load_average_1min_before": round(load_before, 2),
        "reported_by": len(lives),
        "missions_per_courier_min": round(sum(fleet.missions_done(c) for c in fleet.ids) / count / seconds * 60, 2),
        "period_budget": period_budget(thread_cpu.breakdown(cpu_before, cpu_after), window, count),
    }


def period_budget(spent: dict[str, float], window: float, count: int, dt: float = 1e-3) -> dict[str, Any]:
    """Where a control period goes: the agents' CPU by thread role (`thread_cpu.breakdown` over ``window`` s) in µs
    per courier and period, their sum, the machine's budget per period (CPUs × dt) and the fleet that budget would
    hold at this cost per courier (the CPU ceiling, before scheduling latency)."""
    periods = window / dt
    per = {role: round(spent[role] / periods / count * 1e6, 1) for role in thread_cpu.ROLES} if periods else {}
    total = round(sum(per.values()), 1)
    budget = (os.cpu_count() or 1) * dt * 1e6
    return {"us_per_courier_period": per, "total_us": total, "machine_us_per_period": budget,
            "cpu_ceiling_couriers": int(budget // total) if total > 0 else None,
            "machine_busy_fraction": round(total * count / budget, 3)}


def bare_loop(seconds: float = 3.0, *, realtime: int = DEFAULT_REALTIME, dt: float = 1e-3) -> dict[str, Any]:
    """The baseline of the same run: a thread that does nothing but wait for each 1 ms deadline, scheduled as the
    control threads are (SCHED_FIFO ``realtime`` when allowed), counted as `ControlLoop` counts (a period is an
    overrun when the loop did not run in it). What the machine's timers and scheduler alone cost; a fleet cannot be
    real-time where this is not."""
    result: dict[str, Any] = {}

    def run() -> None:
        scheduling = schedule_fifo(realtime, "bare 1 kHz loop")
        start, k, periods, overruns, worst = time.monotonic(), 0, 0, 0, 0.0
        end = round(seconds / dt)
        while k < end:
            elapsed, lateness = next_period(start, k, dt)  # as `ControlLoop` waits and counts
            overruns += elapsed - 1
            periods += elapsed
            worst = max(worst, lateness)
            k += elapsed
        result.update(periods=periods, overruns=overruns, overrun_fraction=overruns / periods if periods else None,
                      max_lateness_ms=round(worst * 1e3, 3), scheduling=scheduling)

    thread = threading.Thread(target=run, name="bare-1kHz-loop")
    thread.start()
    thread.join()
    return result


def realtime_bench(layout_path: Path | None = None, *, sizes=SIZES, seconds: float = 15.0,
                   threshold: float = THRESHOLD, realtime: int = DEFAULT_REALTIME, per_process: int = 1,
                   workdir: Path | None = None, progress=print) -> dict[str, Any]:
    """Rows for each size until the first failing one; ``max_agents`` = the largest passing size below it.
    ``per_process``: couriers per process (1: a process each); ``workdir``: where generated layouts go."""
    import tempfile

    workdir = Path(workdir) if workdir is not None else Path(tempfile.gettempdir()) / "minifab-bench-realtime"
    rows: list[dict[str, Any]] = []
    best = 0
    baseline = bare_loop(realtime=realtime)
    if progress is not None:
        progress(f"  baseline, a bare 1 kHz loop ({baseline['scheduling']}): "
                 f"{100 * (baseline['overrun_fraction'] or 0):.3f} % overruns, max lateness "
                 f"{baseline['max_lateness_ms']} ms" + (" — this machine misses periods with no work at all now: the "
                                                        "fleet figures below are not meaningful"
                                                        if (baseline["overrun_fraction"] or 0) >= threshold else ""))
    for count in sorted(sizes):
        given = Path(layout_path) if layout_path is not None else None
        path = given if given is not None and seats(given, ROOM * count) else grid_for(count, workdir)
        row = measure(path, count, seconds, realtime=realtime, per_process=per_process)
        row["passes"] = row["overrun_fraction"] is not None and row["overrun_fraction"] < threshold \
            and row["reported_by"] == count
        rows.append(row)
        if progress is not None:
            fraction = row["overrun_fraction"]
            progress(f"{count:3d} agents in {row['processes']} processes: {100 * (fraction or 0):.3f} % overruns "
                     f"({row['overruns']} of {row['periods']} periods; worst agent "
                     f"{100 * (row['worst_agent_overrun_fraction'] or 0):.3f} %, max lateness "
                     f"{row['max_lateness_ms']} ms, {row['watchdog_stops']} watchdog stops), {row['missions_done']} "
                     f"missions ({row['missions_per_courier_min']}/courier/min), audit "
                     f"{'clean' if row['audit'].get('clean') else 'NOT clean'}, {', '.join(row['scheduling'])}, "
                     f"load before {row['load_average_1min_before']} -> {'pass' if row['passes'] else 'FAIL'}")
            budget = row["period_budget"]
            if budget["us_per_courier_period"]:
                parts = ", ".join(f"{role} {us:g}" for role, us in budget["us_per_courier_period"].items())
                used = 100 * budget["machine_busy_fraction"]
                progress(f"     per courier and 1 ms period: {parts} = {budget['total_us']:g} µs of CPU; the "
                         f"machine has {budget['machine_us_per_period']:g} µs per period, {used:.0f} % used -> "
                         f"CPU ceiling ≈ {budget['cpu_ceiling_couriers']} couriers at this cost (a tick: brain and "
                         f"controller {row['mean_step_us']} µs, plant {row['mean_plant_us']} µs)")
        if not row["passes"]:
            break
        best = count
    passing = [r for r in rows if r["agents"] == best]
    return {"max_agents": best, "threshold": threshold, "control_period_s": 1e-3, "per_process": per_process,
            "bare_loop": baseline,
            "overrun_fraction": passing[0]["overrun_fraction"] if passing else None,
            "realtime_priority": realtime, "cpus": os.cpu_count(), "rows": rows}
