"""Every validation rule of a layout file, each with a broken file; all problems are reported at once."""

from __future__ import annotations

import pytest

from minifab.agents.cli import main
from minifab.layouts.loader import load_layout


def one(problems: list[str], *needles: str) -> str:
    """The single problem mentioning every needle."""
    hits = [p for p in problems if all(n in p for n in needles)]
    assert len(hits) == 1, (needles, problems)
    return hits[0]


def test_base_layout_is_valid(write, base_text):
    layout = load_layout(write(base_text))
    assert [a.id for a in layout.areas] == ["A", "B"]
    assert {(t.source, t.target) for t in layout.transitions} == {("A", "B"), ("B", "A")}
    assert layout.station("s2").dwell == 1.5


def test_toml_syntax_error_names_the_line(problems_of, base_text):
    text = base_text.replace('id = "B"', 'id = "B', 1)
    problem = one(problems_of(text), "TOML syntax")
    line = base_text.splitlines().index('id = "B"') + 1
    assert f"line {line}" in problem


@pytest.mark.parametrize(
    ("old", "new", "place"),
    [
        ('name = "two"', 'name = "two"\ncolour = "red"', "top level"),
        ('[platen]\n', '[platen]\nmaterial = "steel"\n', "[platen]"),
        ('theta = [-0.01, 0.01]\n[[area]]', 'theta = [-0.01, 0.01]\nmass = 1.0\n[[area]]', "[courier]"),
        ('id = "A"\n', 'id = "A"\ncolor = 3\n', "area 'A'"),
        ('id = "s1"\n', 'id = "s1"\nspeed = 3\n', "station 's1'"),
    ],
)
def test_unknown_keys(problems_of, base_text, old, new, place):
    problem = one(problems_of(base_text.replace(old, new, 1)), place, "unknown key")
    assert place in problem


def test_unknown_controller_and_oneway_keys(problems_of, base_text):
    text = base_text + '[controller]\ngain = 3.0\n[[oneway]]\nfrom = "A"\nto = "B"\nvia = "C"\n'
    problems = problems_of(text)
    one(problems, "[controller]", "gain")
    one(problems, "oneway #1", "unknown key 'via'")


def test_missing_name_and_platen(problems_of, base_text):
    platen = "[platen]\ntiles = [[0.0, 0.0, 0.6, 0.3], [0.6, 0.0, 1.2, 0.3]]"
    text = base_text.replace('name = "two"', "").replace(platen, "")
    problems = problems_of(text)
    one(problems, "name", "non-empty string")
    one(problems, "[platen]", "missing")


def test_bad_tile(problems_of, base_text):
    one(problems_of(base_text.replace("[0.6, 0.0, 1.2, 0.3]]", "[0.6, 0.3, 1.2, 0.0]]")), "tiles[1]", "y0 < y1")


@pytest.mark.parametrize(
    ("polygon", "rule"),
    [
        ("[[0.0, 0.0], [0.7, 0.0], [0.3, 0.1], [0.7, 0.3], [0.0, 0.3]]", "not convex"),
        ("[[0.0, 0.0], [0.7, 0.3], [0.7, 0.0], [0.0, 0.3]]", "self-intersecting"),
        ("[[0.0, 0.0], [0.35, 0.0], [0.7, 0.0]]", "degenerate"),
        ("[[0.0, 0.0], [0.7, 0.0]]", "degenerate"),
        ("[[0.0, 0.0], [0.35, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]", "collinear"),
        ("[[0.0, 0.0], [0.7, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]", "degenerate"),
        ('"square"', "list of [x, y] pairs"),
    ],
)
def test_bad_polygons(problems_of, base_text, polygon, rule):
    text = base_text.replace("[[0.0, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]", polygon, 1)
    problem = one(problems_of(text), "area 'A' polygon")
    assert rule in problem


def test_polygon_orientation_does_not_matter(write, base_text):
    text = base_text.replace("[[0.0, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]",
                             "[[0.0, 0.3], [0.7, 0.3], [0.7, 0.0], [0.0, 0.0]]", 1)
    clockwise = load_layout(write(text))
    assert clockwise.area("A").domain.polygon == load_layout(write(base_text, "b.toml")).area("A").domain.polygon


def test_area_off_the_platen(problems_of, base_text):
    text = base_text.replace("[1.2, 0.0], [1.2, 0.3]", "[1.3, 0.0], [1.3, 0.3]", 1)
    one(problems_of(text), "area 'B'", "off the platen")


def test_area_too_small_for_the_footprint_over_its_theta_range(problems_of, write, base_text):
    # 0.121 m tall holds the 0.12 m footprint at θ = 0 but not rotated by up to 0.01 rad (0.1212 m).
    thin = base_text.replace("[[0.0, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]",
                             "[[0.0, 0.0], [0.7, 0.0], [0.7, 0.121], [0.0, 0.121]]", 1)
    one(problems_of(thin), "area 'A'", "too small to hold the footprint")
    straight = thin.replace("theta = [-0.01, 0.01]", "theta = [-0.0001, 0.0001]", 1)
    problems = problems_of(straight)  # now area A fits; its station and the thin overlap remain problems
    assert not any("too small" in p for p in problems)


def test_area_theta_outside_courier_range(problems_of, base_text):
    text = base_text.replace('id = "A"\n', 'id = "A"\ntheta = [-0.02, 0.01]\n', 1)
    one(problems_of(text), "area 'A' theta", "within the courier")


def test_duplicate_names(problems_of, base_text):
    text = base_text.replace('id = "B"', 'id = "A"', 1).replace('area = "B"', 'area = "A"')
    text = text.replace('id = "s2"', 'id = "s1"')
    problems = problems_of(text)
    one(problems, "area 'A'", "duplicate area id")
    one(problems, "station 's1'", "duplicate station id")


def test_station_outside_its_area(problems_of, base_text):
    problems = problems_of(base_text.replace("pose = [1.1, 0.15, 0.0]", "pose = [0.3, 0.15, 0.0]"))
    one(problems, "station 's2'", "outside its area 'B'")


def test_station_footprint_leaves_its_area(problems_of, base_text):
    problems = problems_of(base_text.replace("pose = [1.1, 0.15, 0.0]", "pose = [1.15, 0.15, 0.0]"))
    one(problems, "station 's2'", "footprint", "leaves its area 'B'")


def test_station_theta_out_of_range_and_unknown_area(problems_of, base_text):
    text = base_text.replace("pose = [1.1, 0.15, 0.0]", "pose = [1.1, 0.15, 0.05]").replace('area = "A"', 'area = "Z"')
    problems = problems_of(text)
    one(problems, "station 's2'", "θ = 0.05", "outside")
    one(problems, "station 's1' area", "unknown area 'Z'")


def test_station_bad_values(problems_of, base_text):
    text = base_text.replace("dwell = 1.5", "dwell = -1").replace("pose = [0.1, 0.15, 0.0]", "pose = [0.1, 0.15]")
    problems = problems_of(text)
    one(problems, "station 's2' dwell", "≥ 0")
    one(problems, "station 's1' pose", "[x, y, θ]")


def test_station_not_reachable(problems_of, base_text):
    # B moved away from A (no overlap): each station is unreachable from the other.
    text = base_text.replace("[[0.5, 0.0], [1.2, 0.0], [1.2, 0.3], [0.5, 0.3]]",
                             "[[0.8, 0.0], [1.2, 0.0], [1.2, 0.3], [0.8, 0.3]]")
    problems = problems_of(text)
    one(problems, "station 's2'", "not reachable from station 's1'")
    one(problems, "station 's1'", "not reachable from station 's2'")


def test_station_not_reachable_through_a_oneway(problems_of, base_text):
    problems = problems_of(base_text + '[[oneway]]\nfrom = "A"\nto = "B"\n')
    one(problems, "station 's1'", "not reachable from station 's2'")
    assert len(problems) == 1


def test_oneway_is_honoured(write, base_text):
    text = base_text.replace('area = "A"', 'area = "B"').replace("pose = [0.1, 0.15, 0.0]", "pose = [0.9, 0.15, 0.0]")
    layout = load_layout(write(text + '[[oneway]]\nfrom = "A"\nto = "B"\n'))
    assert [(t.source, t.target) for t in layout.transitions] == [("A", "B")]
    assert layout.oneways == (("A", "B"),)


def test_overlap_too_thin_for_a_transition_goal(problems_of, base_text):
    # Overlap of 0.13 m: the domains (eroded by ≈ 0.0606 m a side) overlap by only 0.0088 m < 2 × margin.
    text = base_text.replace("[[0.5, 0.0], [1.2, 0.0], [1.2, 0.3], [0.5, 0.3]]",
                             "[[0.57, 0.0], [1.2, 0.0], [1.2, 0.3], [0.57, 0.3]]")
    one(problems_of(text), "areas 'A' and 'B'", "overlap too thin", "margin 0.01")


def test_overlap_whose_domains_do_not_meet(problems_of, base_text):
    text = base_text.replace("[[0.5, 0.0], [1.2, 0.0], [1.2, 0.3], [0.5, 0.3]]",
                             "[[0.62, 0.0], [1.2, 0.0], [1.2, 0.3], [0.62, 0.3]]")
    one(problems_of(text), "areas 'A' and 'B'", "overlap too thin", "do not")


def test_overlap_too_thin_in_theta(problems_of, base_text):
    text = base_text.replace('id = "A"\n', 'id = "A"\ntheta = [-0.01, 0.001]\n', 1)
    text = text.replace('id = "B"\n', 'id = "B"\ntheta = [-0.001, 0.01]\n', 1)
    one(problems_of(text), "areas 'A' and 'B'", "θ ranges share")


def test_custom_transition_margin(problems_of, write, base_text):
    loose = load_layout(write(base_text + "[transitions]\nmargin = 0.03\n"))
    assert loose.transition_margin == 0.03
    one(problems_of(base_text + "[transitions]\nmargin = 0.05\n"), "overlap too thin", "margin 0.05")
    one(problems_of(base_text + "[transitions]\nmargin = -1\n"), "[transitions] margin", "positive")


def test_oneway_rules(problems_of, base_text):
    text = base_text + (
        '[[oneway]]\nfrom = "A"\nto = "Q"\n'
        '[[oneway]]\nfrom = "A"\nto = "A"\n'
        '[[oneway]]\nfrom = "A"\nto = "B"\n'
        '[[oneway]]\nfrom = "B"\nto = "A"\n'
    )
    problems = problems_of(text)
    one(problems, "oneway #1 to", "unknown area 'Q'")
    one(problems, "oneway #2", "same area")
    one(problems, "oneway #4", "both one-way")


def test_oneway_between_areas_without_a_transition(problems_of, base_text):
    text = base_text.replace("[[station]]", '[[area]]\nid = "C"\npolygon = [[0.0, 0.0], [0.2, 0.0], [0.2, 0.3], '
                             "[0.0, 0.3]]\n[[station]]", 1)
    text = text.replace("[0.0, 0.0, 0.6, 0.3], [0.6", "[0.0, 0.0, 0.6, 0.3], [0.6", 1)
    problems = problems_of(text + '[[oneway]]\nfrom = "C"\nto = "B"\n')
    one(problems, "oneway C → B", "no transition")


def test_uncertifiable_goals_are_refused(problems_of, base_text):
    # A gain too low for the field's slopes (k > 2 max|∂v̂/∂x| fails): no goal can be certified.
    problems = problems_of(base_text + "[controller]\nk = 1.0\n")
    one(problems, "station 's1'", "cannot be certified")
    one(problems, "transition A → B", "cannot be certified")


def test_bad_controller_values(problems_of, base_text):
    one(problems_of(base_text + "[controller]\nalpha = [0.05, -0.02, 0.01]\n"), "[controller]", "alpha")


def test_all_problems_are_reported_not_only_the_first(write, base_text, capsys):
    text = base_text.replace('name = "two"', 'name = "two"\nextra = 1')
    text = text.replace("[[0.0, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]",
                        "[[0.0, 0.0], [0.7, 0.3], [0.7, 0.0], [0.0, 0.3]]", 1)
    text = text.replace("pose = [1.1, 0.15, 0.0]", "pose = [1.15, 0.15, 0.0]")
    path = write(text)
    assert main(["layout", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 3
    assert all(line.startswith(f"minifab layout: error: {path}") for line in err)
    assert any("unknown key 'extra'" in line for line in err)
    assert any("self-intersecting" in line for line in err)
    assert any("station 's2'" in line and "leaves" in line for line in err)


def test_check_accepts_a_valid_file(write, base_text, capsys):
    assert main(["layout", "check", str(write(base_text))]) == 0
    assert "is valid" in capsys.readouterr().out


def test_missing_file(tmp_path, capsys):
    assert main(["layout", "check", str(tmp_path / "none.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_bad_courier_values(problems_of, base_text):
    text = base_text.replace("footprint = [0.12, 0.12]", "footprint = [0.12, -0.1]")
    text = text.replace("theta = [-0.01, 0.01]", "theta = [0.01, -0.01]")
    problems = problems_of(text)
    one(problems, "[courier] footprint", "positive")
    one(problems, "[courier] theta", "min < max")


def test_duplicate_oneway_unknown_transitions_key_and_no_areas(problems_of, base_text):
    text = base_text + '[[oneway]]\nfrom = "A"\nto = "B"\n[[oneway]]\nfrom = "A"\nto = "B"\n[transitions]\nwidth = 1\n'
    problems = problems_of(text)
    one(problems, "oneway #2", "duplicate oneway")
    one(problems, "[transitions]", "unknown key 'width'")
    head = base_text[: base_text.index("[[area]]")]
    one(problems_of(head), "[[area]]", "at least one area")
