"""Liveness analysis of a layout's area graph: where a courier may wait, how many couriers it seats, and corridors
that admit no passing (`minifab layout check`, docs/fleet-sim.md "Layout analysis").

Pure: it reads the layout's areas, transitions (the *route graph*: one directed edge per transition, one-ways
honoured), stations and the conflict relation (`minifab.layouts.conflicts`), nothing else.

* **Blocked set** of area A: A and every area conflicting with it — what a courier resting in A keeps others out of.
* **Waiting place** (a *siding*): an area A whose blocked set holds no other place, and such that every two other
  places that can reach each other in the route graph (same strongly connected component) still can once A's
  blocked set is removed: a courier resting there blocks no through route between the places missions go to
  (station areas; a layout without stations uses every area).
* **Seats**: the largest set of pairwise non-conflicting areas (every courier must hold its own area: the largest
  fleet the layout can place at once). Exact per connected component of the conflict graph: by König's theorem
  when it is bipartite (grids), else by branch and bound up to a search budget; otherwise a greedy lower bound
  (``seats_exact`` False). **Waiting seats**: the same over waiting places only — how many couriers can wait at
  once without blocking a through route.
* **Corridors that admit no passing**: maximal chains of two or more consecutive areas of degree 2 in the
  undirected route graph, and bridges of it (a single connection between two parts). A corridor is *two-way* when
  some transition along it runs in both directions: two couriers can meet head-on there and one must back out, so
  `minifab layout check` warns about it. One-way corridors (a loop's lanes) only queue.

Not detected: checkerboard corridors two cells wide (a ladder in the route graph, no chain, no bridge), where the
two cells of a column conflict so nobody passes either (docs/fleet-sim.md "Limits").
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass

import networkx as nx

from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.model import Layout
from minifab.protocol.conflicts import ConflictRelation

__all__ = ["BRANCH_LIMIT", "SEARCH_BUDGET", "Corridor", "LayoutAnalysis", "analyse", "blocked_set", "max_independent",
           "queue_areas", "route_graph", "wait_areas", "waiting_places"]

#: Branch-and-bound calls before `max_independent` settles for the best set found (non-bipartite components).
SEARCH_BUDGET = 200_000
#: Non-bipartite components larger than this get the greedy answer only (``seats_exact`` False).
BRANCH_LIMIT = 120


@dataclass(frozen=True)
class Corridor:
    """Areas in order along a corridor that admits no passing; ``kind`` "chain" or "bridge"; ``two_way``: some
    transition along it runs both ways (head-on meetings possible).

    Parameters
    ----------
    areas : tuple of str
        The corridor's area ids in order along it (two or more).
    kind : str
        "chain" (consecutive areas of degree 2 in the undirected route graph) or "bridge" (a path of bridges of it).
    two_way : bool
        Whether some transition between consecutive areas of the corridor runs in both directions.
    """

    areas: tuple[str, ...]
    kind: str
    two_way: bool


@dataclass(frozen=True)
class LayoutAnalysis:
    """The analysis of one layout (see the module docstring); `as_dict` gives the ``--json`` keys.

    Parameters
    ----------
    areas : int
        The number of areas in the layout.
    seats : int
        The size of the largest set of pairwise non-conflicting areas found (`max_independent` over every area).
    seats_exact : bool
        Whether ``seats`` is proven largest (False: a lower bound).
    waiting_places : tuple of str
        The waiting places (`waiting_places`), in file order.
    waiting_seats : int
        The size of the largest set of pairwise non-conflicting waiting places found.
    waiting_seats_exact : bool
        Whether ``waiting_seats`` is proven largest (False: a lower bound).
    corridors : tuple of Corridor
        The corridors that admit no passing: the chains first, then the bridges.
    """

    areas: int
    seats: int
    seats_exact: bool
    waiting_places: tuple[str, ...]
    waiting_seats: int
    waiting_seats_exact: bool
    corridors: tuple[Corridor, ...]

    @property
    def warnings(self) -> tuple[str, ...]:
        """One line per two-way corridor that admits no passing."""
        return tuple(f"{c.kind} {'-'.join(c.areas)} admits no passing and runs both ways: couriers meeting "
                     "head-on there must back out" for c in self.corridors if c.two_way)

    def as_dict(self) -> dict:
        """The analysis as the ``--json`` output of `minifab layout check`.

        Returns
        -------
        dict
            The fields by name (tuples as lists, each corridor a dict of ``areas``, ``kind``, ``two_way``) and
            ``warnings`` (`warnings`, as a list).
        """
        return {
            "areas": self.areas,
            "seats": self.seats,
            "seats_exact": self.seats_exact,
            "waiting_places": list(self.waiting_places),
            "waiting_seats": self.waiting_seats,
            "waiting_seats_exact": self.waiting_seats_exact,
            "corridors": [{"areas": list(c.areas), "kind": c.kind, "two_way": c.two_way} for c in self.corridors],
            "warnings": list(self.warnings),
        }


def route_graph(layout: Layout) -> nx.DiGraph:
    """Areas as nodes (file order), one edge per transition.

    Parameters
    ----------
    layout : Layout
        The layout whose areas and transitions make the graph.

    Returns
    -------
    networkx.DiGraph
        The route graph: every area id a node, in file order; an edge source → target per transition.
    """
    graph = nx.DiGraph()
    graph.add_nodes_from(a.id for a in layout.areas)
    graph.add_edges_from((t.source, t.target) for t in layout.transitions)
    return graph


def blocked_set(conflicts: ConflictRelation, area: str) -> frozenset[str]:
    """``area`` and every area conflicting with it.

    Parameters
    ----------
    conflicts : ConflictRelation
        The layout's conflict relation.
    area : str
        The id of the area a courier rests in.

    Returns
    -------
    frozenset of str
        ``area`` and the areas conflicting with it: what a courier resting in ``area`` keeps others out of.
    """
    return frozenset(conflicts.neighbours(area)) | {area}


def _reach(adjacency: dict[str, list[str]], start: str, blocked: frozenset[str]) -> set[str]:
    """Areas reachable from ``start`` along ``adjacency`` avoiding ``blocked``."""
    seen = {start}
    stack = [start]
    while stack:
        for nxt in adjacency[stack.pop()]:
            if nxt not in seen and nxt not in blocked:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def waiting_places(layout: Layout, conflicts: ConflictRelation, graph: nx.DiGraph | None = None) -> tuple[str, ...]:
    """Areas where a resting courier blocks no through route between places (module docstring), in file order.

    Parameters
    ----------
    layout : Layout
        The layout; its station areas are the places missions go to (every area if it has no stations).
    conflicts : ConflictRelation
        The layout's conflict relation (blocked sets).
    graph : networkx.DiGraph or None, optional
        The layout's route graph (`route_graph`), if already built; None builds it.

    Returns
    -------
    tuple of str
        The ids of the waiting places, in the layout's file order.
    """
    graph = graph if graph is not None else route_graph(layout)
    places = sorted({s.area for s in layout.stations}) or [a.id for a in layout.areas]
    forward = {n: list(graph.successors(n)) for n in graph}
    backward = {n: list(graph.predecessors(n)) for n in graph}
    groups: dict[int, list[str]] = {}  # places by strongly connected component of the route graph
    for index, component in enumerate(nx.strongly_connected_components(graph)):
        members = [p for p in places if p in component]
        if members:
            groups[index] = members
    found = []
    for area in (a.id for a in layout.areas):
        blocked = blocked_set(conflicts, area)
        if any(p in blocked for p in places if p != area):
            continue  # a courier resting here keeps another place's area out of reach
        for members in groups.values():
            rest = [p for p in members if p != area]
            if len(rest) < 2:
                continue
            ahead, behind = _reach(forward, rest[0], blocked), _reach(backward, rest[0], blocked)
            if not all(p in ahead and p in behind for p in rest):
                break  # two places that reached each other no longer do
        else:
            found.append(area)
    return tuple(found)


def queue_areas(layout: Layout, conflicts: ConflictRelation, places: Iterable[str]) -> tuple[str, ...]:
    """One-way areas (every transition into and out of them is one-way) conflicting with no waiting place of
    ``places``: a courier waiting there only queues behind the couriers ahead on its lane (nobody meets it
    head-on) and keeps no courier out of a siding.

    Parameters
    ----------
    layout : Layout
        The layout; only areas with at least one outgoing transition count.
    conflicts : ConflictRelation
        The layout's conflict relation.
    places : iterable of str
        The waiting places (`waiting_places`); they are not queue areas themselves.

    Returns
    -------
    tuple of str
        The ids of the queue areas, in the layout's file order.
    """
    two_way = {(t.source, t.target) for t in layout.transitions} & {(t.target, t.source) for t in layout.transitions}
    touched = {a for pair in two_way for a in pair}
    sidings = set(places)
    return tuple(a.id for a in layout.areas if a.id not in touched and a.id not in sidings
                 and not blocked_set(conflicts, a.id) & sidings and layout.transitions_from(a.id))


def wait_areas(layout: Layout, conflicts: ConflictRelation | None = None) -> frozenset[str]:
    """Where the brain's block reservation lets a courier wait (docs/fleet-sim.md, "The coordination policy"):
    the waiting places and the queue areas.

    Parameters
    ----------
    layout : Layout
        The layout.
    conflicts : ConflictRelation or None, optional
        The layout's conflict relation; None computes it (`conflict_relation`).

    Returns
    -------
    frozenset of str
        The waiting places (`waiting_places`) and the queue areas (`queue_areas`).
    """
    conflicts = conflicts or conflict_relation(layout)
    places = waiting_places(layout, conflicts)
    return frozenset(places) | frozenset(queue_areas(layout, conflicts, places))


def max_independent(nodes: Iterable[str], conflicts: ConflictRelation, budget: int = SEARCH_BUDGET
                    ) -> tuple[frozenset[str], bool]:
    """A largest set of pairwise non-conflicting ``nodes`` and whether it is proven largest (branch and bound with
    the degree ≤ 1 rule; past ``budget`` calls the best set found so far, greedy at worst).

    Exact by König's theorem on each bipartite component of the conflict graph among ``nodes``; other components
    are searched with branch and bound, or get the greedy answer only when larger than `BRANCH_LIMIT`.

    Parameters
    ----------
    nodes : iterable of str
        The area ids to choose from (repeats ignored); conflicts with areas outside them do not count.
    conflicts : ConflictRelation
        The conflict relation between the areas.
    budget : int, optional
        Branch-and-bound calls allowed per non-bipartite component (default `SEARCH_BUDGET`); 0 or less: greedy only.

    Returns
    -------
    tuple of (frozenset of str, bool)
        The set found, and whether it is proven largest (every component exact).
    """
    nodes = list(dict.fromkeys(nodes))
    graph = nx.Graph()
    graph.add_nodes_from(nodes)
    graph.add_edges_from((n, m) for n in nodes for m in conflicts.neighbours(n) if m != n and m in graph)
    chosen: set[str] = set()
    exact = True
    for part in nx.connected_components(graph):
        piece = graph.subgraph(part)
        if nx.is_bipartite(piece):  # König: the complement of a minimum vertex cover (a maximum matching)
            top = {n for n, side in nx.bipartite.color(piece).items() if side == 0}
            matching = nx.bipartite.hopcroft_karp_matching(piece, top_nodes=top)
            reached = {n for n in top if n not in matching}  # alternating paths from the unmatched top nodes
            stack = list(reached)
            while stack:
                for m in piece[stack.pop()]:  # top → bottom by a non-matching edge, back by the matching one
                    if m not in reached:
                        reached.add(m)
                        partner = matching.get(m)
                        if partner is not None and partner not in reached:
                            reached.add(partner)
                            stack.append(partner)
            chosen |= {n for n in part if (n in top) == (n in reached)}
            continue
        found, proven = _branch_and_bound(sorted(part), {n: frozenset(piece[n]) for n in part},
                                          budget if len(part) <= BRANCH_LIMIT else 0)
        chosen |= found
        exact = exact and proven
    return frozenset(chosen), exact


def _branch_and_bound(nodes: list[str], adjacency: dict[str, frozenset[str]], budget: int
                      ) -> tuple[frozenset[str], bool]:
    """`max_independent` on one component: branch and bound with the degree ≤ 1 rule (budget 0: greedy only)."""
    calls = [0]

    def greedy(alive: frozenset[str]) -> frozenset[str]:
        chosen: set[str] = set()
        left = set(alive)
        while left:
            node = min(left, key=lambda n: (len(adjacency[n] & left), n))
            chosen.add(node)
            left -= adjacency[node] | {node}
        return frozenset(chosen)

    best = [greedy(frozenset(nodes))]

    def search(alive: frozenset[str], chosen: frozenset[str]) -> None:
        calls[0] += 1
        while True:  # a node with ≤ 1 live neighbour belongs to some largest set: take it
            low = next((n for n in sorted(alive) if len(adjacency[n] & alive) <= 1), None)
            if low is None:
                break
            chosen |= {low}
            alive -= adjacency[low] | {low}
        if not alive:
            if len(chosen) > len(best[0]):
                best[0] = chosen
            return
        if len(chosen) + len(alive) <= len(best[0]):  # even taking every live node does not win
            return
        if calls[0] > budget:
            candidate = chosen | greedy(alive)
            if len(candidate) > len(best[0]):
                best[0] = candidate
            return
        pivot = max(sorted(alive), key=lambda n: len(adjacency[n] & alive))
        search(alive - adjacency[pivot] - {pivot}, chosen | {pivot})
        search(alive - {pivot}, chosen)

    if budget <= 0:
        return best[0], False
    search(frozenset(nodes), frozenset())
    return best[0], calls[0] <= budget


def _corridors(layout: Layout, graph: nx.DiGraph) -> tuple[Corridor, ...]:
    undirected = nx.Graph(graph.to_undirected(as_view=True))
    undirected.remove_edges_from(nx.selfloop_edges(undirected))

    def two_way(areas: tuple[str, ...]) -> bool:
        return any(graph.has_edge(a, b) and graph.has_edge(b, a) for a, b in itertools.pairwise(areas))

    found: list[Corridor] = []
    inner = {n for n in undirected if undirected.degree(n) == 2}
    seen: set[str] = set()
    order = [a.id for a in layout.areas]
    for start in order:
        if start not in inner or start in seen:
            continue
        chain = [start]
        seen.add(start)
        for at_end in (True, False):  # through degree-2 areas, both ways
            node = start
            while True:
                step = [m for m in sorted(undirected[node]) if m in inner and m not in seen]
                if not step:
                    break
                node = step[0]
                seen.add(node)
                chain.insert(len(chain) if at_end else 0, node)
        if len(chain) >= 2:
            areas = tuple(chain)
            found.append(Corridor(areas, "chain", two_way(areas)))
    in_chain = {a for c in found for a in c.areas}
    bridges = nx.Graph(e for e in nx.bridges(undirected) if not (e[0] in in_chain and e[1] in in_chain))
    for part in sorted((sorted(p) for p in nx.connected_components(bridges)), key=lambda p: order.index(p[0])):
        piece = bridges.subgraph(part)
        ends = sorted((n for n in part if piece.degree(n) == 1), key=order.index)
        if len(ends) == 2 and all(piece.degree(n) <= 2 for n in part):  # a path of bridges: one corridor
            areas = tuple(nx.shortest_path(piece, ends[0], ends[1]))
            found.append(Corridor(areas, "bridge", two_way(areas)))
            continue
        for a, b in sorted(tuple(sorted(e, key=order.index)) for e in piece.edges):
            found.append(Corridor((a, b), "bridge", two_way((a, b))))
    return tuple(found)


def analyse(layout: Layout, conflicts: ConflictRelation | None = None) -> LayoutAnalysis:
    """The layout's waiting places, seats and corridors without passing (module docstring).

    Parameters
    ----------
    layout : Layout
        The layout to analyse.
    conflicts : ConflictRelation or None, optional
        The layout's conflict relation; None computes it (`conflict_relation`).

    Returns
    -------
    LayoutAnalysis
        Its area count, seats, waiting places and waiting seats, and corridors that admit no passing.
    """
    conflicts = conflicts or conflict_relation(layout)
    graph = route_graph(layout)
    places = waiting_places(layout, conflicts, graph)
    seats, exact = max_independent((a.id for a in layout.areas), conflicts)
    waiting, waiting_exact = max_independent(places, conflicts)
    return LayoutAnalysis(len(layout.areas), len(seats), exact, places, len(waiting), waiting_exact,
                          _corridors(layout, graph))
