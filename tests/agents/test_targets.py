"""Benchmark targets (`minifab.agents.targets`): one PASS/FAIL line per target, ``--check`` exits 1 on a failure."""

from __future__ import annotations

import io

from minifab.agents.bench.protocol import row_targets
from minifab.agents.cli import main
from minifab.agents.targets import Target, exit_status, report


def test_pass_fail_lines_and_the_check_status():
    targets = [Target("p50 ≤ 2 ms", "1.80 ms", True), Target("p99 ≤ 10 ms", "12.00 ms", False)]
    out = io.StringIO()
    report(targets, out)
    assert out.getvalue().splitlines() == ["PASS  p50 ≤ 2 ms: 1.80 ms", "FAIL  p99 ≤ 10 ms: 12.00 ms"]
    assert exit_status(targets, check=True) == 1 and exit_status(targets, check=False) == 0
    assert exit_status(targets[:1], check=True) == 0


def test_protocol_rows_are_judged_against_the_latency_and_message_goals():
    row = {"agents": 10, "committee": ["C8", "C9", "C10"], "voters": 3, "durability": "full", "lazy_held": True,
           "thrifty": True, "uncontended_ms": {"p50": 1.8, "p99": float("nan")}, "messages_per_acquire": 6.0,
           "message_bound": 6, "contended_ms": {"n": 60}, "contended_overlaps": 0, "contended_error": None}
    assert [t.met for t in row_targets(row)] == [True, False, True, True]  # NaN p99: not measured, not met
    assert row_targets(row)[1].measured == "not measured"


def test_bench_route_prints_its_targets_and_checks_them(capsys):
    assert main(["bench", "route", "--check"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith(("PASS", "FAIL"))]
    assert len(lines) == 3 and all(line.startswith("PASS") for line in lines)
