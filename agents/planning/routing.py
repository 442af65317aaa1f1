"""Routing over a layout's area graph (networkx): shortest expected time, one-way transitions, alternatives.

The area graph has one node per area and one edge A → B per transition (one-ways already removed by the loader).
The time of a route depends on where each area is entered, so routes are searched on the *transition graph*: its
nodes are the start station, the transitions and the destination station, and an edge from one to the next costs
the expected travel time between their points in the area joining them, `leg_time`. `routes` gives the k fastest
routes that visit no area twice (for re-routing around areas held by others, pass `avoid`).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import networkx as nx

from minifab.agents.errors import InputError
from minifab.layouts.model import Layout, Station, Transition

START, END = ("start",), ("end",)
#: Expected extra time (s) per controller switch: a tie-breaker favouring routes with fewer transitions.
SWITCH_PENALTY = 0.02


@dataclass(frozen=True)
class Route:
    """From a station to a station: the areas in order, the transition taken out of each but the last, the cost."""

    source: Station
    target: Station
    areas: tuple[str, ...]
    transitions: tuple[Transition, ...]
    expected_time: float  # s, the sum of the legs' `leg_time` plus SWITCH_PENALTY per transition

    def legs(self) -> list[tuple[str, tuple[float, float, float]]]:
        """(area, goal) for each controller of the chain: the transition goals, then the destination pose."""
        goals = [t.goal for t in self.transitions] + [self.target.pose]
        return list(zip(self.areas, goals, strict=True))

    def as_dict(self) -> dict:
        return {
            "from": self.source.id,
            "to": self.target.id,
            "areas": list(self.areas),
            "transitions": [
                {"from": t.source, "to": t.target, "goal": list(t.goal), "clearance": t.clearance}
                for t in self.transitions
            ],
            "goal": list(self.target.pose),
            "expected_time": self.expected_time,
        }


def cruise_speed(layout: Layout, goal_certificate) -> tuple[float, float]:
    """The translation speeds (x, y) of a leg: its certificate's scaled V*, else the layout's unscaled V*."""
    vstar = goal_certificate.vstar if goal_certificate is not None else layout.params.vstar
    return (vstar[0], vstar[1])


def leg_time(start: Sequence[float], goal: Sequence[float], speed: tuple[float, float]) -> float:
    """Expected time from `start` to `goal`: the separable field (eq. 9, 10) drives each axis at up to V*_j, so
    the slower axis decides, max_j |Δ_j| / V*_j (an estimate: it ignores the slow-down within α of the goal)."""
    return max(abs(goal[0] - start[0]) / speed[0], abs(goal[1] - start[1]) / speed[1])


def area_graph(layout: Layout) -> nx.DiGraph:
    """Areas as nodes, transitions as edges (attribute `transition`), one-ways honoured."""
    graph = nx.DiGraph()
    for area in layout.areas:
        graph.add_node(area.id, area=area)
    for transition in layout.transitions:
        graph.add_edge(transition.source, transition.target, transition=transition)
    return graph


def transition_graph(layout: Layout, source: Station, target: Station, avoid: Iterable[str] = ()) -> nx.DiGraph:
    """Start, transitions and end as nodes; edges weighted by `leg_time` (`weight`), areas in `avoid` left out."""
    blocked = set(avoid) - {source.area, target.area}
    usable = [t for t in layout.transitions if t.source not in blocked and t.target not in blocked]
    graph = nx.DiGraph()
    graph.add_nodes_from([START, END])
    for t in usable:
        graph.add_node(("t", t.source, t.target), transition=t)
    for t in usable:
        node = ("t", t.source, t.target)
        if t.source == source.area:
            graph.add_edge(
                START,
                node,
                weight=SWITCH_PENALTY + leg_time(source.pose, t.goal, cruise_speed(layout, t.certificate)),
                area=t.source,
            )
        if t.target == target.area:
            graph.add_edge(
                node, END, weight=leg_time(t.goal, target.pose, cruise_speed(layout, target.certificate)), area=t.target
            )
        for nxt in usable:
            if nxt.source == t.target and nxt.target != t.source:
                graph.add_edge(
                    node,
                    ("t", nxt.source, nxt.target),
                    weight=SWITCH_PENALTY + leg_time(t.goal, nxt.goal, cruise_speed(layout, nxt.certificate)),
                    area=nxt.source,
                )
    if source.area == target.area:
        graph.add_edge(
            START,
            END,
            weight=leg_time(source.pose, target.pose, cruise_speed(layout, target.certificate)),
            area=source.area,
        )
    return graph


def _route_from_path(layout: Layout, source: Station, target: Station, path, graph: nx.DiGraph) -> Route:
    transitions = tuple(graph.nodes[node]["transition"] for node in path[1:-1])
    areas = (source.area, *(t.target for t in transitions))
    cost = sum(graph.edges[a, b]["weight"] for a, b in itertools.pairwise(path))
    return Route(source, target, areas, transitions, cost)


def routes(layout: Layout, from_station: str, to_station: str, k: int = 3, avoid: Iterable[str] = ()) -> list[Route]:
    """The k fastest routes (fewer if fewer exist) visiting no area twice; [] if none exists."""
    source, target = layout.station(from_station), layout.station(to_station)
    graph = transition_graph(layout, source, target, avoid)
    found: list[Route] = []
    try:
        for path in nx.shortest_simple_paths(graph, START, END, weight="weight"):
            route = _route_from_path(layout, source, target, path, graph)
            if len(set(route.areas)) == len(route.areas):
                found.append(route)
                if len(found) >= k:
                    break
    except nx.NetworkXNoPath:
        return found
    return found


def shortest_route(layout: Layout, from_station: str, to_station: str, avoid: Iterable[str] = ()) -> Route:
    """The fastest route, or InputError naming the stations if there is none."""
    found = routes(layout, from_station, to_station, k=1, avoid=avoid)
    if not found:
        raise InputError(
            f"{layout.path}: no route from station {from_station!r} to station {to_station!r}"
            + (f" avoiding {sorted(set(avoid))}" if avoid else "")
        )
    return found[0]
