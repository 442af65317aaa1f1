"""The shipped layouts, routing over them, and the `layout`/`route` commands."""

from __future__ import annotations

import json

import pytest

from minifab.agents.cli import main
from minifab.agents.planning.routing import area_graph, routes, shortest_route
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import bundled_layout, load_layout

SHIPPED = ["minifactory", "l-corridor", "grid"]


@pytest.fixture(scope="module")
def layouts():
    return {name: load_layout(bundled_layout(name)) for name in SHIPPED}


def test_shipped_layouts_are_valid(layouts):
    grid = layouts["grid"]
    assert len(grid.areas) == 16
    assert len(layouts["l-corridor"].areas) == 3
    assert len(layouts["minifactory"].tiles) == 12
    for layout in layouts.values():
        for t in layout.transitions:
            target = layout.area(t.target).domain
            assert t.certificate is not None and t.certificate.domain == layout.area(t.source).domain
            assert target.margin(t.goal) >= layout.transition_margin
            assert layout.area(t.source).domain.margin(t.goal) >= layout.transition_margin
        for s in layout.stations:
            assert s.certificate is not None


def test_minifactory_has_a_loop_so_couriers_can_pass(layouts):
    layout = layouts["minifactory"]
    forward = shortest_route(layout, "load", "unload")  # eastbound along the work lane
    back = shortest_route(layout, "unload", "load")  # round the loop: east end, bypass lane, west end
    assert "east" not in forward.areas and "east" in back.areas and "west" in back.areas
    assert any(a.startswith("b") for a in back.areas)
    # a courier dwelling in a station dock blocks no lane area (docks only touch the lanes)
    conflicts = conflict_relation(layout)
    for station in layout.stations:
        assert not any(n.startswith(("w", "b")) and n[1:].isdigit() for n in conflicts.neighbours(station.area))


def test_routes_honour_oneways(layouts):
    graph = area_graph(layouts["minifactory"])
    for source, target in layouts["minifactory"].oneways:
        assert graph.has_edge(source, target) and not graph.has_edge(target, source)
    for route in routes(layouts["minifactory"], "inspect", "screw", k=5):
        for t in route.transitions:
            assert (t.target, t.source) not in layouts["minifactory"].oneways


def test_routes_are_sorted_and_visit_no_area_twice(layouts):
    found = routes(layouts["grid"], "sw", "ne", k=6)
    assert len(found) == 6
    times = [r.expected_time for r in found]
    assert times == sorted(times)
    for r in found:
        assert len(set(r.areas)) == len(r.areas)
        assert r.areas[0] == "C00" and r.areas[-1] == "C33"
        assert [t.source for t in r.transitions] == list(r.areas[:-1])
        assert [t.target for t in r.transitions] == list(r.areas[1:])


def test_route_within_one_area(layouts):
    same = shortest_route(layouts["l-corridor"], "load", "load")
    assert same.areas == ("A1",) and same.transitions == ()


def test_route_command_json(capsys):
    path = str(bundled_layout("l-corridor"))
    assert main(["route", path, "--from", "load", "--to", "unload", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["areas"] == ["A1", "A2", "A3"]
    assert [t["from"] for t in out["transitions"]] == ["A1", "A2"]
    assert out["transitions"][0]["goal"] == pytest.approx([0.6, 0.15, 0.0])
    assert out["transitions"][1]["goal"] == pytest.approx([1.05, 0.2, 0.0])


def test_route_command_text_and_errors(capsys):
    path = str(bundled_layout("minifactory"))
    assert main(["route", path, "--from", "load", "--to", "unload", "--alternatives", "1"]) == 0
    out = capsys.readouterr().out
    assert "route: load-dock → load-out → w05" in out and "unload-in → unload-dock" in out
    assert main(["route", path, "--from", "load", "--to", "nowhere"]) == 2
    assert "unknown station 'nowhere'" in capsys.readouterr().err


def test_layout_show_writes_a_png(tmp_path):
    out = tmp_path / "grid.png"
    assert main(["layout", "show", str(bundled_layout("grid")), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_layout_check_on_shipped_files(capsys):
    for name in SHIPPED:
        assert main(["layout", "check", str(bundled_layout(name))]) == 0
    assert capsys.readouterr().out.count("is valid") == 3
