"""The view's pure parts: `FleetState` (holdings, queues, wait-for cycles, verdicts from records) and the replay's
frames and `Playback` clock."""

from __future__ import annotations

import json

import pytest

from minifab.agents.monitor.auditor import AuditGeometry
from minifab.agents.recording import Deadlock, Header, Mission, Request, Reservation, State
from minifab.agents.view.fleet_state import FleetState, layout_json
from minifab.agents.view.sources import Playback, ReplayFeed
from minifab.layouts.loader import load_layout


@pytest.fixture(scope="module")
def layout(vt):
    return load_layout(vt.TWO_LANES, certify_goals=False)


def test_holdings_queues_and_a_wait_for_cycle(layout):
    fleet = FleetState(AuditGeometry.from_layout(layout))
    fleet.feed(Header(layout="two-lanes.toml", footprint=(0.12, 0.12), couriers=("C1", "C2")))
    for record in (Reservation("grant", 0.0, "C1", "sw"), Reservation("grant", 0.0, "C2", "east"),
                   State(0.1, "C1", (0.15, 0.15, 0.0), (0.0, 0.0, 0.0), "v", "sw", ("sw",)),
                   Mission(0.1, "C1", "start", "s2"), Request(0.2, "C1", "se"), Request(0.3, "C2", "se")):
        fleet.feed(record)
    state = json.loads(json.dumps(fleet.state()))  # JSON all the way
    c1, c2 = state["couriers"]["C1"], state["couriers"]["C2"]
    assert c1["held"] == ["sw"] and c1["waits_for"] == ["se"] and c1["blocked_by"] == ["C2"]  # se overlaps C2's east
    assert c1["mission"] == "s2" and c1["x"] == [0.15, 0.15, 0.0] and c2["x"] is None
    assert c2["waits_for"] == ["se"] and c2["blocked_by"] == ["C1"]  # se overlaps C1's sw
    assert state["cycles"] == [{"cycle": ["C1", "C2"], "source": "wait-for graph"}]
    assert state["verdict"]["clean"]
    fleet.feed(Deadlock(0.4, "C1", "detected", ("C1", "C2"), "C2"))
    assert {"source": "deadlock record", "cycle": ["C1", "C2"]}.items() <= fleet.state()["cycles"][1].items()
    fleet.feed(Reservation("grant", 0.5, "C2", "se"))  # an overlap: se overlaps C1's sw
    verdict = fleet.state()["verdict"]
    assert not verdict["clean"] and verdict["reservation_overlaps"] == 1
    assert "C2 granted se while C1 holds sw" in verdict["alarms"][0]


def test_layout_picture(layout):
    picture = layout_json(layout)
    assert picture["bounds"] == [0.0, 0.0, 1.4, 0.6] and picture["footprint"] == [0.12, 0.12]
    assert {a["id"] for a in picture["areas"]} == {"sw", "se", "nw", "ne", "east"}


def test_replay_frames_and_the_playback_clock(tmp_path, vt):
    feed = ReplayFeed([str(vt.write_recording(tmp_path / "run.jsonl", violate=False))], playing=False)
    assert feed.times[0] == 0.0 and feed.times[-1] == pytest.approx(3.005)  # C2 is 5 ms behind
    assert all(b - a == pytest.approx(0.05) for a, b in zip(feed.times[:-2], feed.times[1:-1], strict=True))
    feed.control({"cmd": "seek", "t": 1.0})
    frame = json.loads(feed.frame())
    assert frame["t"] == pytest.approx(1.0) and frame["playback"]["playing"] is False
    assert frame["couriers"]["C1"]["x"][0] == pytest.approx(0.15 + 0.65 * 0.25, abs=0.01)
    clock = Playback(0.0, 10.0, 2.0, playing=True, speed=2.0, since=100.0)
    assert clock.now(101.0) == pytest.approx(4.0)
    clock.apply({"cmd": "pause"}, 101.0)
    assert clock.now(200.0) == pytest.approx(4.0)
    clock.apply({"cmd": "seek", "t": 99.0}, 200.0)
    assert clock.now(300.0) == 10.0
    clock.apply({"cmd": "play"}, 300.0)  # at the end: play starts over
    assert clock.now(301.0) == pytest.approx(2.0)


def test_a_live_view_that_joins_late_seeds_holdings_from_the_first_state(layout):
    moving = [State(5.0 + 0.01 * k, "C1", (0.15 + 0.01 * k, 0.15, 0.0), (1.0, 0.0, 0.0), "v", "sw", ("sw",))
              for k in range(20)]  # C1 drives inside sw, whose grant was before the view started
    late = FleetState(AuditGeometry.from_layout(layout), join_late=True)
    strict = FleetState(AuditGeometry.from_layout(layout))
    for record in moving:
        late.feed(record)
        strict.feed(record)
    assert late.state()["verdict"]["clean"] and late.state()["couriers"]["C1"]["held"] == ["sw"]
    assert strict.state()["verdict"]["area_violations"] == 1  # a recording must have its grants
    late.feed(State(5.3, "C1", (0.5, 0.45, 0.0), (0.0, 0.0, 0.0), "v", "sw", ("sw",)))  # into nw, never granted
    assert late.state()["verdict"]["area_violations"] == 1
