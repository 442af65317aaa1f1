"""The priority push (`minifab.agents.brain.priority`, `BrainConfig.push`; docs/fleet-sim.md "The coordination
policy"): a blocked courier at rest gives way to an older waiting request, priority is inherited along waits, the
oldest request never gives way; a courier passes a place where waiting would box somebody in without stopping
(`BrainConfig.through`); and on the 4 × 4 grid the safety net is needed less with both."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.agents.brain import policy, priority
from minifab.agents.brain.actions import RequestAreas, WithdrawRequest
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.config import BrainConfig
from minifab.agents.brain.liveness import Here
from minifab.agents.brain.occupancy import Occupancy, occupancy_from_snapshot, occupancy_from_view
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.planning.missions import ScriptedMissions
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import bundled_layout, load_layout

PUSH = BrainConfig(push=True)


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


@pytest.fixture(scope="module")
def conflicts(grid):
    return conflict_relation(grid)


def one(**areas: str) -> dict[str, frozenset[str]]:
    return {c: frozenset({a}) for c, a in areas.items()}


def test_the_younger_of_two_crossing_couriers_gives_way(conflicts):
    """C1 rests in C11 and waits for C12; C2 rests in C22 (next to C12) and waits for C21 (next to C11): a
    2-cycle. C2's request is the older: C1 gives way to it, C2 to nobody."""
    held, wanted = one(C1="C11", C2="C22"), one(C1="C12", C2="C21")
    assert priority.outranked_by("C1", held, wanted, ("C2", "C1"), conflicts) == ("C2",)
    assert priority.outranked_by("C2", held, wanted, ("C2", "C1"), conflicts) == ()
    # the other way round when C1 asked first
    assert priority.outranked_by("C2", held, wanted, ("C1", "C2"), conflicts) == ("C1",)


def test_a_courier_whose_own_request_is_free_does_not_give_way(conflicts):
    """C1 waits for C12, which nobody is next to: it will move on by itself, freeing C11 for the older C2."""
    held, wanted = one(C1="C11", C2="C00"), one(C1="C12", C2="C10")
    assert priority.outranked_by("C1", held, wanted, ("C2", "C1"), conflicts) == ()


def test_its_rank_unknown_a_courier_gives_way_to_nobody(conflicts):
    held, wanted = one(C1="C11", C2="C22"), one(C1="C12", C2="C21")
    assert priority.outranked_by("C1", held, wanted, ("C2",), conflicts) == ()


def test_priority_is_inherited_along_waits(conflicts):
    """C3 (the oldest request) rests in C00 and waits for C01, next to C1's C11; C1 waits for C12, next to C2's
    C13; C2 waits for C23, next to C4's C33; C4's C32 is free. C1 gives way to C3. C2 gives way to C1: C1's own
    request is younger than C2's, but C1 carries C3's priority. C3 and C4 (not blocked) give way to nobody."""
    held = one(C1="C11", C2="C13", C3="C00", C4="C33")
    wanted = one(C1="C12", C2="C23", C3="C01", C4="C32")
    queue = ("C3", "C2", "C1", "C4")
    assert priority.waits_for(held, wanted, conflicts) == {"C1": {"C2"}, "C2": {"C4"}, "C3": {"C1"}, "C4": set()}
    assert priority.inherited("C1", priority.waits_for(held, wanted, conflicts), priority.ranks(queue)) == 0
    assert priority.outranked_by("C1", held, wanted, queue, conflicts) == ("C3",)
    assert priority.outranked_by("C2", held, wanted, queue, conflicts) == ("C1",)
    assert priority.outranked_by("C3", held, wanted, queue, conflicts) == ()
    # without C3 nobody outranks C2 (C1's own request is younger)
    del held["C3"], wanted["C3"]
    assert priority.outranked_by("C2", held, wanted, queue[1:], conflicts) == ()


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_oldest_request_never_gives_way_and_someone_in_a_cycle_does(grid, conflicts, data):
    """Random holdings and requests of 2–5 couriers on the 4 × 4 grid, random seniority: the courier with the
    oldest request is outranked by nobody; whoever is outranked is blocked and waited for by the courier it gives
    way to; and of two couriers waiting for each other the younger gives way."""
    cells = [a.id for a in grid.areas]
    n = data.draw(st.integers(2, 5))
    ids = [f"C{i + 1}" for i in range(n)]
    held = {c: frozenset({data.draw(st.sampled_from(cells))}) for c in ids}
    wanted = {c: frozenset({data.draw(st.sampled_from(cells))}) for c in ids}
    queue = tuple(data.draw(st.permutations(ids)))
    edges = priority.waits_for(held, wanted, conflicts)
    outranked = {c: priority.outranked_by(c, held, wanted, queue, conflicts) for c in ids}
    assert outranked[queue[0]] == ()
    for me, older in outranked.items():
        for x in older:
            assert edges[me] and me in edges[x]
    for a in ids:  # 2-cycles: the younger member gives way
        for b in ids:
            if a < b and b in edges[a] and a in edges[b]:
                younger = max(a, b, key=queue.index)
                assert outranked[younger], (a, b, held, wanted, queue)


def test_the_queue_comes_from_the_voter_view_oldest_first_with_the_own_courier():
    view = ((("C2", frozenset({"C22"})),), (("C3", frozenset({"C01"})), ("C1", frozenset({"C12"}))))
    occupancy = occupancy_from_view(view, "C1")
    assert occupancy.queue == ("C3", "C1") and "C1" not in occupancy.wanted
    snapshot = {"voter_grants": [{"courier": "C2", "areas": ["C22"]}],
                "voter_queue": [{"courier": "C3", "areas": ["C01"]}, {"courier": "C1", "areas": ["C12"]}]}
    assert occupancy_from_snapshot(snapshot, "C1") == occupancy


def waiting_in_c11_for_c12(grid, occupancy, config=PUSH):
    """C1 at rest in C11 on its way to w2 (C12), its request for C12 made."""
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}), config=config)
    brain.occupancy_source = lambda: occupancy
    x = grid.transition("C11", "C12").goal
    out = brain.start(0.0, x, (0.0, 0.0, 0.0), held={"C11"}, area="C11", target="w2")
    assert [a for a in out.actions if isinstance(a, RequestAreas)] == [RequestAreas(frozenset({"C12"}))]
    brain.settle(0.01)
    return brain


# C2 rests in C22 (next to C12: C1's request is blocked) and waits, with the older request, for C21 (next to C11).
OLDER_CROSSING = Occupancy(held=one(C2="C22"), wanted=one(C2="C21"), queue=("C2", "C1"))


def test_at_its_first_check_the_blocked_younger_courier_steps_out_of_the_way(grid):
    brain = waiting_in_c11_for_c12(grid, OLDER_CROSSING)
    out = brain.wake(brain.wake_at)
    assert [a for a in out.actions if isinstance(a, WithdrawRequest)] == [WithdrawRequest(frozenset({"C12"}))]
    assert brain.stats["give_way"] == 1 and brain.stats["deadlocks"] == 0
    assert brain.pending is None or brain.pending not in {"C12", "C21"}
    # it goes where C2's next area does not conflict: not C21, not C12 (nor any neighbour of C21)
    assert brain.plan.areas[1] not in conflict_relation(grid).neighbours("C21") | {"C12"}


def test_without_the_push_or_when_older_it_keeps_its_request(grid):
    for occupancy, config in ((OLDER_CROSSING, BrainConfig(push=False)),
                              (Occupancy(held=one(C2="C22"), wanted=one(C2="C21"), queue=("C1", "C2")), PUSH)):
        brain = waiting_in_c11_for_c12(grid, occupancy, config)
        brain.wake(brain.wake_at)
        assert brain.stats["give_way"] == 0


def test_on_the_grid_the_push_needs_the_safety_net_less():
    """4 couriers on the 4 × 4 grid, seeds 0 and 1, 60 simulated s: with the push and pass-through requests the
    deadlock rules are needed less often than without, couriers do give way, and nothing unsafe happens either
    way. (It does not deliver more missions there: docs/fleet-sim.md has the measured figures.)"""
    layout = load_layout(bundled_layout("grid"))
    deadlocks = {}
    for push in (True, False):
        deadlocks[push] = 0
        for seed in (0, 1):
            sim = FleetSim(layout, FleetConfig(couriers=4, sim_seconds=60.0, seed=seed, audit="fast",
                                               brain=BrainConfig(push=push, through=push)))
            summary = sim.run()
            assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
            assert summary["missions_completed"] >= 10
            deadlocks[push] += summary["deadlocks_detected"]
            assert (sum(u.brain.stats["give_way"] for u in sim.units.values()) > 0) == push
    assert deadlocks[True] < deadlocks[False]


def passing_c11(grid, occupancy):
    """C1 rests in C12 bound for e1 (C21) through C11, next to both ways out of the sw corner (C00)."""
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}), config=BrainConfig(push=True, through=True))
    brain.occupancy_source = lambda: occupancy
    brain.liveness.fresh()
    pose = grid.station("w2").pose
    plan = brain.planner.mission_plan("C12", pose, "e1", avoid={"C22"})
    assert plan.areas == ("C12", "C11", "C21")
    return brain, Here("C12", pose, {"C12"}, None, plan, 0, "e1", None)


def test_it_passes_a_place_where_waiting_would_box_somebody_in_without_stopping(grid):
    """C2 rests in the corner C00: waiting in C11 would take both its ways out, waiting in C21 nobody's. C1 asks
    for C11 and C21 in one request, and holds back (at most `hold_back` s) while C21 is not free."""
    brain, here = passing_c11(grid, Occupancy(held=one(C2="C00")))
    assert policy.blocks_somebody(brain.liveness, here, "C11")
    assert not policy.blocks_somebody(brain.liveness, here, "C21")
    assert policy.through_block(brain.config, here, "C11", brain.liveness) == ({"C11", "C21"}, True)
    decision = policy.next_request(brain.config, here, 0.0, "C11", True, brain.planner, brain.conflicts,
                                   brain.liveness)
    assert decision == policy.Request(frozenset({"C11", "C21"}))
    brain, here = passing_c11(grid, Occupancy(held=one(C2="C00", C3="C31")))
    assert policy.through_block(brain.config, here, "C11", brain.liveness) == ({"C11", "C21"}, False)
    assert policy.next_request(brain.config, here, 0.0, "C11", True, brain.planner, brain.conflicts,
                               brain.liveness) == policy.Hold("through")
    brain.liveness.begin_hold(0.0)
    late = brain.config.hold_back + 0.1
    assert policy.next_request(brain.config, here, late, "C11", True, brain.planner, brain.conflicts,
                               brain.liveness) == policy.Request(frozenset())


def test_an_area_in_nobodys_way_is_requested_alone(grid):
    brain, here = passing_c11(grid, Occupancy(held=one(C2="C33")))
    assert policy.through_block(brain.config, here, "C11", brain.liveness) == ({"C11"}, True)
    # somebody waits for an area next to C11: waiting there is in its way
    brain, here = passing_c11(grid, Occupancy(held=one(C2="C33"), wanted=one(C2="C01"), queue=("C2",)))
    assert policy.blocks_somebody(brain.liveness, here, "C11")
