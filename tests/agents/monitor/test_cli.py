"""`minifab audit` and `minifab replay` on synthetic recordings."""

from __future__ import annotations

import json

from PIL import Image

from minifab.agents.cli import main
from minifab.agents.recording import write_records


def test_audit_clean_run_exits_0_and_writes_the_summary(synth, write, tmp_path, capsys):
    path = write(synth.synthesise(synth.clean_scripts(), 3.0))
    out = tmp_path / "summary.json"
    assert main(["audit", str(path), "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["clean"] and summary["missions_completed"] == 2
    assert summary["acquire_latency_ms"]["p50"] is not None
    assert "clean" in capsys.readouterr().out


def test_audit_merges_the_agents_files(synth, tmp_path):
    paths = []
    for script in synth.clean_scripts():
        path = tmp_path / f"{script.courier}.jsonl"
        write_records(path, [synth.header([script.courier], source=script.courier),
                             *synth.courier_records(script, 3.0)])
        paths.append(str(path))
    out = tmp_path / "summary.json"
    assert main(["audit", *paths, "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["couriers"] == 2 and summary["missions_completed"] == 2 and summary["files"] == paths


def test_audit_violation_exits_1(synth, write, tmp_path, capsys):
    c1 = synth.Script("C1", [(0.5, 0.15, 0.15), (1.5, 0.8, 0.15)]).acquire("sw", 0.0, 0.001)
    path = write(synth.synthesise([c1], 2.0))
    assert main(["audit", str(path), "--layout", str(synth.LAYOUT)]) == 1
    assert "area_violations: 1 (first at t = " in capsys.readouterr().out


def test_audit_stuck_bound_option(synth, write):
    c1 = synth.Script("C1", [(0.0, 0.15, 0.15)]).acquire("sw", 0.0, 0.001).mission("s2", 0.1, None)
    path = write(synth.synthesise([c1], 2.0))
    assert main(["audit", str(path)]) == 0
    assert main(["audit", str(path), "--stuck-bound", "1"]) == 1


def test_audit_refuses_a_corrupt_recording_listing_every_bad_line(synth, write, capsys):
    path = write(synth.synthesise(synth.clean_scripts(), 1.0))
    lines = path.read_text().splitlines()
    lines[3] = lines[3].replace('"courier"', '"robot"')
    lines[10] = "garbage"
    path.write_text("\n".join(lines) + "\n")
    assert main(["audit", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}:4: 'courier' must be a non-empty string" in err
    assert f"{path}:11: not valid JSON" in err
    assert "2 bad line(s), recording refused" in err
    assert main(["audit", str(path), "--skip-bad-lines"]) == 1  # audited, but never "clean"
    assert f"skipped bad line: {path}:4" in capsys.readouterr().out


def test_audit_bad_input_exits_2(tmp_path, synth, write, capsys):
    assert main(["audit", str(tmp_path / "missing.jsonl")]) == 2
    assert "cannot read recording" in capsys.readouterr().err
    header = synth.header(["C1"])
    path = write([header.__class__("nowhere.toml", header.footprint, header.couriers)])
    assert main(["audit", str(path)]) == 2
    assert "give it with --layout" in capsys.readouterr().err


def test_replay_writes_an_animated_gif_and_a_plot(synth, write, tmp_path):
    path = write(synth.synthesise(synth.clean_scripts(), 3.0))
    gif, png = tmp_path / "run.gif", tmp_path / "run.png"
    assert main(["replay", str(path), "--out", str(gif), "--plot", str(png), "--fps", "5", "--speed", "2"]) == 0
    with Image.open(gif) as image:
        assert image.format == "GIF"
        assert image.n_frames == 8  # 3 s at speed 2 and 5 fps: frames at t = 0, 0.4, ..., 2.8
    with Image.open(png) as image:
        assert image.format == "PNG" and image.size[0] > 100


def test_replay_rejects_bad_options(synth, write, tmp_path, capsys):
    path = write(synth.synthesise(synth.clean_scripts(), 1.0))
    assert main(["replay", str(path), "--out", str(tmp_path / "x.gif"), "--fps", "30"]) == 2
    assert "--fps 30: must be in (0, 10]" in capsys.readouterr().err
