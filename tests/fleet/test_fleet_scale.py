"""50 couriers in virtual time on a generated checkerboard grid (the 4 × 4 grid seats at most 8: a held area blocks
its ≤ 4 neighbours). The one-hour run of issue 6 is marked ``slow`` (run with ``MINIFAB_SLOW=1``): with every
courier a voter, the protocol costs O(N) messages per acquisition, each voter's scheduling O(waiting × grants)
conflict tests, ≈ 3–15 s of wall time per simulated second at N = 50 (docs/fleet-sim.md, "Limits")."""

from __future__ import annotations

import os

import pytest

from minifab.agents.fleet_sim import FleetConfig, FleetSim
from minifab.agents.layout import load_layout
from minifab.agents.layout_gen import grid_toml

slow = pytest.mark.skipif(not os.environ.get("MINIFAB_SLOW"), reason="one simulated hour of 50 couriers takes hours "
                          "of wall time with the all-voter protocol; set MINIFAB_SLOW=1")


@pytest.fixture(scope="module")
def big_grid(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "grid-16x16.toml"
    path.write_text(grid_toml(16, 16))
    return load_layout(path)


def check(summary, seconds):
    assert summary["collisions"] == 0
    assert summary["area_violations"] == 0
    assert summary["reservation_overlaps"] == 0
    assert summary["checks"]["node_reservation_overlaps"] == 0
    assert summary["longest_wait_s"] < summary["wait_bound_s"]
    assert summary["brain"]["handovers"] > summary["couriers"]  # the fleet moves
    print(f"50 couriers, {seconds:g} simulated s: {summary['missions_completed']} missions "
          f"({summary['throughput_per_min']} /min), longest wait {summary['longest_wait_s']} s, "
          f"wall {summary['wall_seconds']} s")


def test_fifty_couriers_safe_and_moving(big_grid):
    seconds = 8.0
    summary = FleetSim(big_grid, FleetConfig(couriers=50, sim_seconds=seconds, seed=0, audit="fast")).run()
    check(summary, seconds)


@slow
def test_fifty_couriers_one_hour(big_grid):
    seconds = 3600.0
    summary = FleetSim(big_grid, FleetConfig(couriers=50, sim_seconds=seconds, seed=0, audit="fast")).run()
    check(summary, seconds)
    assert summary["missions_completed"] >= 50
