"""The `[plant]` scenario table and `minifab sim` on the plant."""

import json
import math

import pytest

from minifab.agents.cli import main
from minifab.control.plant import PlantConfig
from minifab.layouts.errors import LayoutError
from minifab.layouts.plant_table import parse_plant
from minifab.layouts.scenario import load_scenario

BASE = """
[region]
polygon = [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]
theta = [-0.02, 0.02]
goal = [0.0, 0.0, 0.0]
[start]
x = [0.05, 0.06, 0.01]
v = [0.3, 0.5, -0.1]
[run]
duration = 0.8
control_period = 0.001
"""


def test_defaults_and_values():
    assert parse_plant({}, "f [plant]") == PlantConfig()
    p = parse_plant({"motor_force": [25, 25, 20, 20], "motor_offset": 0.06, "derating": "sinc", "skew_zero_deg": 2.0,
                     "noise": 0.0, "pulse_count": 2, "disturbance_force": 1.5, "pulse_window": [0.1, 0.3],
                     "seed": 9, "rotate": False}, "f [plant]")
    assert p.geometry.force_limits == (25.0, 25.0, 20.0, 20.0) and p.geometry.offsets == (0.06, 0.06)
    assert p.derating.law == "sinc" and p.derating.zero_angle == pytest.approx(math.radians(2.0))
    assert p.sensor.noise == 0.0 and p.disturbance.count == 2 and p.disturbance.window == (0.1, 0.3)
    assert p.seed == 9 and p.rotate is False


@pytest.mark.parametrize(("table", "key"), [
    ({"mass": -1}, "[plant].mass"),
    ({"derating": "tan"}, "[plant].derating"),
    ({"motor_offset": [0.05]}, "[plant].motor_offset"),
    ({"pulse_count": -2}, "[plant].pulse_count"),
    ({"pulse_window": [0.3, 0.1]}, "[plant].pulse_window"),
    ({"rotate": "yes"}, "[plant].rotate"),
    ({"noise": -1e-7}, "[plant].noise"),
    ({"bogus": 1}, "unknown key"),
])
def test_errors_name_file_key_and_rule(table, key):
    with pytest.raises(LayoutError, match=key.replace("[", r"\[").replace("]", r"\]")) as info:
        parse_plant(table, "s.toml [plant]")
    assert "s.toml" in str(info.value)


def test_scenario_hook(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE)
    assert load_scenario(path).plant is None
    path.write_text(BASE + "\n[plant]\n")
    assert load_scenario(path).plant == PlantConfig()


def test_sim_runs_the_plant(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(BASE + "\n[plant]\ndisturbance_force = 2.0\ndisturbance_torque = 0.02\npulse_count = 3\nseed = 4\n")
    out = tmp_path / "o.json"
    assert main(["sim", str(path), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["modes"][0] == "s" and report["modes"][-1] == "v"  # Σδ > HANDOVER_DELTA: Φ_S first (join_accepts)
    assert report["min_boundary_margin"] > 0
    plant = report["plant"]
    assert plant["motor_saturations"] == 0 and len(plant["pulses"]) == 3
    assert plant["settled_after_pulses"] is not None
    assert plant["margin"]["translation"] > 0 and plant["derating_factor"] == pytest.approx(0.5403, abs=1e-4)


def test_sim_refuses_a_start_inside_the_margin(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("x = [0.05, 0.06, 0.01]", "x = [0.0999, 0.0, 0.0]") + "\n[plant]\n")
    assert main(["sim", str(path)]) == 2
    assert "robustness margin" in capsys.readouterr().err
