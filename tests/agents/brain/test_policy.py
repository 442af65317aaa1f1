"""The coordination policy (`minifab.agents.brain.policy`, docs/fleet-sim.md "The coordination policy"): a courier
does not make a request that would close a known wait-for cycle; it re-routes around it when it can, else holds back
(bounded), and the brain counts what it avoided. Plus the cycle check against a brute-force search, and a short
fleet run where the policy replaces most of the deadlocks the safety net used to break."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.agents.brain import policy
from minifab.agents.brain.actions import RequestAreas
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.config import BrainConfig
from minifab.agents.brain.liveness import Here
from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.planning.missions import ScriptedMissions
from minifab.layouts.loader import bundled_layout, load_layout


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


def actions(out, kind):
    return [a for a in out.actions if isinstance(a, kind)]


def fire(brain):
    return brain.wake(brain.wake_at)


AVOID = BrainConfig(avoid_cycles=True)


def in_c11_bound_for_w2(grid, occupancy, config=AVOID):
    """C1 rests in C11 on its way to w2 (C12): its plan's next area is C12."""
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}), config=config)
    brain.occupancy_source = lambda: occupancy
    x = grid.transition("C11", "C12").goal
    out = brain.start(0.0, x, (0.0, 0.0, 0.0), held={"C11"}, area="C11", target="w2")
    return brain, out


# C2 holds C22 (next to C12) and waits for C21 (next to C1's C11): C1's request for C12 would close the cycle.
CROSSING = Occupancy(held={"C2": frozenset({"C22"})}, wanted={"C2": frozenset({"C21"})})


def test_the_request_that_would_close_a_cycle_is_not_made(grid):
    brain, out = in_c11_bound_for_w2(grid, CROSSING)
    assert brain.plan.areas[:2] == ("C11", "C12")
    assert not actions(out, RequestAreas) and brain.pending is None
    assert brain.stats["avoided"] == 1 and brain.stats["holds"] == 1
    assert policy.closes_cycle(brain.liveness, brain._here(), "C12") == ("C1", "C2")


def test_without_the_rule_it_requests_and_the_cycle_forms(grid):
    brain, out = in_c11_bound_for_w2(grid, CROSSING, BrainConfig(avoid_cycles=False))
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"C12"}))]
    assert brain.stats["avoided"] == 0


def test_at_rest_it_re_routes_around_the_cycle_when_it_can(grid):
    """C1 in C11 bound for ne (C33) through C12; C2 holds C02 (next to C12) and waits for C01 (next to C11). At
    its first check at rest C1 takes the way round through C21 instead, which closes no cycle (without
    `plan_around`, which would have planned that way from the start)."""
    config = BrainConfig(plan_around=False, avoid_cycles=True)
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}), config=config)
    brain.occupancy_source = lambda: Occupancy(held={"C2": frozenset({"C02"})}, wanted={"C2": frozenset({"C01"})})
    x = grid.transition("C11", "C12").goal
    out = brain.start(0.0, x, (0.0, 0.0, 0.0), held={"C11"}, area="C11", target="ne")
    assert brain.plan.areas[:2] == ("C11", "C12") and not actions(out, RequestAreas)
    brain.settle(0.01)
    out = fire(brain)
    assert brain.stats["reroutes"] == 1 and brain.stats["avoided"] == 2
    assert brain.plan.kind == "mission" and brain.plan.areas[:2] == ("C11", "C21")
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"C21"}))]


def test_a_hold_for_a_cycle_is_bounded(grid):
    """No way around (every neighbour of C11 blocked): it holds back at most `hold_back` s, then requests C12
    and leaves the cycle to the safety net."""
    others = Occupancy(held={"C2": frozenset({"C22"}), "C3": frozenset({"C00"}), "C4": frozenset({"C30"}),
                             "C5": frozenset({"C03"})},
                       wanted={"C2": frozenset({"C21"})})
    brain, _ = in_c11_bound_for_w2(grid, others)
    brain.settle(0.01)
    requested = []
    while not requested and brain.wake_at is not None and brain.wake_at < 10.0:
        requested = actions(fire(brain), RequestAreas)
    if brain.stats["reroutes"]:
        pytest.fail(f"re-routed through {brain.plan.areas}")
    assert requested == [RequestAreas(frozenset({"C12"}))]
    assert brain.config.hold_back <= brain.pending_since <= brain.config.hold_back + 0.5


def brute_force_cycle(held, wanted, conflicts, me):
    """Whether some sequence of distinct couriers me → y → … → me each wants an area conflicting with what the next
    one holds."""
    others = [c for c in held if c != me]

    def waits(x, y):
        return conflicts.sets_conflict(wanted.get(x, ()), held.get(y, ()))

    for length in range(1, len(others) + 1):
        for path in itertools.permutations(others, length):
            chain = (me, *path, me)
            if all(waits(a, b) for a, b in itertools.pairwise(chain)):
                return True
    return False


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_cycle_check_finds_exactly_the_cycles_a_request_closes(grid, data):
    """Random holdings and requests of up to 4 other couriers on the 4 × 4 grid: `closes_cycle` names a cycle iff
    one exists (brute force), and the one it names is one: each member waits for the next, the last for C1."""
    from minifab.layouts.conflicts import conflict_relation

    conflicts = conflict_relation(grid)
    cells = [a.id for a in grid.areas]
    n = data.draw(st.integers(1, 4))
    picked = data.draw(st.lists(st.sampled_from(cells), min_size=2 * n + 2, max_size=2 * n + 2))
    mine, want = picked[0], picked[1]
    held = {f"C{i + 2}": frozenset({picked[2 + 2 * i]}) for i in range(n)}
    wanted = {f"C{i + 2}": frozenset({picked[3 + 2 * i]}) for i in range(n)}
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}), config=AVOID)
    brain.occupancy_source = lambda: Occupancy(held=held, wanted=wanted)
    here = Here(mine, None, {mine}, None, None, 0, None, None)
    found = policy.closes_cycle(brain.liveness, here, want)
    all_held, all_wanted = {**held, "C1": frozenset({mine})}, {**wanted, "C1": frozenset({want})}
    assert (found is not None) == brute_force_cycle(all_held, all_wanted, conflicts, "C1")
    if found is not None:
        assert found[0] == "C1" and len(set(found)) == len(found)
        for a, b in zip(found, (*found[1:], found[0]), strict=True):
            assert conflicts.sets_conflict(all_wanted[a], all_held[b])


def test_a_grid_fleet_needs_the_safety_net_less():
    """4 couriers on the 4 × 4 grid, 2 seeds of 40 s: fewer deadlocks detected with the rule than without, no
    violation either way (docs/performance.md has the measured figures)."""
    layout = load_layout(bundled_layout("grid"))
    found = {}
    for avoid in (True, False):
        total = 0
        for seed in (0, 1):
            summary = FleetSim(layout, FleetConfig(couriers=4, sim_seconds=40.0, seed=seed, audit="fast",
                                                   brain=BrainConfig(avoid_cycles=avoid))).run()
            assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
            assert summary["missions_completed"] >= 4
            total += summary["deadlocks_detected"]
            if avoid:
                assert summary["brain"]["avoided"] > 0
        found[avoid] = total
    assert found[True] < found[False]
