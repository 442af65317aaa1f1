"""`minifab sim`: the JSON contract and one-line refusals (exit 2) for bad scenarios."""

import json

import pytest

from minifab.agents.cli import main

GOOD = """
[region]
polygon = [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]
theta = [-0.02, 0.02]
goal = [0.0, 0.0, 0.0]
[start]
x = [0.05, 0.06, 0.01]
v = [0.3, 0.5, -0.1]
[run]
duration = 0.8
control_period = 0.0002
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_sim_json_contract(tmp_path, capsys):
    out = tmp_path / "out.json"
    assert main(["sim", write(tmp_path, GOOD), "--json", str(out), "--plot", str(tmp_path / "p.png")]) == 0
    report = json.loads(out.read_text())
    for key in ("modes", "switches", "settled_at", "max_upsilon", "max_velocity_norm", "min_boundary_margin",
                "final", "certificate"):
        assert key in report
    assert report["modes"] == ["s", "j", "vw", "v"]  # Σδ > HANDOVER_DELTA at the start: Φ_S first (join_accepts)
    assert report["switches"][0] == [0.0, "s"]
    assert report["settled_at"] is not None and report["settled_at"] < 0.8
    assert report["max_upsilon"] <= 1.0 + 1e-9
    assert report["max_velocity_norm"] < 1.0
    assert report["min_boundary_margin"] >= 0.0
    assert set(report["final"]) == {"x", "v"}
    cert = report["certificate"]
    assert {"vstar", "eps_v", "eps_w", "checks"} <= set(cert)
    assert all(check["passed"] for check in cert["checks"])
    assert (tmp_path / "p.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD.replace("[run]", "[run\n"), "TOML syntax error.*line"),
        (GOOD.replace("duration = 0.8", "duration = 0.8\nspeed = 3"), r"\[run\].*unknown key.*'speed'"),
        (GOOD.replace("[[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]",
                      "[[0, 0], [1, 0], [0.2, 0.2], [0, 1]]"), "not convex"),
        (GOOD.replace("x = [0.05, 0.06, 0.01]", "x = [0.3, 0.0, 0.0]"), r"\[start\]\.x.*outside"),
        (GOOD.replace("v = [0.3, 0.5, -0.1]", "v = [0.0, 0.9, 0.0]").replace("x = [0.05, 0.06, 0.01]",
                                                                         "x = [0.0, 0.095, 0.0]"),
         "outside every controller"),
        (GOOD.replace("goal = [0.0, 0.0, 0.0]", "goal = [0.5, 0.0, 0.0]"), "cannot be certified.*goal"),
        (GOOD.replace("theta = [-0.02, 0.02]", "theta = [-0.02]"), r"theta.*list of 2"),
        (GOOD + "\n[controller]\nk = -1\n", r"\[controller\]\.k.*> 0"),
    ],
)
def test_sim_refusals(tmp_path, capsys, text, message):
    path = write(tmp_path, text)
    assert main(["sim", path]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert path in err
    import re

    assert re.search(message, err), err


def test_missing_file(tmp_path, capsys):
    assert main(["sim", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err
