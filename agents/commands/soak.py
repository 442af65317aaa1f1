"""`minifab soak protocol --seeds N [--json OUT]`: the seeded fault simulation of the reservation protocol, at length.

Every seed builds a small cluster (3–9 agents; in the committee families with a voter committee of 1–5) on a
simulated network that drops, duplicates, reorders and delays messages and partitions the peers, crashes and restarts
agents (and sometimes removes one for an operator force-release); the safety invariant is checked after every event
and liveness at the end. Prints the violations (must be 0) and the time-to-grant figures; exits 1 if any seed failed.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.protocol.soak import SCENARIOS, SimResult, run_seeds, scenario_for, uncontended_messages


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("soak", help="long seeded fault simulations")
    inner = parser.add_subparsers(dest="soak", metavar="WHAT", required=True)
    protocol = inner.add_parser("protocol", help="soak the reservation protocol in the seeded simulator")
    protocol.add_argument("--seeds", type=int, default=2000, help="number of seeds to run (default 2000)")
    protocol.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    protocol.add_argument(
        "--profile",
        default="mixed",
        choices=["mixed", *sorted(SCENARIOS)],
        help="scenario family; 'mixed' rotates through all of them by seed (default)",
    )
    protocol.add_argument("--json", type=Path, metavar="OUT", help="also write the figures as JSON to OUT")
    protocol.add_argument("--jobs", type=int, default=1, help="parallel worker processes (default 1)")
    protocol.set_defaults(func=run)


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _children_cpu() -> float:
    """CPU seconds of the finished worker processes."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _results(args: argparse.Namespace) -> Iterator[tuple[int, str, SimResult]]:
    """Every seed's result, in seed order (``--jobs`` worker processes, or this process alone: `run_seeds`)."""
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    scenarios = [scenario_for(args.profile, seed) for seed in seeds]
    results = run_seeds([(seed, config) for seed, (_, config) in zip(seeds, scenarios, strict=True)], args.jobs)
    for seed, (family, _), result in zip(seeds, scenarios, results, strict=True):
        yield seed, family, result


def run(args: argparse.Namespace) -> int:
    if args.jobs < 1 or args.jobs > 64:
        raise InputError(f"--jobs {args.jobs}: the number of worker processes must be 1..64")
    if args.seeds < 1:
        raise InputError(f"--seeds {args.seeds}: the number of seeds must be at least 1")
    if args.first_seed < 0:
        raise InputError(f"--first-seed {args.first_seed}: seeds are non-negative")
    # Simulated operators force-release couriers by the hundred: keep the nodes' operator warnings out of the way.
    logging.getLogger("minifab.protocol").setLevel(logging.ERROR)
    started, cpu_started = time.perf_counter(), time.process_time() + _children_cpu()
    violations = 0
    failing: list[dict[str, object]] = []
    times: list[float] = []
    grants = requests = messages = acquire_messages = deadlocks = events = lost_in_crash = 0
    refused: dict[str, int] = {}
    per_family: dict[str, dict[str, float]] = {}
    from minifab.agents.progress import progress_bar

    bar = progress_bar(args.seeds, "soak protocol", unit="seed")
    storage_faults: dict[str, int] = {}
    for done, (seed, family, result) in enumerate(_results(args), start=1):
        bar(done)
        for kind, count in result.storage_faults.items():
            storage_faults[kind] = storage_faults.get(kind, 0) + count
        stats = per_family.setdefault(family, {"seeds": 0, "violations": 0, "liveness_failures": 0, "grants": 0})
        stats["seeds"] += 1
        stats["violations"] += len(result.violations)
        stats["liveness_failures"] += bool(result.liveness)
        stats["worst_time_to_grant_s"] = max(stats.get("worst_time_to_grant_s", 0.0), *result.time_to_grant, 0.0)
        stats["grants"] += result.grants
        for kind, count in result.storage_faults.items():  # amnesia / rollback faults of this family
            stats[kind] = stats.get(kind, 0) + count
        violations += len(result.violations)
        if not result.ok:
            failing.append(
                {"seed": seed, "profile": family, "violations": result.violations[:5], "liveness": result.liveness[:5]}
            )
            print(f"seed {seed} ({family}): {(result.violations or result.liveness)[0]}", file=sys.stderr)
        times.extend(result.time_to_grant)
        grants += result.grants
        requests += result.requests
        messages += result.messages
        acquire_messages += result.acquire_messages
        deadlocks += result.deadlocks
        lost_in_crash += result.lost_in_crash
        events += result.events
        for reason, count in result.refused.items():
            refused[reason] = refused.get(reason, 0) + count
    bar.close()
    uncontended = []
    for agents, voters in ((3, None), (5, None), (10, None), (10, 5), (30, 5)):
        acquire, cycle = uncontended_messages(agents, voters=voters)
        uncontended.append(
            {
                "agents": agents,
                "voters": agents if voters is None else voters,
                "messages_per_acquire": acquire,
                "bound_2n_minus_2": 2 * (agents - 1),
                "bound": 2 * (agents - 1) if voters is None else 2 * voters,
                "messages_per_cycle": cycle,
            }
        )
    liveness_failures = sum(1 for f in failing if f["liveness"])
    report = {
        "seeds": args.seeds,
        "first_seed": args.first_seed,
        "profile": args.profile,
        "violations": violations,
        "liveness_failures": liveness_failures,
        "failing_seeds": failing,
        "requests": requests,
        "grants": grants,
        "refused": refused,
        "deadlocks_reported": deadlocks,
        "lost_in_crash": lost_in_crash,
        "storage_faults": storage_faults,
        "jobs": args.jobs,
        "worst_time_to_grant_s": max(times, default=0.0),
        "median_time_to_grant_s": statistics.median(times) if times else 0.0,
        "p99_time_to_grant_s": _percentile(times, 0.99),
        "messages_per_acquisition": acquire_messages / grants if grants else 0.0,
        "messages_per_grant_total": messages / grants if grants else 0.0,
        "uncontended": uncontended,
        "per_profile": per_family,
        "events": events,
        "elapsed_s": round(time.perf_counter() - started, 3),
        "cpu_s": round(time.process_time() + _children_cpu() - cpu_started, 3),  # with the workers' CPU
    }
    print(f"soak protocol: {args.seeds} seeds (profile {args.profile}, from seed {args.first_seed})")
    print(f"  safety violations: {violations}   liveness failures: {liveness_failures}")
    print(
        f"  time to grant (virtual s): worst {report['worst_time_to_grant_s']:.3f}, "
        f"p99 {report['p99_time_to_grant_s']:.3f}, median {report['median_time_to_grant_s']:.3f}"
    )
    print(
        f"  {grants} grants of {requests} requests; messages per acquisition under faults "
        f"{report['messages_per_acquisition']:.1f} (all messages per grant {report['messages_per_grant_total']:.1f}); "
        f"deadlocks reported {deadlocks}"
    )
    print(f"  requests lost with their crashed process before being persisted (released at restart): {lost_in_crash}")
    faults = ", ".join(f"{kind} {count}" for kind, count in sorted(storage_faults.items())) or "none"
    print(f"  storage faults injected: {faults}")
    for row in uncontended:
        bound = "2(N-1)" if row["voters"] == row["agents"] else f"2K, K = {row['voters']} voters,"
        print(
            f"  uncontended, {row['agents']} agents: {row['messages_per_acquire']:.0f} messages per acquisition "
            f"(bound {bound} = {row['bound']}), {row['messages_per_cycle']:.0f} with the release"
        )
    for family, stats in sorted(per_family.items()):
        print(
            f"  {family:>19}: {stats['seeds']:.0f} seeds, {stats['violations']:.0f} violations, "
            f"{stats['liveness_failures']:.0f} liveness failures, worst time to grant "
            f"{stats.get('worst_time_to_grant_s', 0.0):.3f} s, amnesia {stats.get('amnesia', 0):.0f}, "
            f"rollback {stats.get('rollback', 0):.0f}"
        )
    print(f"  {events} simulated events in {report['elapsed_s']:.1f} s wall, {report['cpu_s']:.1f} s CPU")
    if args.json is not None:
        try:
            args.json.write_text(json.dumps(report, indent=2) + "\n")
        except OSError as error:
            raise InputError(f"{args.json}: cannot write the JSON report: {error.strerror}") from None
    return 0 if not failing else 1
