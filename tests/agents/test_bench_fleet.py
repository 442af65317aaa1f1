"""`minifab bench fleet`: per-run figures in its JSON (issue 16's keys) and its progress line on stderr (issue 15)."""

from __future__ import annotations

import json

from minifab.agents.cli import main


def test_bench_fleet_json_has_the_per_run_figures_and_shows_progress(tmp_path, capsys):
    out = tmp_path / "fleet.json"
    status = main(["bench", "fleet", "--layout", "l-corridor", "--sizes", "1", "--sim-seconds", "10", "--seeds", "2",
                   "--no-realtime", "--json", str(out)])
    assert status in (0, None)
    rows = json.loads(out.read_text())["virtual_time"]
    assert [r["seed"] for r in rows] == [0, 1]
    for row in rows:
        for key in ("deadlocks_detected", "deadlocks_resolved", "wait_p50_s", "wait_p99_s", "efficiency",
                    "throughput_per_min", "no_contention_per_min", "violations"):
            assert key in row, key
        assert row["violations"] == 0 and row["efficiency"] == 1.0  # one courier: the no-contention bound itself
    captured = capsys.readouterr()
    assert "bench fleet" in captured.err and "20/20" in captured.err  # the bar reached its total (sim s)
    assert "1 couriers, seed 1:" in captured.out
