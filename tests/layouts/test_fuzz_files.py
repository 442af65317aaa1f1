"""Fuzz tests of the layout and scenario loaders: any bytes, and valid files mutated line by line and byte by byte.

The invariant (issue 13, "Files"): loading either returns a valid value or raises `LayoutError` whose every problem
is one line naming the file — never any other exception. Mutations: delete, duplicate and swap lines, replace a
value by a random TOML value of another type, flip bytes, truncate. Deterministic (`derandomize=True`) and bounded.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.agents.cli import main
from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.layouts.scenario import bundled_scenarios, load_scenario

#: Examples per fuzz test; ``MINIFAB_FUZZ_EXAMPLES=3000`` runs a long hunt (the default keeps the suite fast).
EXAMPLES = int(os.environ.get("MINIFAB_FUZZ_EXAMPLES", "150"))
FUZZ = settings(derandomize=True, max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

LAYOUT = (Path(__file__).parent / "conftest.py").read_text(encoding="utf-8").split('BASE = """', 1)[1].split('"""')[0]
CORRIDOR = bundled_layout("l-corridor").read_text(encoding="utf-8")
SCENARIO = bundled_scenarios()["example"].read_text(encoding="utf-8")
#: A scenario with every table, [plant] included.
PLANT_SCENARIO = SCENARIO + """
[plant]
motor_force = [25, 25, 20, 20]
derating = "sinc"
skew_zero_deg = 2.0
noise = 0.0
pulse_count = 2
pulse_window = [0.1, 0.3]
seed = 9
rotate = false
"""


# --- TOML values of any type ----------------------------------------------------------------------------------------
def _render(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(map(_render, value)) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_render(v)}" for k, v in value.items()) + "}"
    return str(value)  # a date or time, already TOML


SCALARS = st.one_of(
    st.integers(),
    st.sampled_from([0, -1, 10**400, -(10**308), 2**63 - 1]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e22, 16.0, 4999.0, 5e-324]),
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from(["1979-05-27T07:32:00Z", "1979-05-27", "07:32:00"]),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text("abxyz", min_size=1, max_size=3), inner, max_size=3)),
    max_leaves=8,
).map(_render)
DEEP = st.integers(1, 3000).map(lambda depth: "x = " + "[" * depth + "]" * depth)


# --- mutations of a valid file --------------------------------------------------------------------------------------
@st.composite
def mutated(draw, text: str) -> bytes:
    """`text` after 1-3 random mutations."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "duplicate", "swap", "value", "value", "value", "flip", "truncate"]))
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif kind == "value":
            assigned = [k for k, line in enumerate(lines) if " = " in line]
            k = draw(st.sampled_from(assigned)) if assigned else i
            key = lines[k].split(" = ", 1)[0]
            lines[k] = f"{key} = {draw(VALUES)}"
        elif kind == "truncate":
            cut = draw(st.integers(0, len(lines[i])))
            lines = [*lines[:i], lines[i][:cut]]
    data = bytearray("\n".join(lines).encode("utf-8"))
    if data and draw(st.integers(0, 3)) == 0:  # flip a byte, often into invalid UTF-8
        at = draw(st.integers(0, len(data) - 1))
        data[at] = draw(st.sampled_from([0x00, 0x80, 0xC3, 0xFF, 0x5B, 0x22, data[at] ^ 0x20]))
    return bytes(data)


def _check(load, path: Path) -> None:
    """`load(path)` returns, or raises a LayoutError whose problems are single lines naming the file."""
    try:
        load(path)
    except LayoutError as error:
        assert str(path) in str(error), str(error)
        for problem in error.problems:
            assert str(path) in problem and "\n" not in problem, problem


def _layout(path: Path) -> None:
    load_layout(path, certify_goals=False)


@pytest.fixture
def target(tmp_path: Path):
    """target(data) -> the path of a file holding those bytes (the same path, rewritten)."""
    path = tmp_path / "fuzzed.toml"

    def _write(data: bytes) -> Path:
        path.write_bytes(data)
        return path

    return _write


@FUZZ
@given(data=st.binary(max_size=300))
def test_layout_loader_on_arbitrary_bytes(target, data):
    _check(_layout, target(data))
    _check(load_scenario, target(data))


@FUZZ
@given(data=st.one_of(mutated(LAYOUT), mutated(CORRIDOR)))
def test_layout_loader_on_mutated_layouts(target, data):
    _check(_layout, target(data))


@settings(FUZZ, max_examples=max(40, EXAMPLES // 4))
@given(data=mutated(CORRIDOR))
def test_layout_loader_with_certification_on_mutated_layouts(target, data):
    _check(load_layout, target(data))


@FUZZ
@given(data=st.one_of(mutated(SCENARIO), mutated(PLANT_SCENARIO)))
def test_scenario_loader_on_mutated_scenarios(target, data):
    _check(load_scenario, target(data))


@settings(FUZZ, max_examples=max(30, EXAMPLES // 5))
@given(text=DEEP)
def test_deep_nesting_is_refused_or_read(target, text):
    _check(_layout, target(text.encode()))
    _check(load_scenario, target(text.encode()))


@pytest.mark.parametrize("load", [_layout, load_scenario], ids=["layout", "scenario"])
def test_missing_directory_and_unreadable_files(tmp_path, load):
    _check(load, tmp_path / "none.toml")
    _check(load, tmp_path)
    with pytest.raises(LayoutError, match="it is a directory"):
        load(tmp_path)


@pytest.mark.parametrize(
    ("command", "text", "rule"),
    [
        (["layout", "check"], LAYOUT.replace('id = "A"', "id = [1, 2]"), "'id' must be a non-empty string"),
        (["layout", "check"], LAYOUT.replace("0.7, 0.3", "0.7, -1e308"), "platen extent"),
        (["layout", "check"], LAYOUT.replace("theta = [-0.01, 0.01]", "theta = [-16.0, 16.0]"), "strictly inside"),
        (["layout", "check"], LAYOUT + "[controller]\nalpha = [1e22, 0.02, 0.01]\n", "must lie in (0, 10]"),
        (["sim"], SCENARIO.replace("duration = 1.5", "duration = 4999.0"), "exceeds 3600 s"),
        (["sim"], SCENARIO.replace("goal = [0.0, 0.0, 0.0]", "goal = [[0.0], 0.0, 0.0]"), "[region].goal[0]"),
    ],
    ids=["id-array", "coordinate-1e308", "theta-16rad", "alpha-1e22", "run-4999s", "goal-nested"],
)
def test_cli_refuses_mutated_files_naming_file_and_rule(tmp_path, capsys, command, text, rule):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    assert main([*command, str(path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()  # a layout lists every problem, one line each
    assert all(line.startswith(f"minifab {command[0]}: error: {path}") for line in lines), lines
    assert rule in lines[0] and "Traceback" not in "".join(lines), lines


@pytest.mark.parametrize("command", [
    pytest.param(["layout", "check", "{}"], id="layout-check"),
    pytest.param(["agent", "--layout", "{}", "--id", "C1", "--db", "{db}"], id="agent"),
    pytest.param(["layout", "show", "{}", "--out", "x.png"], id="layout-show"),
    pytest.param(["sim", "{}"], id="sim"),
    pytest.param(["certify", "{}"], id="certify"),
    pytest.param(["route", "{}", "--from", "a", "--to", "b"], id="route"),
    pytest.param(["sim-route", "{}", "--from", "a", "--to", "b"], id="sim-route"),
    pytest.param(["simulate-fleet", "{}", "--couriers", "1", "--sim-seconds", "1"], id="simulate-fleet"),
])
@pytest.mark.parametrize("data", [b"\xff\xfe\x00garbage", b"name = \"\xc3\x28\"\n", b"x = " + b"[" * 5000],
                         ids=["binary", "latin1", "deep"])
def test_cli_refuses_binary_files(tmp_path, capsys, command, data):
    path = tmp_path / "bin.toml"
    path.write_bytes(data)
    db = tmp_path / "C1.db"
    argv = [{"{}": str(path), "{db}": str(db)}.get(word, word) for word in command]
    assert main(argv) == 2
    assert not db.exists()  # refused before anything is opened
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"minifab {command[0]}: error: {path}"), lines
