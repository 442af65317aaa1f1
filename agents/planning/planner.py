"""Routing from where a courier *is* (an area and a pose) to a station, and retreat moves, for `CourierBrain`.

`minifab.agents.planning.routing` routes station → station; a courier that re-routes around a deadlock, retreats or
restarts is somewhere else: at rest at a transition goal or wherever it stopped. `RoutePlanner` searches the same
transition graph (same edge costs: `leg_time` plus `SWITCH_PENALTY`, one-ways honoured) from a pseudo-station at the
pose, with an adjacency index so large layouts stay cheap, and caches answers (positions at rest repeat: stations,
goals).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import networkx as nx

from minifab.agents.planning.routing import SWITCH_PENALTY, Route, cruise_speed, leg_time
from minifab.control.certify import Certificate
from minifab.layouts.model import Layout, Station, Transition

START, END = ("start",), ("end",)


@dataclass(frozen=True)
class Leg:
    """One controller of a plan: drive inside ``area`` to ``certificate.goal`` (certified for that area)."""

    area: str
    certificate: Certificate

    @property
    def goal(self) -> tuple[float, float, float]:
        return self.certificate.goal


@dataclass(frozen=True)
class Plan:
    """Legs to follow in order. ``kind``: "mission" (ends at station ``target``) or "retreat" (ends at rest in a
    neighbouring area; the mission to ``target`` is planned again from there)."""

    legs: tuple[Leg, ...]
    target: str
    kind: str = "mission"

    @property
    def areas(self) -> tuple[str, ...]:
        return tuple(leg.area for leg in self.legs)


class RoutePlanner:
    """Routes from (area, pose) to a station over one layout's transition graph; answers are cached."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.outgoing: dict[str, list[Transition]] = {a.id: [] for a in layout.areas}
        for t in layout.transitions:
            self.outgoing[t.source].append(t)
        self.stations_in: dict[str, list[Station]] = {a.id: [] for a in layout.areas}
        for s in layout.stations:
            self.stations_in[s.area].append(s)
        self._cache: dict[tuple, tuple[Route, ...]] = {}
        self._base: nx.DiGraph | None = None
        self._succ: list[list[tuple[float, int]]] | None = None
        self._wait_areas: frozenset[str] | None = None
        self._waiting_places: frozenset[str] | None = None

    def waiting_places(self, conflicts) -> frozenset[str]:
        """The layout's waiting places (`minifab.layouts.analysis.waiting_places`), once."""
        if self._waiting_places is None:
            from minifab.layouts.analysis import waiting_places

            self._waiting_places = frozenset(waiting_places(self.layout, conflicts))
        return self._waiting_places

    def wait_areas(self, conflicts) -> frozenset[str]:
        """Where a courier may wait under the block reservation (`minifab.layouts.analysis.wait_areas`), once."""
        if self._wait_areas is None:
            from minifab.layouts.analysis import wait_areas

            self._wait_areas = wait_areas(self.layout, conflicts)
        return self._wait_areas

    # --- graph ------------------------------------------------------------------------------------------------
    def _base_graph(self) -> nx.DiGraph:
        """Transitions as nodes, an edge t → n when n leaves the area t enters (no immediate U-turn)."""
        if self._base is None:
            graph = nx.DiGraph()
            for t in self.layout.transitions:
                graph.add_node(("t", t.source, t.target), transition=t)
            for t in self.layout.transitions:
                for n in self.outgoing[t.target]:
                    if n.target != t.source:
                        graph.add_edge(("t", t.source, t.target), ("t", n.source, n.target),
                                       weight=SWITCH_PENALTY + leg_time(t.goal, n.goal, cruise_speed(
                                           self.layout, n.certificate)))
            self._base = graph
        return self._base

    def routes(self, area: str, pose: Sequence[float], target: str, *, avoid: Iterable[str] = (),
               k: int = 1) -> tuple[Route, ...]:
        """Up to k fastest routes from ``pose`` in ``area`` to station ``target`` visiting no area twice and
        entering no area of ``avoid`` (the current and the target area are never avoided)."""
        pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        blocked = frozenset(avoid) - {area, self.layout.station(target).area}
        key = (area, pose, target, blocked, k)
        found = self._cache.get(key)
        if found is None:
            found = self._search(area, pose, target, blocked, k)
            if len(self._cache) > 20000:
                self._cache.clear()
            self._cache[key] = found
        return found

    def _index(self) -> None:
        """The base graph as plain adjacency lists over transition numbers (no networkx on the hot path), and the
        fastest cruise speed of the layout per axis (for the A* bound)."""
        graph = self._base_graph()
        self._transitions = list(self.layout.transitions)
        number = {("t", t.source, t.target): i for i, t in enumerate(self._transitions)}
        self._succ = [[(d["weight"], number[m]) for m, d in graph.adj[("t", t.source, t.target)].items()]
                      for t in self._transitions]
        self._out_numbers = {a: [number[("t", t.source, t.target)] for t in ts] for a, ts in self.outgoing.items()}
        speeds = [cruise_speed(self.layout, c) for c in
                  [t.certificate for t in self._transitions] + [s.certificate for s in self.layout.stations]]
        self._vmax = (max(s[0] for s in speeds), max(s[1] for s in speeds))

    def _search(self, area, pose, target_id, blocked, k) -> tuple[Route, ...]:
        if k == 1:
            found = self._fastest(area, pose, target_id, blocked)
            if found is not None:
                return found
        return self._simple_paths(area, pose, target_id, blocked, k)

    def _fastest(self, area, pose, target_id, blocked) -> tuple[Route, ...] | None:
        """A* over the transition graph (same costs as `_simple_paths`; the bound `leg_time` at the layout's top
        speed is consistent): the fastest route, () if there is none, or None when the fastest path enters an area
        twice (then `_simple_paths` looks further)."""
        if self._succ is None:
            self._index()
        layout = self.layout
        target = layout.station(target_id)
        goal_pose, goal_area = target.pose, target.area
        transitions, succ, vmax = self._transitions, self._succ, self._vmax
        speed_end = cruise_speed(layout, target.certificate)
        end = -1  # the number of the END node; START is -2

        def bound(i: int) -> float:
            return leg_time(transitions[i].goal, goal_pose, vmax)

        def allowed(i: int) -> bool:
            t = transitions[i]
            return t.source not in blocked and t.target not in blocked

        cost_of: dict[int, float] = {}
        parent: dict[int, int] = {}
        heap: list[tuple[float, float, int, int]] = []
        if area == goal_area:
            heapq.heappush(heap, ((c := leg_time(pose, goal_pose, speed_end)), c, end, -2))
        for i in self._out_numbers[area]:
            if allowed(i):
                t = transitions[i]
                c = SWITCH_PENALTY + leg_time(pose, t.goal, cruise_speed(layout, t.certificate))
                heapq.heappush(heap, (c + bound(i), c, i, -2))
        while heap:
            _, cost, node, via = heapq.heappop(heap)
            if node in cost_of:
                continue
            cost_of[node] = cost
            parent[node] = via
            if node == end:
                break
            t = transitions[node]
            if t.target == goal_area:  # (END is not settled yet: settling it ends the search)
                c = cost + leg_time(t.goal, goal_pose, speed_end)
                heapq.heappush(heap, (c, c, end, node))
            for weight, nxt in succ[node]:
                if nxt not in cost_of and allowed(nxt):
                    c = cost + weight
                    heapq.heappush(heap, (c + bound(nxt), c, nxt, node))
        if end not in cost_of:
            return ()
        path: list[Transition] = []
        node = parent[end]
        while node != -2:
            path.append(transitions[node])
            node = parent[node]
        path.reverse()
        areas = (area, *(t.target for t in path))
        if len(set(areas)) != len(areas):
            return None
        here = Station(f"@{area}", pose, area, 0.0)
        return (Route(here, target, areas, tuple(path), cost_of[end]),)

    def _simple_paths(self, area, pose, target_id, blocked, k) -> tuple[Route, ...]:
        layout = self.layout
        here = Station(f"@{area}", pose, area, 0.0)
        target = layout.station(target_id)
        graph = self._base_graph()
        if blocked:
            graph = graph.subgraph(n for n, d in graph.nodes(data=True)
                                   if d["transition"].source not in blocked and d["transition"].target not in blocked)
        graph = nx.DiGraph(graph)
        graph.add_nodes_from([START, END])
        for t in self.outgoing[area]:
            node = ("t", t.source, t.target)
            if node in graph:
                graph.add_edge(START, node, weight=SWITCH_PENALTY + leg_time(pose, t.goal, cruise_speed(
                    layout, t.certificate)))
        for t in layout.transitions:
            node = ("t", t.source, t.target)
            if t.target == target.area and node in graph:
                speed = cruise_speed(layout, target.certificate)
                graph.add_edge(node, END, weight=leg_time(t.goal, target.pose, speed))
        if area == target.area:
            graph.add_edge(START, END, weight=leg_time(pose, target.pose, cruise_speed(layout, target.certificate)))
        found: list[Route] = []
        try:
            for path in nx.shortest_simple_paths(graph, START, END, weight="weight"):
                transitions = tuple(graph.nodes[n]["transition"] for n in path[1:-1])
                areas = (area, *(t.target for t in transitions))
                if len(set(areas)) != len(areas):
                    continue
                cost = sum(graph.edges[a, b]["weight"] for a, b in itertools.pairwise(path))
                found.append(Route(here, target, areas, transitions, cost))
                if len(found) >= k:
                    break
        except nx.NetworkXNoPath:
            pass
        return tuple(found)

    # --- plans ------------------------------------------------------------------------------------------------
    def mission_plan(self, area: str, pose, target: str, *, avoid: Iterable[str] = ()) -> Plan | None:
        """The fastest plan to station ``target`` (None if every route enters ``avoid``)."""
        found = self.routes(area, pose, target, avoid=avoid)
        return plan_from_route(found[0]) if found else None

    def retreat_goals(self, area: str, exclude: str) -> list[tuple[float, Certificate]]:
        """Certified goals of ``area``'s controller to park at: its stations and its transition goals, except the
        one towards ``exclude``; with the distance from that transition goal (farther first)."""
        back = next((t.goal for t in self.outgoing[area] if t.target == exclude), None)
        goals = [s.certificate for s in self.stations_in[area] if s.certificate is not None]
        goals += [t.certificate for t in self.outgoing[area] if t.target != exclude and t.certificate is not None]
        ref = back or (goals[0].goal if goals else (0.0, 0.0, 0.0))
        scored = [(abs(c.goal[0] - ref[0]) + abs(c.goal[1] - ref[1]), c) for c in goals]
        scored.sort(key=lambda item: -item[0])
        return scored

    def retreat_plan(self, area: str, into: str, target: str) -> Plan | None:
        """Move from ``area`` into the neighbouring area ``into`` and park there (then plan to ``target`` again)."""
        step = next((t for t in self.outgoing[area] if t.target == into), None)
        if step is None or step.certificate is None:
            return None
        goals = self.retreat_goals(into, area)
        if not goals:
            return None
        return Plan((Leg(area, step.certificate), Leg(into, goals[0][1])), target, "retreat")


def plan_from_route(route: Route) -> Plan:
    certificates = [t.certificate for t in route.transitions] + [route.target.certificate]
    if any(c is None for c in certificates):
        raise ValueError("the layout was loaded without certificates: load it with certify_goals=True")
    return Plan(tuple(Leg(a, c) for a, c in zip(route.areas, certificates, strict=True)), route.target.id)
