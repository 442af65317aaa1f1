"""`RoutePlanner`'s A* fastest route equals the networkx simple-paths search it replaced (same cost; both find a
route or neither), from stations and transition goals, with random areas to avoid."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.agents.planning.planner import RoutePlanner
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import bundled_layout, load_layout


@pytest.fixture(scope="module")
def planners(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "grid-8x8.toml"
    path.write_text(grid_toml(8, 8))
    layouts = [load_layout(bundled_layout("minifactory")), load_layout(path)]
    return [RoutePlanner(layout) for layout in layouts]


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_fastest_route_matches_the_simple_paths_search(planners, data):
    planner = data.draw(st.sampled_from(planners))
    layout = planner.layout
    places = [(s.area, s.pose) for s in layout.stations] + [(t.target, t.goal) for t in layout.transitions]
    area, pose = data.draw(st.sampled_from(places))
    target = data.draw(st.sampled_from([s.id for s in layout.stations]))
    others = sorted({a.id for a in layout.areas} - {area, layout.station(target).area})
    blocked = frozenset(data.draw(st.lists(st.sampled_from(others), max_size=6)))
    fast = planner._search(area, pose, target, blocked, 1)
    reference = planner._simple_paths(area, pose, target, blocked, 1)
    assert bool(fast) == bool(reference)
    if fast:
        assert fast[0].expected_time == pytest.approx(reference[0].expected_time, abs=1e-9)
        route = fast[0]
        assert route.areas[0] == area and route.areas[-1] == layout.station(target).area
        assert len(set(route.areas)) == len(route.areas)
        assert not blocked & set(route.areas)
        for before, transition, after in zip(route.areas, route.transitions, route.areas[1:], strict=False):
            assert (transition.source, transition.target) == (before, after)
