"""`minifab bench realtime` on one real agent for a short window: it prints the same-run baseline (a bare 1 kHz loop)
and where a period goes, and writes both to its JSON. Pass or fail depends on the machine's load, so only the
report's shape and its arithmetic are asserted (the real-time figures are benchmarks, docs/performance.md)."""

import json

from minifab.agents.cli import main


def test_bench_realtime_reports_the_baseline_and_the_period_budget(tmp_path, capsys):
    out = tmp_path / "rt.json"
    status = main(["bench", "realtime", "--sizes", "1", "--modes", "process", "--seconds", "2", "--json", str(out)])
    assert status == 0  # without --check a FAIL is reported, not an error
    text = capsys.readouterr().out
    assert "baseline, a bare 1 kHz loop" in text and "per courier and 1 ms period: control" in text
    result = json.loads(out.read_text())
    run = result["modes"]["process"]
    bare = run["bare_loop"]
    assert bare["periods"] >= 3000 and 0 <= bare["overruns"] <= bare["periods"]
    row = run["rows"][0]
    assert row["agents"] == 1 and row["audit"]["clean"]
    budget = row["period_budget"]
    spent = budget["us_per_courier_period"]
    assert set(spent) == {"control", "asyncio", "zenoh"} and spent["control"] > 0  # a 1 kHz loop costs CPU
    assert budget["total_us"] == round(sum(spent.values()), 1)
    assert any("bare 1 kHz loop" in t["goal"] for t in result["targets"])
