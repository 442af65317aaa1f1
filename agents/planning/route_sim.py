"""One courier through a layout's chain of area controllers: simulation and its JSON report (`minifab sim-route`)."""

from __future__ import annotations

import numpy as np

from minifab.agents.errors import InputError
from minifab.agents.planning.routing import Route
from minifab.control.chain import ChainTrace, simulate_chain
from minifab.control.errors import ControlError
from minifab.control.report import run_report
from minifab.layouts.model import Layout

#: Default control period (s) of `sim-route`, as in scenario files.
DEFAULT_CONTROL_PERIOD = 1e-4
#: Interval (s) of the `samples` of the report (the issue asks for at least every 10 ms).
SAMPLE_PERIOD = 1e-3


def default_duration(route: Route) -> float:
    """A generous time budget: five times the route's expected time, at least 5 s."""
    return max(5.0, 5.0 * route.expected_time)


def route_legs(route: Route):
    """The chain's certificates: each transition's (for its source area), then the destination station's."""
    certificates = [t.certificate for t in route.transitions] + [route.target.certificate]
    if any(c is None for c in certificates):
        raise InputError("the layout was loaded without certificates: load it with certify_goals=True")
    return certificates


def simulate_route(
    route: Route,
    *,
    control_period: float = DEFAULT_CONTROL_PERIOD,
    duration: float | None = None,
    stop_at_transitions: bool = False,
) -> ChainTrace:
    """Start at rest at the source station, run the chain until arrival at the destination (or `duration`)."""
    legs = route_legs(route)
    stops = range(len(legs) - 1) if stop_at_transitions else ()
    try:
        return simulate_chain(
            legs,
            route.source.pose,
            (0.0, 0.0, 0.0),
            duration or default_duration(route),
            control_period,
            stop_at=stops,
        )
    except ControlError as error:
        raise InputError(f"route {route.source.id} → {route.target.id}: {error}") from None


def samples(run: ChainTrace, period: float = SAMPLE_PERIOD) -> list[list[float]]:
    """[[t, x, y, θ], ...] every `period` (a multiple of the control period), with the final state last."""
    trace = run.trace
    stride = max(1, round(period / trace.dt))
    rows = [[float(t), *map(float, x)] for t, x in zip(trace.t[::stride], trace.x[::stride], strict=True)]
    end = len(trace.t) * trace.dt
    if not rows or rows[-1][0] < end:
        rows.append([float(end), *map(float, trace.final_x)])
    return rows


def route_report(layout: Layout, route: Route, run: ChainTrace) -> dict:
    """`minifab sim`'s keys (for the chain: `certificate` is the last leg's, `min_boundary_margin` is taken in
    the active leg's domain) plus `areas`, `arrived_at`, `samples`, `route` and every leg's certificate."""
    final = run.certificates[-1]
    report = run_report(run.trace, final)
    margins = run.boundary_margins()
    report["min_boundary_margin"] = float(np.min(margins))
    report["settled_at"] = run.arrived_at
    report["areas"] = [[t, route.areas[leg]] for t, leg in run.handovers]
    report["arrived_at"] = run.arrived_at
    report["samples"] = samples(run)
    report["route"] = route.as_dict()
    report["legs"] = [
        {"area": area, "goal": list(cert.goal), "certificate": cert.as_dict()}
        for area, cert in zip(route.areas, run.certificates, strict=True)
    ]
    report["layout"] = layout.name
    return report
