"""Six courier agent processes under the defaults (a committee of 5 drawn from the roster, lazy held, thrifty; real
Zenoh on loopback): the courier outside the committee plans with the occupancy view the committee publishes to it
(it reports what its brain was given on its ``bye`` line), every courier completes missions and the audit of the
merged recording is clean."""

from __future__ import annotations

from pathlib import Path

import pytest

from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.loader import bundled_layout
from minifab.protocol.config import default_committee

pytestmark = pytest.mark.integration


def test_six_couriers_under_the_defaults_and_the_non_member_plans_with_the_committees_view(tmp_path: Path):
    spec = FleetSpec(layout=bundled_layout("minifactory"), couriers=6, workdir=tmp_path, seed=0, monitor=False)
    fleet = Fleet(spec)
    committee = default_committee(fleet.ids)
    assert fleet.protocol.voters == committee and len(committee) == 5  # what every agent is told, explicitly
    (outsider,) = [c for c in fleet.ids if c not in committee]
    with fleet:
        fleet.go(timeout=180)
        fleet.wait_for(lambda: all(fleet.missions_done(c) >= 1 for c in fleet.ids), 240,
                       "a mission done by every courier")
        codes = fleet.stop()
    assert all(code == 0 for code in codes.values()), codes
    summary = fleet.merged_audit()
    assert summary["collisions"] == 0 and summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0 and summary["stuck"] == 0
    assert summary["missions_completed"] >= 6
    byes = {c: fleet.seen(c, "bye")[-1] for c in fleet.ids}
    assert [c for c, bye in byes.items() if not bye["voter"]] == [outsider]
    seen = byes[outsider]["occupancy"]
    # the outsider's brain was handed views naming the others (all five at once, while they stood seated or moved)
    assert seen["nonempty"] > 0 and seen["most"] == 5, seen
    assert all(byes[c]["occupancy"]["nonempty"] > 0 for c in committee)
