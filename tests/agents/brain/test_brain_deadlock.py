"""CourierBrain's liveness rules without a simulation: wait-for cycles seen from the brain's own knowledge
(`Occupancy`), who breaks a cycle (the member that can get out of the way, not blindly the protocol's yielder), make
way again after a retreat, parking stations by courier number, causal time stamps (docs/fleet-sim.md)."""

from __future__ import annotations

import pytest

from minifab.agents.brain.actions import RequestAreas, WithdrawRequest
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.planning.missions import ScriptedMissions
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.protocol.outputs import Deadlock, Granted


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


@pytest.fixture(scope="module")
def factory():
    return load_layout(bundled_layout("minifactory"))


def actions(out, kind):
    return [a for a in out.actions if isinstance(a, kind)]


def deadlock_records(out):
    return [r for r in out.records if r.type == "deadlock"]


def leaving_sw(grid):
    """C4 dwelt at sw (C00) and leaves for e1: it waits at rest in C00 for C10."""
    brain = CourierBrain(grid, "C4", ScriptedMissions({"C4": ["e1"]}))
    brain.start(0.0, grid.station("sw").pose, (0.0, 0.0, 0.0), held={"C00"}, station="sw")
    assert brain.plan.areas == ("C00", "C10", "C11", "C21") and brain.pending == "C10"
    brain.settle(0.1)
    return brain


def arriving_sw(grid):
    """C1 comes to sw from C11: it waits at rest in C11 for C01."""
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}))
    x = grid.transition("C11", "C01").goal
    brain.start(0.0, x, (0.0, 0.0, 0.0), held={"C11"}, area="C11", target="sw")
    assert brain.plan.areas == ("C11", "C01", "C00") and brain.pending == "C01"
    brain.settle(0.1)
    return brain


def fire(brain):
    return brain.wake(brain.wake_at)


def test_swap_at_a_corner_station_the_courier_that_can_move_breaks_it(grid):
    """C4 in the corner C00 wants C10 (next to C1's C11); C1 wants C01 (next to C4's C00). C4 has no free
    neighbour, C1 has two (C12, C21): C1 steps aside at its first check, C4 keeps its request."""
    c4 = leaving_sw(grid)
    c4.occupancy_source = lambda: Occupancy(held={"C1": frozenset({"C11"})}, wanted={"C1": frozenset({"C01"})})
    c1 = arriving_sw(grid)
    c1.occupancy_source = lambda: Occupancy(held={"C4": frozenset({"C00"})}, wanted={"C4": frozenset({"C10"})})

    for _ in range(c4.config.escalate + 2):  # not the breaker and cannot break it: it waits, however long
        out = fire(c4)
        assert not actions(out, WithdrawRequest) and c4.pending == "C10"
    assert c4.stats["deadlocks"] == 1  # recorded once per wait

    out = fire(c1)
    assert [r.event for r in deadlock_records(out)] == ["detected"]
    assert actions(out, WithdrawRequest) == [WithdrawRequest(frozenset({"C01"}), None)]
    requested = actions(out, RequestAreas)
    assert requested and requested[0].areas in (frozenset({"C12"}), frozenset({"C21"}))  # out of C4's way
    assert c1.plan.kind == "retreat" and c1.stats["retreats"] == 1
    out = c1.on_protocol(1.0, Granted("C1#2", requested[0].areas))
    assert [r.event for r in deadlock_records(out)] == ["resolved"]


def test_protocol_yielder_that_cannot_move_keeps_its_request(grid):
    """The protocol names the youngest request's courier; when that one is boxed in, the member that can get out
    of the way yields instead (before: the yielder withdrew, backed off, asked again and was the youngest again)."""
    busy_for_c4 = Occupancy(held={"C1": frozenset({"C11"})}, wanted={"C1": frozenset({"C01"})})
    c4 = leaving_sw(grid)
    out = c4.on_protocol(0.6, Deadlock(("C4", "C1"), "C4", "C4#1"), busy_for_c4)
    assert [r.event for r in deadlock_records(out)] == ["detected"]
    assert not out.actions and c4.pending == "C10"

    busy_for_c1 = Occupancy(held={"C4": frozenset({"C00"})}, wanted={"C4": frozenset({"C10"})})
    c1 = arriving_sw(grid)
    out = c1.on_protocol(0.6, Deadlock(("C1", "C4"), "C4", "C4#1"), busy_for_c1)
    assert actions(out, WithdrawRequest) == [WithdrawRequest(frozenset({"C01"}), None)]
    assert actions(out, RequestAreas) and c1.plan.kind == "retreat"


def test_nobody_can_move_the_named_yielder_gives_up_its_request(grid):
    """Both boxed in (C1's free neighbours are taken by a third courier): the old rule, the yielder withdraws."""
    busy = Occupancy(held={"C4": frozenset({"C00"}), "C2": frozenset({"C22"})}, wanted={"C4": frozenset({"C10"})})
    c1 = arriving_sw(grid)
    out = c1.on_protocol(0.6, Deadlock(("C1", "C4"), "C1", "C1#1"), busy)
    assert actions(out, WithdrawRequest) == [WithdrawRequest(frozenset({"C01"}), "C1#1")]
    assert c1.stats["backoffs"] == 1 and c1.wake_at is not None  # asks again later


def test_after_a_retreat_it_makes_way_again_when_somebody_waits_for_its_area(grid):
    """Paused after a retreat into C12: while nobody needs it to move it sits out its pause; once C3 waits for C13
    (next to C12), C1 moves at once, before its pause is over, into an area out of C3's way (going on with its
    mission if that way is free, else stepping aside again: a chain of make-way)."""
    c1 = arriving_sw(grid)
    others = {"held": {"C4": frozenset({"C00"}), "C2": frozenset({"C21"})}, "wanted": {"C4": frozenset({"C10"})}}
    c1.occupancy_source = lambda: Occupancy(**others)
    out = fire(c1)
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"C12"}))]  # C21 is taken now
    c1.on_protocol(0.5, Granted("C1#2", frozenset({"C12"})))
    c1.hand_over(0.6)
    c1.settle(1.0)
    assert c1.plan is None and c1.area == "C12"
    pause_end = c1.liveness.pause_until
    out = fire(c1)
    assert not out.actions and c1.plan is None and c1.wake_at is not None  # nobody waits on it: still pausing
    others.update(held={"C4": frozenset({"C10"}), "C3": frozenset({"C03"})}, wanted={"C3": frozenset({"C13"})})
    now = c1.wake_at
    assert now < pause_end
    out = fire(c1)
    requested = actions(out, RequestAreas)
    assert requested and c1.plan is not None
    (into,) = requested[0].areas
    assert not c1.conflicts.conflicts(into, "C13") and not c1.conflicts.conflicts(into, "C03")


def test_make_way_chains_when_the_mission_is_blocked_too(grid):
    """As above, but C1's mission cannot start either (C02 and C11 are next to C3's and C4's areas): it steps
    aside into C22, the only area out of everybody's way."""
    c1 = arriving_sw(grid)
    others = {"held": {"C4": frozenset({"C00"}), "C2": frozenset({"C21"})}, "wanted": {"C4": frozenset({"C10"})}}
    c1.occupancy_source = lambda: Occupancy(**others)
    fire(c1)
    c1.on_protocol(0.5, Granted("C1#2", frozenset({"C12"})))
    c1.hand_over(0.6)
    c1.settle(1.0)
    others.update(held={"C4": frozenset({"C10"}), "C3": frozenset({"C03"}), "C2": frozenset({"C33"})},
                  wanted={"C3": frozenset({"C13"})})
    c1.liveness.pause_until = c1.wake_at + 1.0  # still pausing when it looks
    out = fire(c1)
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"C22"}))]
    assert c1.stats["make_way"] == 1 and c1.plan.kind == "retreat"


def test_parking_stations_by_courier_number_and_free_first(factory):
    parks = sorted(s.id for s in factory.stations if s.id.startswith("park"))
    assert len(parks) == 2
    brains = {c: CourierBrain(factory, c, ScriptedMissions({})) for c in ("C1", "C2", "C3", "C4")}
    assert [b.park_station for b in brains.values()] == [parks[0], parks[1], parks[0], parks[1]]
    taken = factory.station(parks[0]).area
    brains["C3"].occupancy_source = lambda: Occupancy(held={"C1": frozenset({taken})})
    assert brains["C3"].liveness.choose_park() == parks[1]  # its own is taken: the other one
    assert brains["C1"].liveness.choose_park() == parks[0]


def test_records_are_stamped_monotonically(grid):
    """A runtime may hand a grant a rounding error *before* the request that caused it (the fleet simulation's
    timers run a hair after the event loop's clock): the grant record must not precede the request record."""
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": ["ne"]}))
    out = brain.start(1.0000000000000002, grid.station("sw").pose, (0.0, 0.0, 0.0))
    request = out.records[-1]
    assert request.type == "request"
    out = brain.on_protocol(1.0, Granted("C1#0", frozenset({"C00"})))
    grant = next(r for r in out.records if r.type == "grant")
    assert grant.t >= request.t


def test_holds_back_from_boxing_in_the_courier_leaving_its_target_station(grid):
    """C1 goes to se (C30) where C3 still stands: entering C21 would conflict with both ways out of C30 (C20,
    C31), so C1 waits in C11 without asking for C21, until C3 is gone (or `hold_back` s have passed)."""
    others = {"held": {"C3": frozenset({"C30"})}}
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}))
    brain.occupancy_source = lambda: Occupancy(**others)
    x = grid.transition("C11", "C21").goal
    out = brain.start(0.0, x, (0.0, 0.0, 0.0), held={"C11"}, area="C11", target="se")
    assert brain.plan.areas[:2] == ("C11", "C21")
    assert not actions(out, RequestAreas) and brain.pending is None and brain.stats["holds"] == 1
    brain.settle(0.01)
    assert brain.wake_at is not None
    out = fire(brain)
    assert not actions(out, RequestAreas)  # still there
    others["held"] = {"C3": frozenset({"C20"})}  # C3 has left C30: nobody left to box in
    out = fire(brain)
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"C21"}))]


def test_holding_back_is_bounded(grid):
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": []}))
    brain.occupancy_source = lambda: Occupancy(held={"C3": frozenset({"C30"})})
    x = grid.transition("C11", "C21").goal
    brain.start(0.0, x, (0.0, 0.0, 0.0), held={"C11"}, area="C11", target="se")
    brain.settle(0.01)
    requested = []
    while not requested and brain.wake_at is not None and brain.wake_at < 10.0:
        requested = actions(fire(brain), RequestAreas)
    assert requested == [RequestAreas(frozenset({"C21"}))]
    assert brain.pending_since <= brain.config.hold_back + 0.5
