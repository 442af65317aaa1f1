"""The Auditor on synthetic recordings: a clean run is clean, each violation type is detected."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st
from shapely.geometry import Polygon

from minifab.agents.monitor.auditor import Auditor, AuditSettings, footprint_corners
from minifab.agents.recording import Deadlock, Mission, Reservation


def audit(geometry, records, **settings):
    return Auditor(geometry, AuditSettings(**settings)).feed_all(records).summary()


def test_clean_run_is_clean(geometry, synth):
    summary = audit(geometry, synth.synthesise(synth.clean_scripts(), 3.0))
    assert summary["clean"] is True
    for key in ("collisions", "area_violations", "reservation_overlaps", "stuck", "deadlocks_detected"):
        assert summary[key] == 0, key
    assert summary["missions_completed"] == 2
    assert summary["acquire_latency_ms"]["count"] == 4
    assert summary["acquire_latency_ms"]["p99"] == 20.0
    assert summary["longest_wait_s"] == 0.02
    assert summary["throughput_per_min"] == 40.0  # 2 missions in 3 s
    assert summary["warnings"] == {}
    assert set(summary) >= {"missions_completed", "collisions", "area_violations", "reservation_overlaps",
                            "deadlocks_detected", "deadlocks_resolved", "longest_wait_s", "acquire_latency_ms",
                            "throughput_per_min"}


def test_collision_between_unsynchronised_states_is_detected(geometry, synth):
    # C1 parked at (0.3, 0.24) in sw; C2 drives along y = 0.35 (its footprint pokes 1 cm into the south lane).
    c1 = synth.Script("C1", [(0.0, 0.3, 0.24)]).acquire("sw", 0.0, 0.001)
    c2 = synth.Script("C2", [(0.5, 0.05, 0.35), (1.5, 0.55, 0.35)], phase=0.005).acquire("nw", 0.0, 0.001)
    summary = audit(geometry, synth.synthesise([c1, c2], 2.0))
    assert summary["collisions"] == 1  # one episode, however many states it lasts
    first = summary["first_events"]["collisions"][0]
    assert first["couriers"] == ["C1", "C2"]
    # contact starts when |x2 − 0.3| < 0.12, i.e. x2 > 0.18: t > 0.5 + 0.13 / 0.5 = 0.76
    assert 0.76 <= first["t"] <= 0.78
    assert summary["area_violations"] >= 1  # C2's footprint leaves nw as well
    assert summary["clean"] is False


def test_footprints_at_the_same_place_at_different_times_do_not_collide(geometry, synth):
    c1 = synth.Script("C1", [(0.0, 0.3, 0.15), (1.0, 0.3, 0.15), (1.5, 0.1, 0.15)]).acquire("sw", 0.0, 0.001)
    c2 = synth.Script("C2", [(0.0, 0.1, 0.15), (1.5, 0.1, 0.15), (2.5, 0.3, 0.15)], phase=0.003)
    c2.acquire("sw", 0.0, 0.001)
    # C1 leaves (0.3, 0.15) for x = 0.1 over 1.0..1.5 s while C2 ... no: keep them apart in time by design
    c1.keyframes = [(0.0, 0.3, 0.15), (0.5, 0.3, 0.15), (1.0, 0.5, 0.15)]
    c2.keyframes = [(0.0, 0.1, 0.15), (1.2, 0.1, 0.15), (1.6, 0.3, 0.15)]
    # C2 reaches x = 0.3 at 1.6 s; C1 was there until 0.5 s and at x ≥ 0.42 from 0.8 s.
    summary = audit(geometry, synth.synthesise([c1, c2], 2.0))
    assert summary["collisions"] == 0
    assert summary["reservation_overlaps"] == 1  # both hold sw: that is caught, not a collision


def test_area_violation_without_grant_is_detected(geometry, synth):
    c1 = synth.Script("C1", [(0.5, 0.15, 0.15), (1.5, 0.8, 0.15)]).acquire("sw", 0.0, 0.001)
    c1.mission("s2", 0.2, None)
    summary = audit(geometry, synth.synthesise([c1], 2.0))
    assert summary["area_violations"] == 1
    first = summary["first_events"]["area_violations"][0]
    assert first["courier"] == "C1"
    assert first["held_by_grants"] == ["sw"]
    assert first["x"][0] > 0.54  # the footprint (half width 0.06) crosses sw's east edge x = 0.6
    assert summary["collisions"] == summary["reservation_overlaps"] == 0


def test_early_release_is_an_area_violation(geometry, synth):
    c1 = synth.Script("C1", [(0.5, 0.15, 0.15), (2.5, 0.8, 0.15)])
    c1.acquire("sw", 0.0, 0.001).acquire("se", 0.1).release("sw", 0.6)  # x ≈ 0.18: still in sw only
    summary = audit(geometry, synth.synthesise([c1], 3.0))
    assert summary["area_violations"] == 1
    assert abs(summary["first_events"]["area_violations"][0]["t"] - 0.6) < 0.011


def test_conflicting_holdings_are_detected(geometry, synth):
    c1 = synth.Script("C1", [(0.0, 0.15, 0.15)]).acquire("sw", 0.0, 0.001)
    c2 = synth.Script("C2", [(0.0, 1.2, 0.15)]).acquire("east", 0.0, 0.001).acquire("se", 1.0)
    summary = audit(geometry, synth.synthesise([c1, c2], 2.0))
    assert summary["reservation_overlaps"] == 1
    first = summary["first_events"]["reservation_overlaps"][0]
    assert (first["courier"], first["area"], first["conflicts_with"]) == ("C2", "se", {"courier": "C1",
                                                                                         "area": "sw"})
    assert summary["collisions"] == summary["area_violations"] == 0


def test_touching_areas_do_not_conflict(geometry):
    assert not geometry.conflicts.conflicts("sw", "nw")  # they share an edge only
    assert geometry.conflicts.conflicts("sw", "se") and geometry.conflicts.conflicts("sw", "sw")


def test_stuck_courier_is_detected(geometry, synth):
    c1 = synth.Script("C1", [(0.0, 0.15, 0.15)]).acquire("sw", 0.0, 0.001).mission("s2", 0.5, None)
    c1.events.append(synth.Request(0.5, "C1", "se"))  # never granted
    summary = audit(geometry, synth.synthesise([c1], 3.0), stuck_bound=1.0)
    assert summary["stuck"] == 1
    assert 1.5 < summary["first_events"]["stuck"][0]["t"] <= 1.52
    assert summary["longest_wait_s"] == 2.5  # the pending request counts up to the end
    assert summary["pending_requests_at_end"] == 1
    assert audit(geometry, synth.synthesise([c1], 3.0), stuck_bound=5.0)["stuck"] == 0


def test_idle_courier_is_not_stuck(geometry, synth):
    c1 = synth.Script("C1", [(0.0, 0.15, 0.15)]).acquire("sw", 0.0, 0.001)
    c1.events += [Mission(0.1, "C1", "start", "s1"), Mission(0.2, "C1", "done", "s1")]
    assert audit(geometry, synth.synthesise([c1], 3.0), stuck_bound=1.0)["stuck"] == 0


def test_deadlocks_detected_once_and_resolved_by_progress(geometry, synth):
    c1 = synth.Script("C1", [(0.0, 0.15, 0.15)]).acquire("sw", 0.0, 0.001)
    c2 = synth.Script("C2", [(0.0, 1.2, 0.15)]).acquire("east", 0.0, 0.001)
    c1.events += [Deadlock(1.0, "C1", "detected", ("C1", "C2"), "C2")]
    c2.events += [Deadlock(1.01, "C2", "detected", ("C2", "C1"), "C2")]  # the same cycle, reported twice
    c1.events.append(Reservation("grant", 1.5, "C1", "nw"))
    summary = audit(geometry, synth.synthesise([c1, c2], 2.0))
    assert (summary["deadlocks_detected"], summary["deadlocks_resolved"]) == (1, 0)
    c2.events.append(Reservation("grant", 1.8, "C2", "ne"))
    summary = audit(geometry, synth.synthesise([c1, c2], 2.0))
    assert (summary["deadlocks_detected"], summary["deadlocks_resolved"]) == (1, 1)


def test_explicit_deadlock_resolution(geometry, synth):
    c1 = synth.Script("C1", [(0.0, 0.15, 0.15)]).acquire("sw", 0.0, 0.001)
    c1.events += [Deadlock(1.0, "C1", "detected", ("C1", "C2")), Deadlock(1.2, "C1", "resolved", ("C1", "C2"))]
    summary = audit(geometry, synth.synthesise([c1], 2.0))
    assert (summary["deadlocks_detected"], summary["deadlocks_resolved"]) == (1, 1)


rect = st.tuples(st.floats(0.0, 0.6), st.floats(0.0, 0.4), st.floats(-math.pi, math.pi))


@given(rect, rect)
def test_collision_decision_matches_exact_geometry(geometry, synth, a, b):
    """The separating-axis pre-test never hides an overlap shapely measures (invariant over random poses)."""
    from minifab.agents.recording import State

    fp = (0.12, 0.12)
    expected = Polygon(footprint_corners(*a, fp)).intersection(Polygon(footprint_corners(*b, fp))).area > 1e-9
    records = [synth.header(["A", "B"]),
               State(0.0, "A", a, (0.0,), "v", None, ()), State(0.005, "B", b, (0.0,), "v", None, ())]
    assert (audit(geometry, records)["collisions"] == 1) == expected


def test_a_silent_stopped_courier_is_still_an_obstacle(geometry, synth):
    """C1 stops and falls silent (its process killed); C2 later drives into where it stands."""
    c1 = synth.Script("C1", [(0.0, 0.3, 0.15)]).acquire("sw", 0.0, 0.001)
    c2 = synth.Script("C2", [(0.5, 1.1, 0.15), (1.5, 0.2, 0.15)], phase=0.005).acquire("east", 0.0, 0.001)
    records = [synth.header(["C1", "C2"]), *sorted(
        synth.courier_records(c1, 0.5) + synth.courier_records(c2, 2.0), key=lambda r: r.t)]
    summary = audit(geometry, records)
    assert summary["collisions"] == 1
    assert summary["first_events"]["collisions"][0]["t"] > 0.5  # long after C1's last state
