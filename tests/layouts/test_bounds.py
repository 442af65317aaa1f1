"""The physical bounds of layout and scenario files (docs/layout-format.md and docs/scenario-format.md, "Bounds"),
each with its exact message, and the safe reading of files (bytes that are not UTF-8, huge integers, directories)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from minifab.control.errors import ControlError
from minifab.control.motors import SKEW_ZERO
from minifab.control.plant import PlantConfig, derated_envelope
from minifab.layouts.errors import LayoutError
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout, parse_layout
from minifab.layouts.scenario import bundled_scenarios, load_scenario
from minifab.layouts.validation import finite, read_toml_file, shown, theta_problem

SCENARIO = bundled_scenarios()["example"].read_text(encoding="utf-8")


def only(problems_of, text: str) -> str:
    """The single problem of a layout text, without the file's name."""
    problems = problems_of(text)
    assert len(problems) == 1, problems
    return problems[0].split(": ", 1)[1]


def scenario_error(tmp_path: Path, text: str) -> str:
    """The error of loading a scenario text, without the file's name."""
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(LayoutError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    return message[len(str(path)):]


# --- layouts ------------------------------------------------------------------------------------------------------
def test_courier_theta_must_keep_motor_force(problems_of, base_text):
    text = base_text.replace("theta = [-0.01, 0.01]", "theta = [-16.0, 16.0]")
    assert only(problems_of, text) == (
        "[courier] theta: range [-16.0, 16.0] must lie strictly inside ±0.0314159 rad (±1.8°), where the motors' "
        "force drops to zero (skew derating, §2)")


def test_theta_bound_agrees_with_the_plant_derating():
    inside = (-0.999 * SKEW_ZERO, 0.999 * SKEW_ZERO)
    assert theta_problem(inside) is None
    derated_envelope(PlantConfig(), inside)  # motor force left: the plant certifies it too
    for edge in ((-SKEW_ZERO, 0.0), (0.0, SKEW_ZERO)):
        assert theta_problem(edge) is not None
        with pytest.raises(ControlError, match="no force"):
            derated_envelope(PlantConfig(), edge)


def test_tile_coordinates_within_the_platen_extent(problems_of, base_text):
    text = base_text.replace("[0.6, 0.0, 1.2, 0.3]]", "[-1e308, 0.0, 1.2, 0.3]]")
    problems = [p.split(": ", 1)[1] for p in problems_of(text)]  # the areas on the refused tile are then off it
    assert problems[0] == (
        "[platen] tiles[1]: must lie within ±1000 m of the origin (the platen extent), got [-1e+308, 0.0, 1.2, 0.3]")


def test_polygon_and_pose_within_the_platen_extent(problems_of, base_text):
    text = base_text.replace("[1.2, 0.3], [0.5, 0.3]]", "[1.2, 1e12], [0.5, 0.3]]")
    problems = [p.split(": ", 1)[1] for p in problems_of(text)]
    assert "area 'B' polygon: vertices must lie within ±1000 m of the origin (the platen extent)" in problems
    text = base_text.replace("pose = [0.1, 0.15, 0.0]", "pose = [1e300, 0.15, 0.0]")
    assert only(problems_of, text) == (
        "station 's1' pose: x, y must lie within ±1000 m of the origin (the platen extent)")


def test_footprint_and_dwell_bounds(problems_of, base_text):
    text = base_text.replace("footprint = [0.12, 0.12]", "footprint = [0.12, 50.0]")
    assert only(problems_of, text) == "[courier] footprint: sides must be at most 10 m, got [0.12, 50.0]"
    text = base_text.replace("dwell = 1.5", "dwell = 1e9")
    assert only(problems_of, text) == "station 's2' dwell: must be a number of seconds ≥ 0 and ≤ 3600, got 1000000000.0"


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("[controller]\nalpha = [1e22, 0.02, 0.01]",
         "[controller].alpha[0]: must lie in (0, 10] (m, m, rad), got 1e+22"),
        ("[controller]\nk = 1e6", "[controller].k: must lie in (0, 100000] (1/s), got 1000000.0"),
        ("[controller]\nvstar = [1.0, 1.0, 500.0]",
         "[controller].vstar[2]: must lie in (0, 100] (m/s, m/s, rad/s), got 500.0"),
        ("[controller]\neps_s = 2.0", "[controller].eps_s: must lie in (0, 1] (s), got 2.0"),
    ],
)
def test_controller_ranges_in_layouts(problems_of, base_text, table, message):
    problems = problems_of(base_text + table + "\n")
    assert len(problems) == 1 and problems[0].endswith(message), problems


def test_velocity_norm_and_faces_ranges(problems_of, base_text):
    text = base_text.replace("theta = [-0.01, 0.01]", "theta = [-0.01, 0.01]\nvelocity_norm = [1.0, 1e7, 4.0]")
    assert problems_of(text)[0].endswith(
        "[courier].velocity_norm[1]: must lie in (0, 1e+06] (s²/m², s²/m², s²/rad²), got 10000000.0")
    faces = ", ".join(["[0.027, 0.0, 0.0]"] * 11 + ["[0.0, 0.0, 1e9]"])
    text = base_text.replace("theta = [-0.01, 0.01]", f"theta = [-0.01, 0.01]\nfaces = [{faces}]")
    assert problems_of(text)[0].endswith(
        "[courier].faces[11][2]: must lie in [-1e+06, 1e+06] (s²/m, s²/rad), got 1000000000.0")


def test_area_id_array_is_a_problem_not_a_type_error(problems_of, base_text):
    problems = [p.split(": ", 1)[1] for p in problems_of(base_text.replace('id = "A"', "id = [1, 2]"))]
    assert problems == ["area #1: 'id' must be a non-empty string, got [1, 2]", "station 's1' area: unknown area 'A'"]


def test_huge_integer_is_not_a_number(problems_of, base_text):
    text = base_text.replace("dwell = 1.5", f"dwell = {10**400}")
    problem = only(problems_of, text)
    assert problem.startswith("station 's2' dwell: must be a number of seconds ≥ 0 and ≤ 3600, got 1000"), problem
    assert not finite(10**400) and not finite(True) and not finite(math.nan) and finite(10**300)


def test_bundled_and_generated_layouts_are_within_bounds():
    for name in ("l-corridor", "grid", "minifactory"):
        load_layout(bundled_layout(name), certify_goals=False)
    parse_layout(grid_toml(6, 7), "grid-6x7", certify_goals=False)


# --- scenarios ----------------------------------------------------------------------------------------------------
def test_scenario_run_bounded_unless_allowed(tmp_path):
    assert scenario_error(tmp_path, SCENARIO.replace("duration = 1.5", "duration = 4999.0")) == (
        " [run].duration: 4999 s exceeds 3600 s (set [run] allow_long = true for a longer run)")
    allowed = tmp_path / "long.toml"
    allowed.write_text(SCENARIO.replace("duration = 1.5", "duration = 4999.0\nallow_long = true"), encoding="utf-8")
    assert load_scenario(allowed).duration == 4999.0
    assert scenario_error(tmp_path, SCENARIO.replace("duration = 1.5", "duration = 1.5\nallow_long = 1")) == (
        " [run].allow_long: must be true or false, got 1")


def test_scenario_theta_within_the_motor_range(tmp_path):
    assert scenario_error(tmp_path, SCENARIO.replace("theta = [-0.02, 0.02]", "theta = [-16.0, 16.0]")) == (
        " [region].theta: range [-16.0, 16.0] must lie strictly inside ±0.0314159 rad (±1.8°), where the motors' "
        "force drops to zero (skew derating, §2)")
    plant = SCENARIO + "\n[plant]\nskew_zero_deg = 1.0\n"  # the [plant]'s own θ₀ (0.01745 rad < 0.02)
    assert scenario_error(tmp_path, plant).startswith(" [region].theta: range [-0.02, 0.02] must lie strictly "
                                                       "inside ±0.0174533 rad (±1°)")


def test_scenario_coordinates_and_speeds_bounded(tmp_path):
    text = SCENARIO.replace("[-0.1, -0.1], [0.1, -0.1]", "[-1e308, -0.1], [0.1, -0.1]")
    assert scenario_error(tmp_path, text) == (
        " [region].polygon[0]: x, y must lie within ±1000 m of the origin (the platen extent), got [-1e+308, -0.1]")
    assert scenario_error(tmp_path, SCENARIO.replace("goal = [0.0, 0.0, 0.0]", "goal = [5000.0, 0.0, 0.0]")) == (
        " [region].goal: x, y must lie within ±1000 m of the origin (the platen extent), got [5000.0, 0.0, 0.0]")
    assert scenario_error(tmp_path, SCENARIO.replace("v = [0.3, 0.5, -0.1]", "v = [0.3, 0.5, 1e300]")) == (
        " [start].v: each component must be at most 100 (m/s, m/s, rad/s) in magnitude, got [0.3, 0.5, 1e+300]")


def test_scenario_alpha_range(tmp_path):
    text = SCENARIO.replace("alpha = [0.05, 0.02, 0.01]", "alpha = [1e22, 0.02, 0.01]")
    assert scenario_error(tmp_path, text) == " [controller].alpha[0]: must lie in (0, 10] (m, m, rad), got 1e+22"


# --- reading ------------------------------------------------------------------------------------------------------
def test_non_utf8_bytes_name_line_and_column(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "ok"\ndescription = "caf\xe9"\n')
    with pytest.raises(LayoutError) as info:
        read_toml_file(path, "layout")
    assert str(info.value) == f"{path}: line 2, column 19: layout file is not UTF-8 text (byte 0xe9)"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"x = " + b"1" * 5000, "layout file holds a value that cannot be read: Exceeds the limit"),
        (b"x = " + b"[" * 5000, "layout file nests arrays or tables too deeply"),
        (b"x = [1,", "TOML syntax error: "),
    ],
)
def test_unreadable_toml(tmp_path, data, message):
    path = tmp_path / "x.toml"
    path.write_bytes(data)
    with pytest.raises(LayoutError) as info:
        read_toml_file(path, "layout")
    assert str(info.value).startswith(f"{path}: {message}"), str(info.value)


def test_directory_and_missing_file(tmp_path):
    with pytest.raises(LayoutError) as info:
        read_toml_file(tmp_path, "scenario")
    assert str(info.value) == f"{tmp_path}: cannot read scenario file: it is a directory"
    with pytest.raises(LayoutError) as info:
        read_toml_file(tmp_path / "none.toml", "scenario")
    assert str(info.value) == f"{tmp_path / 'none.toml'}: cannot read scenario file: No such file or directory"


def test_shown_cuts_long_values():
    assert shown("x" * 200) == "'" + "x" * 58 + "…" and shown([1, 2]) == "[1, 2]"


def test_unreadable_file(tmp_path, monkeypatch):
    path = tmp_path / "secret.toml"
    path.write_text('name = "x"\n', encoding="utf-8")

    def refuse(self, *args, **kwargs):  # as for a file of mode 000 (the tests run as root, who reads anything)
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", refuse)
    with pytest.raises(LayoutError) as info:
        load_layout(path)
    assert str(info.value) == f"{path}: cannot read layout file: Permission denied"


def test_file_size_bound(tmp_path, monkeypatch):
    from minifab.layouts import validation

    path = tmp_path / "big.toml"
    path.write_text('name = "a long name"\n', encoding="utf-8")
    monkeypatch.setattr(validation, "MAX_FILE_BYTES", 10)  # the real bound is 32 MiB
    with pytest.raises(LayoutError) as info:
        load_scenario(path)
    assert str(info.value) == f"{path}: scenario file larger than 10 bytes"
