"""`minifab bench protocol`: the floor (raw Zenoh round trip between two processes + one durable commit) measured
in the same run, every uncontended latency as a ratio to it, and its targets (issue 14). Real processes on
127.0.0.1 with multicast scouting off."""

from __future__ import annotations

import json
import math

from minifab.agents.bench.protocol import FLOOR_P50_RATIO, row_targets
from minifab.agents.cli import main
from minifab.agents.runtime.baselines import measure_baseline, quantiles


def test_quantiles_are_nearest_rank():
    q = quantiles([float(v) for v in range(1, 101)])
    assert (q.p50, q.p99, q.n) == (50.0, 100.0, 100)  # the same ranks as every other bench percentile
    assert math.isnan(quantiles([]).p50)


def test_floor_is_a_real_round_trip_and_a_real_commit(tmp_path):
    baseline = measure_baseline(samples=30, folder=tmp_path, gap_ms=1.0)
    for part in (baseline.round_trip_ms, baseline.commit_ms):
        assert part.n == 30 and 0 < part.p50 <= part.p99
    assert baseline.floor_ms == baseline.round_trip_ms.p50 + baseline.commit_ms.p50
    assert list(tmp_path.iterdir()) == []  # the commit's scratch database is gone


def test_bench_protocol_reports_latencies_as_ratios_to_the_floor(tmp_path, capsys):
    out = tmp_path / "protocol.json"
    status = main(["bench", "protocol", "--agents", "2", "--voters", "0", "--samples", "10", "--contended", "2",
                   "--throughput", "2", "--baseline-samples", "20", "--json", str(out)])
    assert status in (0, 1, None)  # 1: a latency target missed on this machine; the figures are what is tested
    (row,) = json.loads(out.read_text())
    floor = row["baseline"]["floor_ms"]
    assert floor > 0 and row["baseline"]["gap_ms"] == 5.0  # measured with the probers' own pause
    assert math.isclose(row["floor_ratio"]["p50"], row["uncontended_ms"]["p50"] / floor)
    assert math.isclose(row["floor_ratio"]["p99"], row["uncontended_ms"]["p99"] / floor)
    goals = [t["goal"] for t in row["targets"]]
    assert any(f"p50 ≤ {FLOOR_P50_RATIO:g}× the floor" in g for g in goals)
    text = capsys.readouterr().out
    assert "  floor (same run, 5 ms idle before each sample): raw Zenoh round trip" in text
    assert "p50/fl" in text
    assert row["contended_overlaps"] == 0


def test_rows_without_a_floor_keep_the_absolute_targets_only():
    row = {"committee": None, "agents": 3, "voters": 3, "durability": "full", "lazy_held": False, "thrifty": False,
           "uncontended_ms": {"p50": 1.0, "p99": 2.0}, "messages_per_acquire": 4.0, "message_bound": 4,
           "contended_ms": {"n": 3}, "contended_overlaps": 0, "contended_error": None}
    goals = [t.goal for t in row_targets(row)]
    assert len(goals) == 4 and not any("floor" in g for g in goals)
