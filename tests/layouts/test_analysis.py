"""Layout analysis (`minifab.layouts.analysis`): waiting places, seats and corridors without passing, on the
bundled layouts and (hypothesis) on generated grids and random conflict relations."""

from __future__ import annotations

import itertools

import networkx as nx
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.layouts.analysis import analyse, blocked_set, max_independent, route_graph, wait_areas
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout, parse_layout
from minifab.protocol.conflicts import ConflictRelation


@pytest.fixture(scope="module", params=["grid", "minifactory", "l-corridor"])
def bundled(request):
    return load_layout(bundled_layout(request.param), certify_goals=False)


def test_bundled_figures():
    found = {name: analyse(load_layout(bundled_layout(name), certify_goals=False))
             for name in ("grid", "minifactory", "l-corridor")}
    grid, factory, corridor = found["grid"], found["minifactory"], found["l-corridor"]
    assert grid.waiting_places == ("C00", "C30", "C03", "C33") and grid.waiting_seats == 4
    assert grid.seats == 8 and grid.seats_exact and not grid.corridors  # 4 × 4 grid graph: 8 non-adjacent cells
    assert set(factory.waiting_places) == {f"{s}-dock" for s in ("load", "screw", "glue", "inspect", "unload",
                                                                  "park1", "park2")}
    assert not factory.warnings and all(not c.two_way for c in factory.corridors)  # one-way lanes only queue
    assert [c.areas for c in corridor.corridors] == [("A1", "A2", "A3")] and len(corridor.warnings) == 1
    assert corridor.as_dict()["corridors"] == [{"areas": ["A1", "A2", "A3"], "kind": "bridge", "two_way": True}]


def check_properties(layout) -> None:
    conflicts = conflict_relation(layout)
    found = analyse(layout, conflicts)
    graph = route_graph(layout)
    places = {s.area for s in layout.stations}
    for area in found.waiting_places:  # resting there keeps no other place out of reach, no route cut
        blocked = blocked_set(conflicts, area)
        assert not (places - {area}) & blocked
        rest = graph.subgraph(n for n in graph if n not in blocked)
        for p, q in itertools.permutations(sorted(places - {area}), 2):
            if nx.has_path(graph, p, q):
                assert nx.has_path(rest, p, q), (area, p, q)
    undirected = nx.Graph(graph.to_undirected())
    for corridor in found.corridors:
        if corridor.kind == "chain":
            assert all(undirected.degree(a) == 2 for a in corridor.areas)
    assert found.waiting_seats <= min(found.seats, len(found.waiting_places))
    assert set(found.waiting_places) <= wait_areas(layout, conflicts)


def test_properties_on_bundled(bundled):
    check_properties(bundled)


@settings(max_examples=12, deadline=None)
@given(rows=st.integers(2, 5), cols=st.integers(2, 5))
def test_properties_on_generated_grids(rows, cols):
    layout = parse_layout(grid_toml(rows, cols), f"grid-{rows}x{cols}", certify_goals=False)
    check_properties(layout)
    found = analyse(layout)
    assert found.seats == (rows * cols + 1) // 2  # a grid graph is bipartite and balanced: the larger colour class


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 9).flatmap(lambda n: st.tuples(st.just(n), st.lists(
    st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=20))))
def test_max_independent_is_a_largest_independent_set(case):
    n, edges = case
    areas = [f"a{i}" for i in range(n)]
    relation = ConflictRelation(areas=areas, pairs=[(areas[i], areas[j]) for i, j in edges if i != j])
    chosen, exact = max_independent(areas, relation)
    assert exact
    assert all(not relation.conflicts(a, b) for a, b in itertools.combinations(sorted(chosen), 2))
    best = max(k for k in range(n + 1) for subset in itertools.combinations(areas, k)
               if all(not relation.conflicts(a, b) for a, b in itertools.combinations(subset, 2)))
    assert len(chosen) == best


def test_layout_check_prints_the_analysis_and_writes_json(tmp_path, capsys):
    import json

    from minifab.agents.cli import main

    out = tmp_path / "analysis.json"
    assert main(["layout", "check", "l-corridor", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "seats 2 couriers; waiting places (2, 2 at once): A1, A3" in printed
    assert "warning: l-corridor: bridge A1-A2-A3 admits no passing and runs both ways" in printed
    data = json.loads(out.read_text(encoding="utf-8"))
    assert set(data) == {"areas", "seats", "seats_exact", "waiting_places", "waiting_seats", "waiting_seats_exact",
                         "corridors", "warnings"}
    assert data["waiting_places"] == ["A1", "A3"] and data["corridors"][0]["two_way"] is True
