"""Unit tests of the agent's parts that need no processes: the persisted physical state, --start parsing, the ideal
plant, and the control loop's counters and drive watchdog."""

from __future__ import annotations

import math
import threading

import pytest

from minifab.agents.errors import InputError
from minifab.agents.planning.planner import RoutePlanner
from minifab.agents.recording import State
from minifab.agents.runtime.agent import parse_start
from minifab.agents.runtime.control_loop import STATE_EVERY, ControlLoop, IdealPlant
from minifab.agents.runtime.pose_store import PhysicalState, load_state, save_state, state_path
from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import bundled_layout, load_layout


def test_physical_state_round_trip_and_bad_files(tmp_path):
    path = state_path(tmp_path / "C1.db")
    assert path.name == "C1.db.courier.json" and load_state(path) is None
    state = PhysicalState(1.5, (0.1, 0.2, 0.0), (0.3, 0.0, 0.0), (0.12, 0.2, 0.0), "w01", "glue", None, 3, 2, 1)
    save_state(path, state)
    assert load_state(path) == state
    path.write_text('{"format": 1, "t": 0, "x": [0, 0], "v": [0, 0, 0], "rest": [0, 0, 0]}')
    with pytest.raises(InputError, match=r"C1\.db\.courier\.json: key 'x'"):
        load_state(path)
    path.write_text("not json")
    with pytest.raises(InputError, match="not JSON"):
        load_state(path)


def test_parse_start():
    layout = load_layout(bundled_layout("minifactory"), certify_goals=False)
    station = layout.stations[0]
    assert parse_start(layout, station.id) == (station.area, tuple(station.pose), station.id)
    area = layout.areas[0].id
    assert parse_start(layout, f"{area}@0.1,0.2,0.0") == (area, (0.1, 0.2, 0.0), None)
    with pytest.raises(LayoutError, match="unknown station 'nowhere'"):
        parse_start(layout, "nowhere")
    with pytest.raises(InputError, match="AREA@X,Y,THETA"):
        parse_start(layout, f"{area}@1,2")


def test_ideal_plant_is_exact_under_a_zero_order_hold():
    a, b = IdealPlant((0, 0, 0), (1.0, 0, 0)), IdealPlant((0, 0, 0), (1.0, 0, 0))
    a.advance((2.0, -1.0, 0.5), 0.01)
    for _ in range(10):
        b.advance((2.0, -1.0, 0.5), 0.001)
    assert all(math.isclose(p, q, abs_tol=1e-12) for p, q in zip(a.x + a.v, b.x + b.v, strict=True))


def test_control_loop_posts_states_every_tenth_tick_and_counts_periods(rt):
    states: list = []
    enough = threading.Event()

    def post(kind, payload):
        if kind == "records":
            states.extend(r for r in payload if isinstance(r, State))
            if len(states) >= 20:
                enough.set()

    brain = rt.FakeBrain()
    loop = ControlLoop(brain, IdealPlant((0.5, 0.5, 0.0)), lambda: 0.0, post)
    loop.start()
    assert enough.wait(30)
    loop.stop()
    loop.join(5)
    stats = loop.stats
    assert stats.ticks == brain.steps
    assert stats.periods >= 20 * STATE_EVERY - STATE_EVERY  # 20 states: 20 grid instants passed
    assert stats.periods == stats.ticks + stats.overruns
    assert loop.physical_state().rest == (0.5, 0.5, 0.0)


def test_drive_watchdog_brakes_inside_the_active_area(rt):
    layout = load_layout(bundled_layout("minifactory"))
    station = layout.stations[0]
    target = next(s for s in layout.stations if s.id != station.id)
    leg = RoutePlanner(layout).mission_plan(station.area, station.pose, target.id).legs[0]
    domain = layout.area(leg.area).domain
    brain = rt.FakeBrain(phase="travel", area=leg.area, current_leg=leg)
    x0 = station.pose
    toward = [g - p for g, p in zip(leg.goal[:2], x0[:2], strict=True)]
    norm = math.hypot(*toward) or 1.0
    plant = IdealPlant(x0, (0.3 * toward[0] / norm, 0.3 * toward[1] / norm, 0.0))
    loop = ControlLoop(brain, plant, lambda: 0.0, lambda kind, payload: None)
    loop._drive_stop(2000)  # a 2 s stall: the drive's safety stop runs over the missed periods
    assert math.hypot(*plant.v) < 1e-6
    assert domain.margin(tuple(plant.x)) >= 0.0  # at rest inside the area it holds
    assert loop.stats.watchdog_stops == 1
