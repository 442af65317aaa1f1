"""The pure wait-for analysis (`minifab.agents.brain.waitfor`): cycles through a courier, none where there is none,
the members that can break a cycle and the breaker every member names alike."""

from __future__ import annotations

import random

import pytest

from minifab.agents.brain.occupancy import Occupancy
from minifab.agents.brain.waitfor import WaitFor, claims
from minifab.agents.planning.planner import RoutePlanner
from minifab.layouts.conflicts import conflict_relation
from minifab.layouts.loader import bundled_layout, load_layout
from minifab.layouts.model import Transition
from minifab.protocol.conflicts import ConflictRelation

CERTIFIED = object()  # stands for a transition's certificate: only its presence matters here


def transitions(edges: dict[str, list[str]], uncertified: tuple[tuple[str, str], ...] = ()):
    """area → outgoing transitions, as `RoutePlanner.outgoing` (no geometry: the analysis never looks at it)."""
    return {a: [Transition(a, b, (0.0, 0.0, 0.0), 0.0, (), None if (a, b) in uncertified else CERTIFIED)
                for b in targets] for a, targets in edges.items()}


def frozen(mapping: dict[str, set[str] | str]) -> dict[str, frozenset[str]]:
    return {c: frozenset({a} if isinstance(a, str) else a) for c, a in mapping.items()}


def view(held, wanted, conflicts, outgoing=None, located=None) -> WaitFor:
    return WaitFor(frozen(held), frozen(wanted), conflicts, outgoing or {}, located or {})


@pytest.fixture(scope="module")
def grid():
    layout = load_layout(bundled_layout("grid"))
    return conflict_relation(layout), RoutePlanner(layout).outgoing


# --- cycles -----------------------------------------------------------------------------------------------------
def test_a_two_courier_swap_is_a_cycle_through_either():
    conflicts = ConflictRelation(areas="AB")
    w = view({"X": "A", "Y": "B"}, {"X": "B", "Y": "A"}, conflicts)
    assert w.cycle_through("X") == ("X", "Y")
    assert w.cycle_through("Y") == ("Y", "X")


def test_the_shortest_cycle_through_the_asker_over_conflicting_areas():
    """X waits for Y (its wanted area conflicts with Y's, not the same one), Y for Z and for X, Z for X: the
    shortest cycle through X is X → Y → X, not X → Y → Z → X."""
    conflicts = ConflictRelation(areas="PQRS", pairs=[("S", "Q")])
    w = view({"X": "P", "Y": "Q", "Z": "R"}, {"X": "S", "Y": {"R", "P"}, "Z": "P"}, conflicts)
    assert w.cycle_through("X") == ("X", "Y")
    w = view({"X": "P", "Y": "Q", "Z": "R"}, {"X": "S", "Y": "R", "Z": "P"}, conflicts)
    assert w.cycle_through("X") == ("X", "Y", "Z")
    assert w.cycle_through("Z") == ("Z", "X", "Y")


def test_no_cycle_in_a_chain_of_waits():
    conflicts = ConflictRelation(areas="PQR")
    w = view({"X": "P", "Y": "Q", "Z": "R"}, {"X": "Q", "Y": "R"}, conflicts)  # Z waits for nothing
    assert w.cycle_through("X") is None and w.cycle_through("Y") is None and w.cycle_through("Z") is None


def test_a_cycle_the_asker_only_waits_behind_is_not_through_it():
    conflicts = ConflictRelation(areas="PQR")
    w = view({"X": "P", "Y": "Q", "Z": "R"}, {"X": "Q", "Y": "R", "Z": "Q"}, conflicts)
    assert w.cycle_through("X") is None
    assert w.cycle_through("Y") == ("Y", "Z")


def test_waiting_for_an_area_nobody_holds_is_no_cycle():
    conflicts = ConflictRelation(areas="PQR")
    assert view({"X": "P", "Y": "Q"}, {"X": "R", "Y": "R"}, conflicts).cycle_through("X") is None


def test_claims_put_the_askers_own_state_last_and_drop_empty_entries():
    occupancy = Occupancy(held=frozen({"Y": "B", "X": "stale", "Z": set()}), wanted=frozen({"Y": "A"}))
    held, wanted = claims(occupancy, "X", {"A"}, "B")
    assert list(held) == ["Y", "X"] and held["X"] == frozenset({"A"})
    assert wanted == {"Y": frozenset({"A"}), "X": frozenset({"B"})}
    assert claims(occupancy, "X", (), None)[1] == {"Y": frozenset({"A"})}


# --- who can break a cycle ----------------------------------------------------------------------------------------
THREE = ConflictRelation(areas=["P", "Q", "R", "P1", "R1", "R2"])
THREE_OUT = transitions({"P": ["Q", "P1"], "Q": ["R"], "R": ["P", "R1", "R2"]})


def three_cycle(**extra_held) -> WaitFor:
    """X (in P) waits for Y (in Q), Y for Z (in R), Z for X: only moves help."""
    return view({"X": "P", "Y": "Q", "Z": "R", **extra_held}, {"X": "Q", "Y": "R", "Z": "P"}, THREE, THREE_OUT)


def test_escapes_are_free_certified_neighbours_out_of_the_predecessors_way():
    w = three_cycle()
    assert w.escapes("X", frozenset({"P"})) == ["P1"]
    assert w.escapes("Y", frozenset({"Q"})) == []  # its only way out is Z's area
    assert w.escapes("Z", frozenset({"R"})) == ["R1", "R2"]  # not into X's P
    assert w.escapes("Z", frozenset({"R1"})) == ["R2"]  # not in the predecessor's way
    assert three_cycle(W="R2").escapes("Z", frozenset({"R"})) == ["R1"]  # not into another courier's area
    uncertified = view({"Z": "R"}, {}, THREE, transitions({"R": ["R1", "R2"]}, uncertified=(("R", "R1"),)))
    assert uncertified.escapes("Z", ()) == ["R2"]


def test_a_member_holding_several_areas_has_no_known_area_unless_located():
    w = view({"X": {"P", "Q"}}, {}, THREE, THREE_OUT)
    assert w.area_of("X") is None and w.escapes("X", ()) == []
    located = view({"X": {"P", "Q"}}, {}, THREE, THREE_OUT, located={"X": "R"})
    assert located.escapes("X", ()) == ["R1", "R2"]  # not back into P, which it holds


def test_break_options_and_the_breaker_with_the_most_ways_out():
    w = three_cycle()
    cycle = ("X", "Y", "Z")
    assert w.break_options(cycle) == {"X": (0, 1), "Z": (0, 2)}
    assert w.breaker(cycle, None) == "Z"
    assert w.breaker(cycle, "X") == "X"  # the protocol's yielder, since it can
    assert w.breaker(cycle, "Y") == "Z"  # the yielder cannot: the member that can most easily
    assert w.breaks(cycle, "X") and not w.breaks(cycle, "Y")


def test_nobody_can_break_it():
    w = three_cycle(W1="P1", W2="R1", W3="R2")
    assert w.break_options(("X", "Y", "Z")) == {}
    assert w.breaker(("X", "Y", "Z"), "X") is None


def test_a_withdrawal_beats_any_move():
    """X (in Q, three ways out) is waited for behind its holdings; Y is waited for behind its request only (X
    wants A, which conflicts with the Q that Y waits for): Y withdrawing is enough, and it is the breaker."""
    conflicts = ConflictRelation(areas=["A", "B", "Q", "Q1", "Q2", "Q3"], pairs=[("A", "Q")])
    out = transitions({"Q": ["Q1", "Q2", "Q3"]})
    w = view({"X": "Q", "Y": "B"}, {"X": "A", "Y": "Q"}, conflicts, out)
    assert w.break_options(("X", "Y")) == {"X": (0, 3), "Y": (1, 0)}
    assert w.breaker(("X", "Y"), None) == "Y"


# --- every member names the same breaker --------------------------------------------------------------------------
def member_views(held: dict[str, str], wanted: dict[str, str], conflicts, outgoing) -> dict[str, WaitFor]:
    """Each courier's own `WaitFor`: its state, and the others' from an `Occupancy` as its node would know it."""
    views = {}
    for me in held:
        others = Occupancy(held=frozen({c: a for c, a in held.items() if c != me}),
                           wanted=frozen({c: a for c, a in wanted.items() if c != me}))
        views[me] = WaitFor.seen_by(me, held[me], {held[me]}, wanted.get(me), others, conflicts, outgoing)
    return views


def test_the_corner_swap_on_the_grid_every_member_names_the_courier_that_can_move(grid):
    """C4 in the corner C00 wants C10 (next to C1's C11), C1 wants C01 (next to C00): only C1 has free neighbours."""
    conflicts, outgoing = grid
    views = member_views({"C4": "C00", "C1": "C11"}, {"C4": "C10", "C1": "C01"}, conflicts, outgoing)
    cycles = {me: w.cycle_through(me) for me, w in views.items()}
    assert cycles == {"C4": ("C4", "C1"), "C1": ("C1", "C4")}
    assert {w.breaker(cycles[me], "C4") for me, w in views.items()} == {"C1"}
    assert {w.breaker(cycles[me], None) for me, w in views.items()} == {"C1"}
    # a third courier in C22 takes both of C1's ways out (C12, C21): nobody can, in everybody's view
    boxed = member_views({"C4": "C00", "C1": "C11", "C2": "C22"}, {"C4": "C10", "C1": "C01"}, conflicts, outgoing)
    assert {w.breaker(("C4", "C1"), "C4") for w in boxed.values()} == {None}


def test_every_member_names_the_same_breaker_in_random_deadlocks():
    """Random couriers, one area each, on a random conflict graph: for every cycle found, each member, starting the
    cycle with itself and knowing the others only through its `Occupancy`, names the same breaker (ties included:
    the crc32 tie-break does not depend on the rotation of the cycle or the order of the mappings)."""
    rng = random.Random(7)
    found = 0
    for _ in range(300):
        areas = [f"A{i}" for i in range(12)]
        pairs = [(a, b) for a in areas for b in areas if a < b and rng.random() < 0.15]
        conflicts = ConflictRelation(areas, pairs)
        outgoing = transitions({a: rng.sample(areas, rng.randint(1, 4)) for a in areas})
        couriers = [f"C{i}" for i in range(rng.randint(2, 6))]
        rng.shuffle(couriers)  # mapping order differs from the id order
        seats = rng.sample(areas, len(couriers))
        held = dict(zip(couriers, seats, strict=True))
        wanted = {c: rng.choice(areas) for c in couriers if rng.random() < 0.8}
        views = member_views(held, wanted, conflicts, outgoing)
        for me in couriers:
            cycle = views[me].cycle_through(me)
            if cycle is None:
                continue
            found += 1
            for yielder in (None, *cycle):
                names = set()
                for k, member in enumerate(cycle):
                    rotation = cycle[k:] + cycle[:k]  # as that member would report it
                    assert views[member].cycle_through(member) is not None
                    names.add(views[member].breaker(rotation, yielder))
                assert len(names) == 1, (cycle, yielder, names)
    assert found > 50
