from __future__ import annotations

import json

from minifab.agents.cli import main


def test_soak_protocol_prints_and_writes_json(tmp_path, capsys) -> None:
    out = tmp_path / "soak.json"
    assert main(["soak", "protocol", "--seeds", "10", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "safety violations: 0" in printed and "worst" in printed
    report = json.loads(out.read_text())
    assert report["seeds"] == 10 and report["violations"] == 0 and report["liveness_failures"] == 0
    assert report["worst_time_to_grant_s"] >= report["median_time_to_grant_s"] > 0
    assert [row["messages_per_acquire"] for row in report["uncontended"]] == [4, 8, 18, 10, 10]
    shapes = [(row["agents"], row["voters"]) for row in report["uncontended"]]
    assert shapes == [(3, 3), (5, 5), (10, 10), (10, 5), (30, 5)]
    assert all(row["messages_per_acquire"] <= row["bound"] for row in report["uncontended"])
    assert sum(p["seeds"] for p in report["per_profile"].values()) == 10


def test_soak_rejects_bad_input(tmp_path, capsys) -> None:
    assert main(["soak", "protocol", "--seeds", "0"]) == 2
    assert "--seeds 0" in capsys.readouterr().err
    assert main(["soak", "protocol", "--seeds", "1", "--json", str(tmp_path / "no" / "such" / "dir.json")]) == 2
