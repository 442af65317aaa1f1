"""Start places of a fleet (`minifab.agents.planning.missions.start_places`): pairwise non-conflicting, and never a
seating in which some courier can never move (`trapped`) when another seating exists."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.agents.planning.missions import start_places, trapped
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import bundled_layout, load_layout


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


def brute_force_trapped(grid, conflicts, areas) -> bool:
    """Every configuration reachable from ``areas`` by single moves into free areas (full search): some courier
    never moved."""
    outgoing = {}
    for t in grid.transitions:
        outgoing.setdefault(t.source, []).append(t.target)
    seen, stack, moved = {tuple(areas)}, [tuple(areas)], set()
    while stack:
        config = stack.pop()
        for i, area in enumerate(config):
            others = config[:i] + config[i + 1:]
            for into in outgoing.get(area, ()):
                if into not in others and not conflicts.sets_conflict((into,), others):
                    moved.add(i)
                    nxt = (*others[:i], into, *others[i:])
                    if nxt not in seen:
                        seen.add(nxt)
                        stack.append(nxt)
    return len(moved) < len(areas)


def test_five_couriers_in_the_grid_stations_and_c10_are_trapped(grid):
    """C03 and C30 are boxed in by C12 and C21, which box each other in with C10's help: only C10 ever moves."""
    conflicts = conflict_relation(grid)
    assert trapped(grid, ["C03", "C12", "C21", "C30", "C10"], conflicts)
    assert not trapped(grid, ["C00", "C30", "C12", "C33", "C21"], conflicts)
    assert not trapped(grid, ["C00", "C33"], conflicts)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_trapped_agrees_with_a_full_search(grid, data):
    conflicts = conflict_relation(grid)
    cells = [a.id for a in grid.areas]
    n = data.draw(st.integers(3, 5))
    picked: list[str] = []
    for cell in data.draw(st.permutations(cells)):
        if len(picked) < n and not conflicts.sets_conflict((cell,), picked) and cell not in picked:
            picked.append(cell)
    assert trapped(grid, picked, conflicts, budget=10**6) == brute_force_trapped(grid, conflicts, picked)


@pytest.mark.parametrize(("count", "seed"), list(itertools.product(range(1, 7), range(4))))
def test_grid_seatings_are_never_trapped(grid, count, seed):
    conflicts = conflict_relation(grid)
    places = start_places(grid, count, conflicts, seed)
    areas = [p.area for p in places]
    assert len(areas) == count
    assert all(not conflicts.conflicts(a, b) and a != b for a, b in itertools.combinations(areas, 2))
    assert not trapped(grid, areas, conflicts, budget=10**6)


def test_five_couriers_on_the_grid_get_going():
    """Seed 0 used to seat 5 couriers in the trapped seating above (0 missions in any run, whatever the policy);
    now the fleet delivers."""
    from minifab.agents.fleet.simulation import FleetConfig, FleetSim

    layout = load_layout(bundled_layout("grid"))
    summary = FleetSim(layout, FleetConfig(couriers=5, sim_seconds=60.0, seed=0, audit="fast")).run()
    assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
    assert summary["missions_completed"] >= 5
