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


def test_bench_fleet_plots_missions_per_minute_with_earlier_runs(tmp_path):
    """`--plot` draws this run beside the `--plot-with` results; the points are the means where there are several
    seeds; `cycles_avoided` is in every row."""
    from PIL import Image

    from minifab.agents.fleet.throughput_plot import throughput_points

    first, second, png = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "fleet.png"
    args = ["bench", "fleet", "--layout", "l-corridor", "--sizes", "1", "--sim-seconds", "5", "--no-realtime"]
    assert main([*args, "--seeds", "2", "--json", str(first)]) in (0, None)
    assert main([*args, "--avoid-cycles", "--json", str(second), "--plot", str(png), "--plot-with", str(first)]) \
        in (0, None)
    earlier, this = json.loads(first.read_text()), json.loads(second.read_text())
    assert this["avoid_cycles"] is True and all("cycles_avoided" in r for r in this["virtual_time"])
    mean = earlier["means"][0]
    assert throughput_points(earlier) == [(1, mean["throughput_per_min"], mean["no_contention_per_min"])]
    assert Image.open(png).size[0] > 300


def test_bench_fleet_plot_with_refuses_what_is_not_a_bench_result(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"rows": []}')
    status = main(["bench", "fleet", "--layout", "l-corridor", "--sizes", "1", "--sim-seconds", "1", "--no-realtime",
                   "--plot", str(tmp_path / "x.png"), "--plot-with", str(bad)])
    assert status == 2
    assert "bad.json: no 'virtual_time' rows" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
