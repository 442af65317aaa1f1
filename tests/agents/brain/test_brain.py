"""CourierBrain unit tests: reserve ahead, hand-over only when held and in domain, release on take-over,
brake-and-wait without a grant, deadlock → yield → re-route/retreat, restart recovery."""

from __future__ import annotations

import pytest

from minifab.agents.brain.actions import HOLD, ReleaseAreas, RequestAreas, WithdrawRequest
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.planning.missions import ScriptedMissions
from minifab.control.hybrid import HybridController
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.protocol.outputs import Deadlock, Granted

DT = 1e-3


@pytest.fixture(scope="module")
def corridor():
    return load_layout(bundled_layout("l-corridor"))


@pytest.fixture(scope="module")
def grid():
    return load_layout(bundled_layout("grid"))


def actions(out, kind):
    return [a for a in out.actions if isinstance(a, kind)]


def drive(brain, x, v, t, steps, on_step=None):
    """Step the brain and the plant (exact ZOH of ẍ = u) for ``steps`` control periods."""
    for _ in range(steps):
        out = brain.step(t, x, v)
        if on_step is not None and on_step(t, x, v, out):
            return x, v, t, out
        u = out.command.u
        x = tuple(x[i] + v[i] * DT + 0.5 * DT * DT * u[i] for i in range(3))
        v = tuple(v[i] + DT * u[i] for i in range(3))
        t += DT
    return x, v, t, None


def booted(layout, target):
    brain = CourierBrain(layout, "C1", ScriptedMissions({"C1": [target]}))
    start = layout.station("load")
    out = brain.start(0.0, start.pose, (0.0, 0.0, 0.0))
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"A1"}))]
    assert brain.phase == "boot" and out.command == HOLD
    # no motion before the start area is held
    assert brain.step(0.001, start.pose, (0.0, 0.0, 0.0)).command == HOLD
    out = brain.on_protocol(0.002, Granted("C1#0", frozenset({"A1"})))
    return brain, out


def test_holds_start_area_then_reserves_ahead(corridor):
    brain, out = booted(corridor, "unload")
    assert brain.phase == "travel" and brain.current_leg.area == "A1"
    # reserve ahead: the next area is requested at once, while travelling in A1
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"A2"}))]
    assert [r.type for r in out.records] == ["grant", "mission", "request"]


def test_brakes_and_waits_without_grant_then_hands_over_and_releases(corridor):
    brain, _ = booted(corridor, "unload")
    a1 = corridor.area("A1").domain
    goal = brain.current_leg.goal
    seen = []

    def watch(t, x, v, out):
        seen.append(a1.margin(x))
        assert not actions(out, ReleaseAreas) and brain.leg == 0
        return False

    x, v, t, _ = drive(brain, corridor.station("load").pose, (0.0, 0.0, 0.0), 0.002, 4000, watch)
    assert min(seen) >= 0.0  # stayed inside A1's domain: the footprint never left A1
    assert brain.at_rest and brain.leg == 0  # stopped at the transition goal, waiting
    assert abs(x[0] - goal[0]) < 1e-4 and abs(x[1] - goal[1]) < 1e-4
    brain.on_protocol(t, Granted("C1#1", frozenset({"A2"})))
    out = brain.step(t, x, v)
    assert brain.leg == 1 and brain.area == "A2"
    assert actions(out, ReleaseAreas) == [ReleaseAreas(frozenset({"A1"}))]  # released at the take-over
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"A3"}))]  # and reserves ahead again
    assert HybridController(brain.current_leg.certificate).in_domain(x, v)


def test_hands_over_at_speed_only_when_held_and_in_domain(corridor):
    brain, _ = booted(corridor, "unload")
    brain.on_protocol(0.003, Granted("C1#1", frozenset({"A2"})))  # on time
    nxt = HybridController(brain.next_leg.certificate)
    state = {}

    def watch(t, x, v, out):
        if brain.leg == 1:
            state.update(x=x, v=v, out=out)
            return True
        assert not nxt.in_domain(x, v) or not actions(out, ReleaseAreas)
        return False

    drive(brain, corridor.station("load").pose, (0.0, 0.0, 0.0), 0.003, 4000, watch)
    assert state, "never handed over"
    speed = (state["v"][0] ** 2 + state["v"][1] ** 2) ** 0.5
    assert speed > 0.05  # at speed, no stop at the transition goal
    assert nxt.in_domain(state["x"], state["v"])
    assert actions(state["out"], ReleaseAreas) == [ReleaseAreas(frozenset({"A1"}))]


def test_deadlock_yield_withdraws_and_reroutes_or_retreats(grid):
    brain = CourierBrain(grid, "C2", ScriptedMissions({"C2": ["sw"]}))
    ne = grid.station("ne")
    brain.start(0.0, ne.pose, (0.0, 0.0, 0.0), held={"C33"}, station="ne")
    first = brain.pending
    assert first is not None
    brain.settle(0.5)  # at rest at the transition goal, the next area not granted
    deadlock = Deadlock(("C1", "C2"), "C2", "C2#1")
    out = brain.on_protocol(0.6, deadlock, Occupancy(held={"C1": frozenset({"C11"})},
                                                      wanted={"C1": frozenset({first})}))
    assert actions(out, WithdrawRequest) == [WithdrawRequest(frozenset({first}), "C2#1")]
    requested = actions(out, RequestAreas)
    assert requested and requested[0].areas != frozenset({first})  # a different way out
    assert brain.stats["reroutes"] + brain.stats["retreats"] == 1
    assert [r.event for r in out.records if r.type == "deadlock"] == ["detected"]
    out = brain.on_protocol(0.7, Granted("C2#2", requested[0].areas))
    assert [r.event for r in out.records if r.type == "deadlock"] == ["resolved"]


def test_not_the_yielder_keeps_waiting_first_time(grid):
    brain = CourierBrain(grid, "C1", ScriptedMissions({"C1": ["ne"]}))
    brain.start(0.0, grid.station("sw").pose, (0.0, 0.0, 0.0), held={"C00"}, station="sw")
    out = brain.on_protocol(0.6, Deadlock(("C1", "C2"), "C2", "C2#1"))
    assert not out.actions and brain.pending is not None


def test_restart_recovers_from_holdings_and_position(corridor):
    # crashed mid-transition holding A1 and A2, now (at rest) at a point of A2's domain only
    t = corridor.transition("A2", "A3")
    x = (t.goal[0] - 0.1, corridor.station("load").pose[1], 0.0)
    assert corridor.area("A2").domain.margin(x) > 0 and corridor.area("A1").domain.margin(x) < 0
    brain = CourierBrain(corridor, "C1", ScriptedMissions({"C1": []}))
    out = brain.start(5.0, x, (0.0, 0.0, 0.0), held={"A1", "A2"}, target="unload")
    assert brain.area == "A2" and brain.phase == "travel"
    assert actions(out, ReleaseAreas) == [ReleaseAreas(frozenset({"A1"}))]  # footprint is inside A2
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"A3"}))]
    assert brain.plan.areas == ("A2", "A3") and brain.plan.target == "unload"


def test_restart_outside_held_areas_requests_where_it_is(corridor):
    brain = CourierBrain(corridor, "C1", ScriptedMissions({"C1": ["unload"]}))
    out = brain.start(1.0, corridor.station("load").pose, (0.0, 0.0, 0.0), held=())
    assert actions(out, RequestAreas) == [RequestAreas(frozenset({"A1"}))] and brain.phase == "boot"
