"""`minifab soak protocol --jobs`: parallel workers give the same figures as one process."""

from __future__ import annotations

import json

from minifab.agents.cli import main


def test_soak_with_two_workers_matches_one_process(tmp_path, capsys) -> None:
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    assert main(["soak", "protocol", "--seeds", "12", "--json", str(one)]) == 0
    assert main(["soak", "protocol", "--seeds", "12", "--jobs", "2", "--json", str(two)]) == 0
    printed = capsys.readouterr().out
    assert "storage faults injected:" in printed
    first, second = json.loads(one.read_text()), json.loads(two.read_text())
    assert second["jobs"] == 2 and second["violations"] == 0 and second["liveness_failures"] == 0
    for key in ("grants", "requests", "events", "storage_faults", "per_profile", "refused"):
        assert first[key] == second[key], key


def test_soak_rejects_a_bad_number_of_workers(capsys) -> None:
    assert main(["soak", "protocol", "--seeds", "1", "--jobs", "0"]) == 2
    assert "--jobs 0" in capsys.readouterr().err
