"""The brain's block reservation (`BrainConfig.blocks`, docs/fleet-sim.md "The coordination policy"): request ahead
up to the next place where the courier may wait, in one atomic request; withdraw the whole block; fall back to one
area at a time when somebody rests in the way. Plus a short fleet run under the policy (safety and progress)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.agents.brain.actions import ReleaseAreas, RequestAreas, WithdrawRequest
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.config import BrainConfig
from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.planning.missions import ScriptedMissions
from minifab.layouts.analysis import wait_areas
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.protocol.outputs import Granted

BLOCKS = BrainConfig(blocks=True)


@pytest.fixture(scope="module")
def corridor():
    return load_layout(bundled_layout("l-corridor"))


def actions(out, kind):
    return [a for a in out.actions if isinstance(a, kind)]


def started(layout, occupancy: Occupancy | None = None):
    brain = CourierBrain(layout, "C1", ScriptedMissions({"C1": ["unload"]}), config=BLOCKS)
    if occupancy is not None:
        brain.occupancy_source = lambda: occupancy
    brain.start(0.0, layout.station("load").pose, (0.0, 0.0, 0.0))
    return brain, brain.on_protocol(0.002, Granted("C1#0", frozenset({"A1"})))


def test_requests_up_to_the_next_waiting_place_at_once(corridor):
    # l-corridor: A1 - A2 - A3, waiting places A1 and A3 (layouts/analysis.py): from A1 the block is {A2, A3}
    brain, out = started(corridor)
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"A2", "A3"}))]
    assert [(r.type, r.area) for r in out.records if r.type == "request"] == [("request", "A2"), ("request", "A3")]
    assert brain.pending == "A2" and brain.pending_block == {"A2", "A3"}
    out = brain.on_protocol(0.01, Granted("C1#1", frozenset({"A2", "A3"})))
    assert brain.pending is None and brain.pending_block == frozenset() and brain.held == {"A1", "A2", "A3"}
    # hand-over into A2: A1 is released, nothing more is requested (A3 is held already)
    out = brain.hand_over(0.5)
    assert actions(out, ReleaseAreas) == [ReleaseAreas(frozenset({"A1"}))]
    assert not actions(out, RequestAreas)


def test_withdraws_the_whole_block(corridor):
    brain, _ = started(corridor)
    out = brain._yield(0.1, ("C1", "C2"), None)
    assert actions(out, WithdrawRequest) == [WithdrawRequest(frozenset({"A2", "A3"}))]
    assert sorted(r.area for r in out.records if r.type == "withdraw") == ["A2", "A3"]
    assert brain.pending is None and brain.pending_block == frozenset()


def test_one_area_at_a_time_when_somebody_rests_in_the_way(corridor):
    brain, _ = started(corridor)
    assert brain._block() == ({"A2", "A3"}, True)
    brain.occupancy_source = lambda: Occupancy(held={"C2": frozenset({"A3"})})
    assert brain._block() == ({"A2", "A3"}, False)  # → wait unrequested, at most block_wait s


def test_fleet_under_the_block_policy_is_safe_and_makes_progress():
    layout = load_layout(bundled_layout("minifactory"))
    summary = FleetSim(layout, FleetConfig(couriers=6, sim_seconds=40.0, seed=1, audit="fast", brain=BLOCKS)).run()
    assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
    assert summary["missions_completed"] >= 20
    assert summary["longest_wait_s"] < FleetConfig(1, 1.0).wait_bound


@pytest.fixture(scope="module")
def grids():
    from minifab.layouts.generators import grid_toml
    from minifab.layouts.loader import parse_layout

    def stations(r: int, c: int) -> list[tuple[str, int, int]]:  # the corners and one inner cell
        return [("a", 0, 0), ("b", c - 1, 0), ("c", 0, r - 1), ("d", c - 1, r - 1), ("m", 1, 1)]

    return {(r, c): parse_layout(grid_toml(r, c, stations=stations(r, c)), f"grid-{r}x{c}")
            for r in (2, 3) for c in (3, 4)}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_block_runs_to_the_next_waiting_place(grids, data):
    """On generated grids, from any station to any other: the block is the plan's next areas up to and including
    the first area where the policy lets a courier wait (or the plan's end), and nothing past it."""
    layout = grids[data.draw(st.sampled_from(sorted(grids)))]
    start, target = data.draw(st.permutations([s.id for s in layout.stations]))[:2]
    brain = CourierBrain(layout, "C1", ScriptedMissions({"C1": [target]}), config=BLOCKS)
    brain.start(0.0, layout.station(start).pose, (0.0, 0.0, 0.0))
    out = brain.on_protocol(0.001, Granted("C1#0", frozenset({layout.station(start).area})))
    areas = brain.plan.areas
    wait = wait_areas(layout)
    end = next((i for i in range(1, len(areas)) if areas[i] in wait), len(areas) - 1)
    expected = frozenset(areas[1:end + 1])
    assert actions(out, RequestAreas) == [RequestAreas(expected)]
    assert brain.pending == areas[1] and brain.pending_block == expected
