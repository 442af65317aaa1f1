"""Occupancy views (``occupancy.py``): the committee publishes its grants and queue to the nodes outside it, and
`default_committee`. Hand-driven clusters (``conftest.Manual``) and the seeded simulator."""

from __future__ import annotations

import json
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.protocol.config import DEFAULT_COMMITTEE_SIZE, NodeConfig, default_committee
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import (
    MAX_MESSAGE_BYTES,
    MAX_VIEW_ENTRIES,
    MalformedMessage,
    OccupancyView,
    decode,
    encode,
)
from minifab.protocol.occupancy import REGRESSION_AFTER, fit_view
from minifab.protocol.simnet import Cluster, NetConfig
from minifab.protocol.soak import uncontended_messages, uncontended_view_messages

RELATION = ConflictRelation(["A", "B", "C"], [("A", "B")])
ROSTER = ["a", "b", "c", "d", "e"]
COMMITTEE = ("b", "c", "d")  # a and e are outside
CONFIG = NodeConfig(voters=COMMITTEE)


def views(cluster, to=None):
    return [w for w in cluster.wire if w.message.TAG == "view" and (to is None or w.to == to)]


def view_bytes(sender="b", inc=1, serial=5, grants=(), queue=(), lc=1, done=()) -> bytes:
    return encode(OccupancyView(sender, lc, inc, serial, tuple(grants), tuple(queue), tuple(done)))


# ---------------------------------------------------------------------------------------------- the committee
@given(st.lists(st.text("abcdefgh0123456789", min_size=1, max_size=6), unique=True, max_size=40), st.randoms())
def test_default_committee_is_the_same_whatever_the_roster_order(roster, rng) -> None:
    shuffled = roster[:]
    rng.shuffle(shuffled)
    committee = default_committee(roster)
    assert default_committee(shuffled) == committee
    if len(roster) <= DEFAULT_COMMITTEE_SIZE:
        assert committee is None  # every node votes
    else:
        assert committee is not None and len(committee) == DEFAULT_COMMITTEE_SIZE
        assert list(committee) == sorted(committee) and set(committee) <= set(roster)


def test_default_committee_is_spread_over_the_sorted_roster() -> None:
    roster = [f"n{i:02}" for i in range(30)]
    assert default_committee(roster) == ("n00", "n06", "n12", "n18", "n24")
    assert default_committee(roster, size=3) == ("n00", "n10", "n20")
    assert default_committee(["x", "y", "z"], size=3) is None
    with pytest.raises(ProtocolError, match="committee size 0"):
        default_committee(roster, size=0)
    with pytest.raises(ProtocolError, match="appears twice"):
        default_committee(["x", "x", "y"], size=1)


# ------------------------------------------------------------------------------------------------ the message
def test_a_view_decodes_only_in_its_exact_shape() -> None:
    data = view_bytes(grants=[("a#0", 3, frozenset({"A"}))], queue=[("e#2", 4, frozenset({"B", "C"}))],
                      done=["e#1"])
    obj = json.loads(data)
    assert obj == {"v": 4, "t": "view", "s": "b", "c": 1, "inc": 1, "serial": 5,
                   "grants": [["a#0", 3, ["A"]]], "queue": [["e#2", 4, ["B", "C"]]], "done": ["e#1"]}
    assert decode(data, sender="b") == OccupancyView("b", 1, 1, 5, (("a#0", 3, frozenset({"A"})),),
                                                     (("e#2", 4, frozenset({"B", "C"})),), ("e#1",))
    for broken, why in [
        ({**obj, "extra": 1}, "unexpected keys"),
        ({k: v for k, v in obj.items() if k != "queue"}, "missing keys"),
        ({**obj, "serial": -1}, "integer"),
        ({**obj, "grants": [["a#0", 3]]}, "is not \\[rid, ts, areas\\]"),
        ({**obj, "grants": [["a", 3, ["A"]]]}, "not '<courier>#<seq>'"),
        ({**obj, "queue": [["a#0", 3, ["A"]]]}, "both as granted and as waiting"),
        ({**obj, "grants": [["a#0", 3, ["A"]], ["a#0", 4, ["B"]]]}, "repeated request id"),
        ({**obj, "grants": [[f"a#{i}", 1, []] for i in range(MAX_VIEW_ENTRIES + 1)]}, "at most 2048"),
        ({**obj, "done": ["a#0"]}, "both as finished and as granted or waiting"),
        ({**obj, "done": ["e#1", "e#1"]}, "repeated request id"),
        ({**obj, "done": [f"a#{i}" for i in range(1, MAX_VIEW_ENTRIES + 2)]}, "at most 2048 request ids"),
        ({**obj, "done": "e#1"}, "request ids"),
    ]:
        with pytest.raises(MalformedMessage, match=why):
            decode(json.dumps(broken).encode())
    with pytest.raises(MalformedMessage, match="claims sender 'b' but came from 'c'"):
        decode(data, sender="c")


def test_an_oversize_view_is_cut_to_fit_the_message_bound_youngest_waiting_first() -> None:
    areas = frozenset(f"area-{i:04}" for i in range(40))
    entries = tuple((f"c{i}#{i}", i, areas) for i in range(400))
    done = tuple(f"d{i}#{i}" for i in range(1000))
    fitted, data = fit_view(OccupancyView("b", 1, 1, 1, entries[:100], entries[100:], done))
    assert data == encode(fitted) and len(data) <= MAX_MESSAGE_BYTES and fitted.done == ()  # the finished go first
    assert fitted.grants == entries[:100] and 0 < len(fitted.queue) < 300
    assert fitted.queue == entries[100 : 100 + len(fitted.queue)]  # the oldest waiting requests kept
    small = OccupancyView("b", 1, 1, 1, entries[:2], ())
    assert fit_view(small) == (small, encode(small))


# ------------------------------------------------------------------------------- ingress of a node outside C
def test_views_go_only_to_the_nodes_outside_the_committee_and_merge_there(manual) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    assert sorted(w.to for w in views(cluster)) == ["a"] * 3 + ["e"] * 3  # every voter's first refresh
    cluster.deliver_all()
    assert cluster.nodes["a"].occupancy_sources == COMMITTEE
    empty = cluster.nodes["a"].occupancy_view()
    assert empty == ((), ())
    rid = cluster.request("e", {"A"})
    cluster.deliver_all()
    assert cluster.nodes["e"].held == {"A"}
    assert cluster.nodes["a"].occupancy_view() is empty  # the change came within view_interval of the first views
    cluster.tick_all(CONFIG.view_interval)
    cluster.deliver_all()
    view = cluster.nodes["a"].occupancy_view()
    assert view == ((("e", frozenset({"A"})),), ()) and view is cluster.nodes["a"].occupancy_view()
    assert cluster.nodes["b"].occupancy_view() is cluster.nodes["b"].voter_view()  # a voter plans with its own
    assert cluster.nodes["a"].counters["received_view"] >= 4 and rid.startswith("e#")
    cluster.take("e", cluster.nodes["e"].release({"A"}, cluster.now))
    cluster.deliver_all()  # each change goes to a voter's share only (a from b, e from c): within view_interval
    cluster.tick_all(CONFIG.view_interval)
    cluster.deliver_all()
    assert cluster.nodes["a"].occupancy_view() == ((), ())


def test_a_view_from_outside_the_committee_or_naming_strangers_is_dropped(manual) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    node = cluster.nodes["a"]
    before = node.occupancy_view()
    grant = [("b#0", 1, frozenset({"A"}))]
    node.receive(view_bytes(sender="e", serial=9, grants=grant), "e", cluster.now)  # e is no voter
    assert node.counters["ignored_not_a_voter"] == 1
    node.receive(view_bytes(sender="b", serial=9, grants=[("zz#0", 1, frozenset({"A"}))]), "b", cluster.now)
    assert node.counters["out_of_bounds_courier"] == 1
    node.receive(view_bytes(sender="b", serial=9, grants=[("b#0", 1, frozenset({"Q"}))]), "b", cluster.now)
    assert node.counters["out_of_bounds_area"] == 1
    node.receive(view_bytes(sender="b", serial=9, done=["zz#3"]), "b", cluster.now)
    assert node.counters["out_of_bounds_courier"] == 2
    node.receive(view_bytes(sender="c", serial=9, grants=grant), "b", cluster.now)  # the key says b, the view c
    assert node.counters["malformed"] == 1
    assert node.occupancy_view() is before  # nothing of it was kept
    voter = cluster.nodes["b"]
    voter.receive(view_bytes(sender="c", serial=9, grants=grant), "c", cluster.now)
    assert voter.counters["ignored_view_at_voter"] == 1 and voter.occupancy_view() == ((), ())


def test_an_older_view_of_a_voter_is_ignored_until_the_kept_one_is_long_stale(manual) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    node = cluster.nodes["a"]
    held = [("e#0", 1, frozenset({"A"}))]
    node.receive(view_bytes(sender="b", inc=1, serial=50, grants=held), "b", cluster.now)
    assert node.occupancy_view() == ((("e", frozenset({"A"})),), ())
    node.receive(view_bytes(sender="b", inc=1, serial=49), "b", cluster.now)  # reordered: older
    assert node.counters["ignored_old_view"] == 1
    assert node.occupancy_view() == ((("e", frozenset({"A"})),), ())
    # still older 3 s on (a late view: a voter's incarnation only grows) ...
    node.receive(view_bytes(sender="b", inc=1, serial=2), "b", cluster.now + CONFIG.view_stale_after)
    assert node.counters["ignored_old_view"] == 2
    # ... but a voter whose numbering did restart is heard again once its kept view is REGRESSION_AFTER × 3 s old
    later = cluster.now + REGRESSION_AFTER * CONFIG.view_stale_after
    node.receive(view_bytes(sender="b", inc=1, serial=1), "b", later)
    assert node.counters["ignored_old_view"] == 2


def test_the_merge_shows_what_any_fresh_voter_grants_and_forgets_a_silent_voter(manual) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    node = cluster.nodes["a"]
    now = cluster.now
    node.receive(view_bytes(sender="b", serial=10, grants=[("e#0", 1, frozenset({"A", "C"}))]), "b", now)
    node.receive(view_bytes(sender="c", serial=10, grants=[("e#0", 1, frozenset({"A"}))],
                            queue=[("d#3", 2, frozenset({"B"}))]), "c", now + 1)
    node.receive(view_bytes(sender="d", serial=10, queue=[("e#0", 1, frozenset({"A"}))]), "d", now + 1)
    # granted somewhere: granted, with the areas all agree on (areas only shrink); d#3 waits
    assert node.occupancy_view() == ((("e", frozenset({"A"})),), (("d", frozenset({"B"})),))
    assert node.next_deadline() == pytest.approx(now + CONFIG.view_stale_after)  # b's view goes stale then
    node.tick(now + CONFIG.view_stale_after)
    assert node.occupancy_sources == ("c", "d")
    node.tick(now + 1 + CONFIG.view_stale_after)  # every view stale: the most recent ones stand (c, then d)
    assert node.occupancy_sources == ("d",) and node.occupancy_view() == ((), (("e", frozenset({"A"})),))


def test_changes_are_coalesced_to_one_view_per_interval_and_refreshed_every_second(manual) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    cluster.tick_all(0.1)
    b = cluster.nodes["b"]
    sent = b.counters["sent_view"]
    for area in ("A", "C"):  # two changes at b within one interval: b's share (a) gets one view now
        cluster.request("e", {area})
        cluster.deliver_all()
    assert b.counters["sent_view"] - sent == 1
    assert b.next_deadline() == pytest.approx(cluster.now + CONFIG.view_interval)
    cluster.tick_all(CONFIG.view_interval)
    assert b.counters["sent_view"] - sent == 2  # the coalesced second change
    assert b.next_deadline() == pytest.approx(CONFIG.view_refresh)  # then the refresh, to every outside node
    cluster.tick_all(CONFIG.view_refresh - cluster.now)
    assert b.counters["sent_view"] - sent == 4
    cluster.deliver_all()
    assert cluster.nodes["a"].occupancy_view() == cluster.nodes["e"].occupancy_view()
    assert {areas for _, areas in cluster.nodes["a"].occupancy_view()[0]} == {frozenset({"A"}), frozenset({"C"})}


def test_no_view_is_sent_without_nodes_outside_the_committee(manual) -> None:
    cluster = manual(["x", "y", "z"], RELATION)
    cluster.request("x", {"A"})
    cluster.settle(rounds=30)
    assert sum(n.counters["sent_view"] for n in cluster.nodes.values()) == 0
    assert cluster.nodes["x"].next_deadline() is None


# ---------------------------------------------------------------------------------------------- the simulator
@pytest.mark.parametrize("seed", range(4))
def test_a_node_outside_the_committee_converges_after_loss_and_a_partition_heal(seed: int) -> None:
    roster = [f"n{i}" for i in range(8)]
    committee = default_committee(roster)
    assert committee is not None
    outside = [n for n in roster if n not in committee]
    cluster = Cluster(roster, RELATION, random.Random(seed), NetConfig(drop=0.3, duplicate=0.1),
                      NodeConfig(voters=committee, lazy_held=True, thrifty=True), voters=committee)
    for node in roster:
        cluster.start(node)
    cluster.run_until(0.5)
    cluster.network.partition([set(committee) | {outside[0]}, set(outside[1:])])  # the others hear no view
    cluster.request(outside[0], frozenset({"A"}))
    cluster.request(committee[0], frozenset({"C"}))
    cluster.run_until(2.0)
    assert cluster.nodes[outside[0]].held == {"A"} and cluster.nodes[committee[0]].held == {"C"}
    expected = {(outside[0], frozenset({"A"})), (committee[0], frozenset({"C"}))}
    blind = cluster.nodes[outside[1]]
    assert not expected & set(blind.occupancy_view()[0])
    cluster.network.heal()
    # two whole refresh rounds after the heal (the refreshes are 1 s apart from the start: the one at 2.0 s may still
    # meet the partition): some refresh of a voter that knows a request gets through the 30 % loss w.h.p.
    cluster.run_until(2.0 + 3 * NodeConfig().view_refresh)
    for node in outside:
        view = cluster.nodes[node].occupancy_view()
        assert set(view[0]) == expected and view[1] == (), (node, view)
        assert cluster.nodes[node].occupancy_view() is view
    assert cluster.violations == []


def test_the_view_cost_of_an_uncontended_acquisition_is_two_per_node_outside_the_committee() -> None:
    # each change (the grant, the release) goes once to every node outside the committee, from its voter, plus
    # the 1 s refreshes of every voter to every outside node: K·(N−K)·0.1 per 0.1 s cycle. With the cycles
    # grant and the release more than `view_interval` apart, no two changes coalesce; closer, they do.
    spacing = 0.3  # > 2 view_interval; 10 cycles: 3 s, three refresh rounds
    assert spacing / 2 > NodeConfig().view_interval
    assert uncontended_view_messages(30, 5, spacing=spacing) == pytest.approx(2 * 25 + 5 * 25 * spacing)
    assert uncontended_view_messages(10, 5, spacing=spacing) == pytest.approx(2 * 5 + 5 * 5 * spacing)
    assert uncontended_view_messages(30, 5, spacing=NodeConfig().view_interval) == pytest.approx(25 + 5 * 25 * 0.1)
    assert uncontended_messages(30, voters=5) == (10.0, 20.0)  # the protocol's own figure, views apart


def test_a_restarted_voter_publishes_nothing_until_its_start_check_ends(manual) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    cluster.crash("b")
    cluster.boot("b")  # a restart of a store that is not new: the voter abstains until every peer answered
    node = cluster.nodes["b"]
    assert node.checking_state and node.counters["sent_view"] == 0
    cluster.tick_all(2 * CONFIG.view_refresh)
    assert node.counters["sent_view"] == 0 and all(w.sender != "b" for w in views(cluster))
    cluster.end_check("b")
    assert not node.checking_state
    assert sorted(w.to for w in views(cluster) if w.sender == "b") == ["a", "e"]  # its refresh, at once
    first = cluster.nodes["a"].counters["received_view"]
    cluster.deliver_all()
    assert cluster.nodes["a"].counters["received_view"] > first and "b" in cluster.nodes["a"].occupancy_sources


def test_a_release_reaches_the_view_at_once_even_from_a_voter_that_never_saw_the_request(manual) -> None:
    """Thrifty: e's request reaches only c and d; a's own share of the committee is b's (a is node 0 outside it).
    a sees the grant from c's and d's refreshes; when e releases, b (which only tombstones the unknown request)
    tells a it finished, and a stops showing it at once although c's and d's kept views still list it."""
    cluster = manual(ROSTER, RELATION, NodeConfig(voters=COMMITTEE, thrifty=True))
    cluster.deliver_all()
    cluster.tick_all(0.1)
    for _ in range(len(COMMITTEE)):  # the first voters of a thrifty request rotate with its number
        rid = cluster.request("e", {"A"})
        targets = sorted(w.to for w in cluster.wire if w.message.TAG == "req")
        cluster.deliver_all()
        assert cluster.nodes["e"].held == {"A"}
        if targets == ["c", "d"]:
            break
        cluster.take("e", cluster.nodes["e"].release({"A"}, cluster.now))
        cluster.deliver_all()
        cluster.tick_all(0.1)
    assert targets == ["c", "d"]
    cluster.tick_all(CONFIG.view_refresh)  # the refreshes of every voter to every outside node
    cluster.deliver_all()
    a = cluster.nodes["a"]
    assert a.occupancy_view() == ((("e", frozenset({"A"})),), ())
    heard = a.counters["received_view"]
    cluster.take("e", cluster.nodes["e"].release({"A"}, cluster.now))
    cluster.deliver_all()
    cluster.tick_all(CONFIG.view_interval)  # within view_interval of the refreshes: coalesced
    cluster.deliver_all()
    assert a.counters["received_view"] == heard + 1  # b's, the voter of a's share; no refresh yet
    assert a.occupancy_view() == ((), ()) and rid.startswith("e#")



POOL = {c: (f"{c}#{seq}", seq, frozenset(areas)) for seq, (c, areas) in
        enumerate(zip("abcde", ["A", "B", "C", "AC", "BC"], strict=True))}  # one request per courier


@st.composite
def voter_views(draw):
    """A voter's view over the pool: each request granted, waiting, finished or absent; a small time step."""
    kinds = {c: draw(st.sampled_from(["grant", "queue", "done", None])) for c in POOL}
    pick = {k: [POOL[c] for c, kind in kinds.items() if kind == k] for k in ("grant", "queue", "done")}
    return (draw(st.sampled_from(COMMITTEE)), pick["grant"], pick["queue"], [e[0] for e in pick["done"]],
            draw(st.floats(0, 0.3)))


@given(st.lists(voter_views(), min_size=1, max_size=8))
def test_the_merged_view_is_what_the_fresh_views_show_less_what_one_said_finished(sequence) -> None:
    from minifab.protocol.node import ReservationNode
    from minifab.protocol.store import MemoryStore

    node = ReservationNode("a", ROSTER, RELATION, MemoryStore(), CONFIG)
    node.start(0.0)
    now, finished = 0.0, set()
    latest: dict[str, tuple[list, list]] = {}
    for serial, (sender, grants, queue, done, dt) in enumerate(sequence, start=10):
        now += dt  # every view stays fresh (< 3 s in all)
        before, repeat = node.occupancy_view(), latest.get(sender) == (grants, queue) and set(done) <= finished
        node.receive(view_bytes(sender=sender, serial=serial, grants=grants, queue=queue, done=done), sender, now)
        finished |= set(done)
        latest[sender] = (grants, queue)
        if repeat:
            assert node.occupancy_view() is before  # the same content: the same object (the agents cache on it)
        granted = {rid for g, _ in latest.values() for rid, _, _ in g} - finished
        waiting = {rid for _, q in latest.values() for rid, _, _ in q} - finished - granted
        expected = tuple(tuple((rid.partition("#")[0], POOL[rid.partition("#")[0]][2]) for rid in sorted(
            rids, key=lambda r: (POOL[r.partition("#")[0]][1], r))) for rids in (granted, waiting))
        assert node.occupancy_view() == expected
