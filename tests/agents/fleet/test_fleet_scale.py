"""50 couriers in virtual time on generated checkerboard grids (the bundled 4 × 4 grid seats at most 8: a held area
blocks its ≤ 4 neighbours), with every courier a voter and with a committee of 5 voters (docs/fleet-sim.md, "Voter
committee"). Density decides the waits: 50 couriers flow on a 24 × 24 grid (waits of seconds) but jam a 16 × 16 one
(waits of minutes), so the long runs use the 24 × 24 grid. The one-hour run of issue 6 takes about 26 minutes and
carries the ``slow`` marker (``pytest -m slow``; `.ci/run` runs it after the default suite); the default suite runs
50 couriers for 30 simulated s."""

from __future__ import annotations

import pytest

from minifab.agents.fleet.simulation import FleetConfig, FleetSim, simulate_fleets
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import load_layout

#: The two default-suite runs on the 16 × 16 grid: every courier a voter (8 s), the default committee (30 s).
RUNS = {"all vote": FleetConfig(couriers=50, sim_seconds=8.0, seed=0, audit="fast", voters=None),
        "committee": FleetConfig(couriers=50, sim_seconds=30.0, seed=0, audit="fast")}


@pytest.fixture(scope="module")
def big_grid_runs(tmp_path_factory):
    """Both runs at once, in two worker processes (each loads the layout; the summaries do not depend on it)."""
    path = tmp_path_factory.mktemp("grid") / "grid-16x16.toml"
    path.write_text(grid_toml(16, 16))
    return dict(zip(RUNS, simulate_fleets([(path, config) for config in RUNS.values()], jobs=2), strict=True))


@pytest.fixture(scope="module")
def wide_grid(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "grid-24x24.toml"
    path.write_text(grid_toml(24, 24))
    return load_layout(path)


def check(summary, seconds):
    assert summary["collisions"] == 0
    assert summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0
    assert summary["checks"]["node_reservation_overlaps"] == 0
    assert summary["longest_wait_s"] < summary["wait_bound_s"]
    assert summary["brain"]["handovers"] > summary["couriers"]  # the fleet moves
    print(f"50 couriers, {len(summary['voters'])} voters, {seconds:g} simulated s: {summary['missions_completed']} "
          f"missions ({summary['throughput_per_min']} /min), longest wait {summary['longest_wait_s']} s, "
          f"deadlocks {summary['deadlocks_detected']} ({summary['deadlocks_resolved']} resolved), "
          f"wall {summary['wall_seconds']} s")


def test_fifty_couriers_safe_and_moving(big_grid_runs):
    summary = big_grid_runs["all vote"]
    assert len(summary["voters"]) == 50
    check(summary, RUNS["all vote"].sim_seconds)


def test_fifty_couriers_with_a_committee_safe_and_moving(big_grid_runs):
    summary = big_grid_runs["committee"]
    seconds = RUNS["committee"].sim_seconds
    assert summary["voters"] == ["C1", "C19", "C28", "C37", "C46"]  # the default: `default_committee`, as real agents
    assert summary["occupancy"]["non_members"]["nonempty"] > 0  # the 45 others plan with the committee's views
    check(summary, seconds)


@pytest.mark.slow  # about 26 min: .ci/run runs it after the default suite
def test_fifty_couriers_one_hour(wide_grid):
    """Issue 6: 50 couriers, one simulated hour, committee of 5 voters, 24 × 24 grid (docs/fleet-sim.md, "Limits",
    for the measured figures)."""
    seconds = 3600.0
    summary = FleetSim(wide_grid, FleetConfig(couriers=50, sim_seconds=seconds, seed=0, audit="fast",
                                              voters=5)).run()
    check(summary, seconds)
    assert summary["missions_completed"] >= 40 * summary["couriers"]  # ≥ 40 missions per courier and hour
    assert summary["deadlocks_resolved"] >= summary["deadlocks_detected"] - summary["couriers"]
