"""`minifab bench protocol`: reservation latency and cost for N agents in separate processes on loopback.

Each agent is a `minifab protocol-agent` process (its own Zenoh peer session, full mesh on 127.0.0.1, multicast
scouting off, SQLite store with synchronous writes). Latencies are measured inside the requesting process
(request → ``Granted``). Phases, per N:

* uncontended: a few agents, one at a time, acquire and release their own area (no conflicts) repeatedly;
  latency p50/p99 and messages per acquisition (every message sent by every agent during the phase / grants;
  a broadcast counts once per recipient), split into the acquisition path and the release path;
* throughput: every agent at once loops on its own area; ``grants_per_s`` = all grants / wall time;
* contended: every agent at once loops on the same area; latency p50/p99 (includes waiting for the others).

Each fleet size runs with every agent a voter and, with ``--voters K`` (K < N), again with a committee of the last K
agents (the uncontended probers are then non-voters: 2K messages per acquisition); ``--durability full,process``
repeats every row with the stores at ``synchronous=FULL`` and ``NORMAL``.

Just before each row, the same run measures the floor of an acquisition (`minifab.agents.runtime.baselines`): the raw
Zenoh round trip between two processes as the agents receive it (asyncio wake-up included) and one durable commit,
each after the probers' own pause (``--gap-ms``), and every row's uncontended latency is also printed as a ratio to
their sum (goal, issue 14: p50 ≤ 2×, p99 ≤ 5×).

This module is the command line (arguments, table, JSON); the measurements are
`minifab.agents.runtime.protocol_bench`, the process fleet `minifab.agents.runtime.protocol_fleet`.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.runtime.baselines import Baseline, measure_baseline
from minifab.agents.runtime.protocol_bench import bench_one
from minifab.agents.targets import Target, add_check_option, exit_status, report, targets_json

__all__ = ["FLOOR_P50_RATIO", "FLOOR_P99_RATIO", "TARGET_P50_MS", "TARGET_P99_MS", "print_baseline", "print_table",
           "register", "row_targets", "run", "targets"]


def print_table(rows: Sequence[dict[str, Any]]) -> None:
    """The rows as a table, then the growth of the costs with N per configuration."""
    header = (
        f"{'agents':>6} {'voters':>6} {'durab.':>7} {'lazy':>4} {'tls':>3} {'unc p50':>8} {'unc p99':>8} "
        f"{'p50/fl':>6} {'p99/fl':>6} "
        f"{'con p50':>8} {'con p99':>8} "
        f"{'msg/acq':>8} {'bound':>6} {'msg/cycle':>9} {'grants/s':>9} {'con g/s':>8} {'con msg/g':>9}"
    )
    print(header)
    for r in rows:
        print(
            f"{r['agents']:>6} {r['voters']:>6} {r['durability']:>7} {'yes' if r.get('lazy_held') else 'no':>4} "
            f"{'yes' if r.get('tls') else 'no':>3} "
            f"{r['uncontended_ms']['p50']:>8.2f} "
            f"{r['uncontended_ms']['p99']:>8.2f} {_floor_ratio(r, 'p50'):>6} {_floor_ratio(r, 'p99'):>6} "
            f"{r['contended_ms']['p50']:>8.2f} {r['contended_ms']['p99']:>8.2f} "
            f"{r['messages_per_acquire']:>8.1f} {r['message_bound']:>6} {r['messages_per_cycle']:>9.1f} "
            f"{r['grants_per_s']:>9.1f} {r['contended_grants_per_s']:>8.1f} {r['contended_messages_per_grant']:>9.1f}"
        )
        if r["contended_error"]:
            print(f"       contended phase at N={r['agents']}: {r['contended_error']}")
    print("latencies in ms (request → Granted, measured in the requesting process); p50/fl, p99/fl: uncontended")
    print("latency / floor (one round trip + one durable commit, measured in this run); msg/acq counts the")
    print("acquisition path (req, grant, queued, inquire, relinquish, held, probe); msg/cycle adds release+ack;")
    print("bound: 2(N-1) with every agent a voter, 2K for a non-voter with a committee of K.")
    for label, group in _growth_groups(rows):
        if len(group) < 2:
            continue
        first = group[0]
        print(f"cost growth with N ({label}), relative to N = {first['agents']}:")
        for r in group[1:]:
            ratio_n = r["agents"] / first["agents"]
            print(
                f"  N={r['agents']:>3} (x{ratio_n:.1f}): uncontended p50 x{_ratio(r, first, 'uncontended_ms')}, "
                f"p99 x{_ratio(r, first, 'uncontended_ms', 'p99')}, contended p50 x{_ratio(r, first, 'contended_ms')}, "
                f"messages/acquire x{r['messages_per_acquire'] / first['messages_per_acquire']:.1f}, "
                f"grants/s x{r['grants_per_s'] / first['grants_per_s']:.2f}"
            )


def _floor_ratio(row: dict[str, Any], q: str) -> str:
    ratio = row.get("floor_ratio", {}).get(q)
    return "n/a" if ratio is None or ratio != ratio else f"{ratio:.1f}x"


def print_baseline(baseline: Baseline) -> None:
    """The floor's two parts and their sum."""
    rt, commit = baseline.round_trip_ms, baseline.commit_ms
    print(f"  floor (same run, {baseline.gap_ms:g} ms idle before each sample): raw Zenoh round trip between two "
          f"processes p50 {rt.p50:.3f} ms (p99 {rt.p99:.3f}), durable commit p50 {commit.p50:.3f} ms "
          f"(p99 {commit.p99:.3f}); floor = {baseline.floor_ms:.3f} ms", flush=True)


def _growth_groups(rows: Sequence[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Rows grouped by configuration (all voters / committee of K, durability), in order of N."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        kind = "all voters" if r["voters"] == r["agents"] else f"committee of {r['voters']}"
        kind += ", lazy held" if r.get("lazy_held") else ""
        kind += ", mutual TLS" if r.get("tls") else ""
        groups.setdefault((kind, r["durability"]), []).append(r)
    return [(f"{kind}, durability {dur}", sorted(g, key=lambda r: r["agents"])) for (kind, dur), g in groups.items()]


def _ratio(row: dict[str, Any], base: dict[str, Any], key: str, q: str = "p50") -> str:
    value, ref = row[key][q], base[key][q]
    return f"{value / ref:.1f}" if ref and value == value and ref == ref else "n/a"


def _no_nan(value: Any) -> Any:
    """JSON has no NaN: unmeasured figures become null."""
    if isinstance(value, float) and value != value:
        return None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_no_nan(v) for v in value]
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench protocol`` to ``minifab bench``."""
    parser = subparsers.add_parser("protocol", help="reservation latency, messages and grants/s for N agents")
    parser.add_argument("--agents", default="3,10,30", help="comma-separated fleet sizes (default 3,10,30)")
    parser.add_argument("--samples", type=int, default=200, help="uncontended acquisitions per fleet size")
    parser.add_argument(
        "--contended", type=int, default=60, help="acquisitions of the shared area, all agents together (≥ 1 each)"
    )
    parser.add_argument("--contended-timeout", type=float, default=300.0, help="seconds before giving up")
    parser.add_argument(
        "--gap-ms",
        type=float,
        default=5.0,
        help="uncontended probers pause this long after each release before the next request (default 5; "
        "0: back to back, so every request meets voters still committing the previous release)",
    )
    parser.add_argument("--throughput", type=int, default=10, help="acquisitions of its own area per agent")
    parser.add_argument("--retransmit-ms", type=float, help="passed to every protocol-agent (node default if unset)")
    parser.add_argument(
        "--db-dir", type=Path, help="folder of the agents' SQLite stores (default: a temporary folder on disk)"
    )
    parser.add_argument(
        "--voters",
        type=int,
        default=5,
        metavar="K",
        help="also run every fleet larger than K with a committee of K voters (default 5; 0: all voters only)",
    )
    parser.add_argument(
        "--durability",
        default="full",
        help="comma-separated store durabilities to run: full (fsync each commit), process (default: full)",
    )
    parser.add_argument(
        "--lazy-held",
        default="off",
        choices=["off", "on", "both"],
        help="NodeConfig.lazy_held for every agent: a grant is reported one fsync earlier (default off)",
    )
    parser.add_argument(
        "--thrifty", action="store_true", help="NodeConfig.thrifty: a new request goes to a quorum of voters first"
    )
    parser.add_argument("--tls", action="store_true", help="run every configuration also with mutual TLS and the "
                        "factory's access control (a fresh factory CA), beside the plain run")
    parser.add_argument("--baseline-samples", type=int, default=500, metavar="K",
                        help="round trips and commits measured for the floor (default 500; 0: skip the floor)")
    parser.add_argument("--json", type=Path, help="write the rows as JSON to this file")
    add_check_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run every configuration, print the table; exit 1 if two agents ever held the shared area at once."""
    try:
        sizes = [int(s) for s in args.agents.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--agents {args.agents!r}: expected comma-separated integers, e.g. 3,10,30") from None
    if not sizes or any(s < 1 or s > 64 for s in sizes):
        raise InputError(f"--agents {args.agents!r}: each size must be 1..64")
    if args.db_dir is not None and not args.db_dir.is_dir():
        raise InputError(f"--db-dir {args.db_dir}: not a folder")
    if args.gap_ms < 0:
        raise InputError(f"--gap-ms {args.gap_ms}: a pause cannot be negative")
    if args.voters < 0:
        raise InputError(f"--voters {args.voters}: the committee size is 0 (all voters only) or more")
    durabilities = [d.strip() for d in args.durability.split(",") if d.strip()]
    if not durabilities or any(d not in ("full", "process") for d in durabilities):
        raise InputError(f"--durability {args.durability!r}: expected a comma-separated list of full, process")
    if args.baseline_samples < 0:
        raise InputError(f"--baseline-samples {args.baseline_samples}: a count cannot be negative")
    rows = []
    lazies = {"off": [False], "on": [True], "both": [False, True]}[args.lazy_held]
    for durability, lazy, tls in itertools.product(durabilities, lazies, [False, True] if args.tls else [False]):
        for size in sizes:
            for voters in [None] + ([args.voters] if 0 < args.voters < size else []):
                label = "all voters" if voters is None else f"committee of {voters}"
                label += ", lazy held" if lazy else ""
                label += ", thrifty" if args.thrifty else ""
                label += ", mutual TLS" if tls else ""
                print(f"bench protocol: {size} agents, {label}, durability {durability} ...", flush=True)
                baseline = None
                if args.baseline_samples:  # the floor just before the row: the same machine state as the row
                    baseline = measure_baseline(samples=args.baseline_samples, folder=args.db_dir, gap_ms=args.gap_ms)
                    print_baseline(baseline)
                row = bench_one(
                    size,
                    samples=args.samples,
                    contended_count=max(1, round(args.contended / size)),
                    throughput_count=args.throughput,
                    contended_timeout=args.contended_timeout,
                    agent_args=[] if args.retransmit_ms is None else ["--retransmit-ms", str(args.retransmit_ms)],
                    db_dir=args.db_dir,
                    voters=voters,
                    durability=durability,
                    gap_ms=args.gap_ms,
                    lazy_held=lazy,
                    thrifty=args.thrifty,
                    progress=lambda line: print(line, flush=True),
                    tls=tls,
                )
                if baseline is not None:
                    row["baseline"] = baseline.as_json()
                    row["floor_ratio"] = {q: row["uncontended_ms"][q] / baseline.floor_ms for q in ("p50", "p99")}
                rows.append(row)
    print_table(rows)
    checks = targets(rows)
    report(checks)
    if any(r["contended_overlaps"] for r in rows):
        print("SAFETY VIOLATION: overlapping holds of the shared area", file=sys.stderr)
    if args.json is not None:
        rows_out = [{**r, "targets": targets_json(row_targets(r))} for r in rows]
        args.json.write_text(json.dumps(_no_nan(rows_out), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 1 if any(r["contended_overlaps"] for r in rows) else exit_status(checks, args.check)


#: The uncontended latency goal (issue 5, docs/performance.md): p50 ≤ 2 ms and p99 ≤ 10 ms.
TARGET_P50_MS, TARGET_P99_MS = 2.0, 10.0
#: The same goal as a ratio to the floor measured in the run (issue 14): p50 ≤ 2× and p99 ≤ 5× (round trip + commit).
FLOOR_P50_RATIO, FLOOR_P99_RATIO = 2.0, 5.0


def targets(rows: Sequence[dict[str, Any]]) -> list[Target]:
    """Every row's targets (`row_targets`)."""
    return [t for r in rows for t in row_targets(r)]


def row_targets(r: dict[str, Any]) -> list[Target]:
    """One row's targets: the uncontended latency goal, messages per acquisition within the protocol's bound (flat
    in N: 2(N − 1) with every agent a voter, 2K with a committee of K), every contended acquisition granted and no
    overlap."""
    voters = "all voters" if r["committee"] is None else f"{r['voters']} voters"
    what = (f"{r['agents']} agents, {voters}, {r['durability']}{', lazy held' if r['lazy_held'] else ''}"
            f"{', thrifty' if r['thrifty'] else ''}")
    p50, p99 = r["uncontended_ms"]["p50"], r["uncontended_ms"]["p99"]
    per = r["messages_per_acquire"]
    floor = []
    if "floor_ratio" in r:
        for q, bound in (("p50", FLOOR_P50_RATIO), ("p99", FLOOR_P99_RATIO)):
            ratio = r["floor_ratio"][q]
            floor.append(Target(f"{what}: uncontended {q} ≤ {bound:g}× the floor ({r['baseline']['floor_ms']:.2f} ms)",
                                "not measured" if ratio != ratio else f"{ratio:.2f}×", _at_most(ratio, bound)))
    return [*floor,
        Target(f"{what}: uncontended p50 ≤ {TARGET_P50_MS:g} ms", _ms(p50), _at_most(p50, TARGET_P50_MS)),
        Target(f"{what}: uncontended p99 ≤ {TARGET_P99_MS:g} ms", _ms(p99), _at_most(p99, TARGET_P99_MS)),
        Target(f"{what}: messages per acquisition ≤ {r['message_bound']}", f"{per:.1f}",
               _at_most(per, r["message_bound"] + 1e-9)),
        Target(f"{what}: contended acquisitions all granted, no overlap",
               f"{r['contended_ms']['n']} granted, {r['contended_overlaps']} overlaps"
               + (f", {r['contended_error']}" if r["contended_error"] else ""),
               not r["contended_overlaps"] and not r["contended_error"]),
    ]


def _at_most(value: float | None, bound: float) -> bool:
    return value is not None and value == value and value <= bound  # NaN: not measured, not met


def _ms(value: float | None) -> str:
    return "not measured" if value is None or value != value else f"{value:.2f} ms"
