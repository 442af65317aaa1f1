"""Chained execution through the shipped layouts and the `sim-route` / `bench route` commands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from minifab.agents.cli import main
from minifab.agents.planning.route_sim import simulate_route
from minifab.agents.planning.routing import shortest_route
from minifab.control.chain import ChainedController, simulate_chain
from minifab.control.hybrid import HybridController
from minifab.layouts.loader import bundled_layout, load_layout

DT = 1e-3


@pytest.fixture(scope="module")
def corridor():
    layout = load_layout(bundled_layout("l-corridor"))
    return layout, shortest_route(layout, "load", "unload")


def test_chain_hands_over_at_speed_and_arrives(corridor):
    _, route = corridor
    run = simulate_route(route, control_period=DT)
    assert run.arrived_at is not None
    assert [leg for _, leg in run.handovers] == [0, 1, 2]
    assert np.all(np.diff(run.legs) >= 0) and set(np.diff(run.legs)) <= {0, 1}
    speeds = np.linalg.norm(run.trace.v[:, :2], axis=1)
    for t, leg in run.handovers[1:]:
        step = round(t / DT)
        assert speeds[step] > 0.2, "hand-over must happen at speed, not at rest"
        cert = run.certificates[leg]
        assert cert.domain.contains(run.trace.x[step])
        assert HybridController(cert).in_domain(run.trace.x[step], run.trace.v[step])
    assert run.boundary_margins().min() >= -1e-9


def test_stopping_at_transition_goals_only_when_told_and_slower(corridor):
    _, route = corridor
    rolling = simulate_route(route, control_period=DT)
    stopping = simulate_route(route, control_period=DT, stop_at_transitions=True)
    assert stopping.arrived_at is not None
    assert rolling.arrived_at < stopping.arrived_at - 0.3
    for t, leg in stopping.handovers[1:]:
        step = round(t / DT)
        goal = stopping.certificates[leg - 1].goal
        assert np.allclose(stopping.trace.x[step], goal, atol=1e-4)
        assert np.linalg.norm(stopping.trace.v[step]) <= 1e-3


def test_chain_never_goes_backwards(corridor):
    _, route = corridor
    chain = ChainedController([t.certificate for t in route.transitions] + [route.target.certificate])
    x, v = np.array(route.source.pose), np.zeros(3)
    legs = []
    for _ in range(3000):
        out = chain.step(x, v)
        legs.append(chain.active)
        x, v = x + v * DT + 0.5 * DT * DT * np.asarray(out.u), v + DT * np.asarray(out.u)
    assert legs == sorted(legs) and legs[-1] == 2
    # Back in the first area's domain at rest, the chain stays on its last leg.
    chain.step(np.array(route.source.pose), np.zeros(3))
    assert chain.active == 2


def test_single_leg_chain_is_the_hybrid_controller(corridor):
    _, route = corridor
    cert = route.target.certificate
    run = simulate_chain([cert], (1.05, 0.3, 0.0), (0.0, 0.0, 0.0), 3.0, DT)
    assert run.arrived_at is not None and run.handovers == ((0.0, 0),)


def test_sim_route_json(tmp_path, capsys):
    out, plot = tmp_path / "run.json", tmp_path / "run.png"
    status = main(["sim-route", str(bundled_layout("l-corridor")), "--from", "load", "--to", "unload",
                   "--json", str(out), "--plot", str(plot), "--control-period", "0.001"])
    assert status == 0
    report = json.loads(out.read_text())
    for key in ("modes", "switches", "settled_at", "max_upsilon", "max_velocity_norm", "min_boundary_margin",
                "final", "certificate", "areas", "arrived_at", "samples"):
        assert key in report
    assert [a for _, a in report["areas"]] == ["A1", "A2", "A3"]
    assert report["areas"][0][0] == 0.0
    assert report["arrived_at"] is not None and report["max_upsilon"] <= 1.0 + 1e-9
    assert report["min_boundary_margin"] >= -1e-9 and report["max_velocity_norm"] < 1.0
    assert set(report["final"]) == {"x", "v"} and report["final"]["x"] == pytest.approx([1.05, 0.8, 0.0], abs=1e-4)
    samples = np.asarray(report["samples"])
    assert samples.shape[1] == 4 and samples[0, 0] == 0.0
    assert np.max(np.diff(samples[:, 0])) <= 0.010 + 1e-12
    assert samples[-1, 0] >= report["arrived_at"]
    assert plot.read_bytes()[:4] == b"\x89PNG"
    assert "areas entered: A1" in capsys.readouterr().out


def test_bench_route_prints_both_times(capsys):
    assert main(["bench", "route", "--control-period", "0.001"]) == 0
    out = capsys.readouterr().out
    assert "no intermediate stops" in out and "stop at each transition goal" in out and "faster" in out
