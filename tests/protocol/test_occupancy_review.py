"""Review of the occupancy views (``occupancy.py``, issue 14): views never touch votes, grants or the store; hostile
views are dropped before anything is kept; the merge's bounds in the seeded simulator; the cost of a long run."""

from __future__ import annotations

import json
import logging
import random
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minifab.protocol.config import NodeConfig, default_committee
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.messages import MAX_INT, MAX_MESSAGE_BYTES, MAX_VIEW_ENTRIES, OccupancyView, Release, encode
from minifab.protocol.node import ReservationNode
from minifab.protocol.occupancy import REGRESSION_AFTER
from minifab.protocol.outputs import Granted, Send
from minifab.protocol.simnet import Cluster, NetConfig

RELATION = ConflictRelation(["A", "B", "C"], [("A", "B")])
ROSTER = ["a", "b", "c", "d", "e"]
COMMITTEE = ("b", "c", "d")  # a and e are outside
CONFIG = NodeConfig(voters=COMMITTEE)
AREAS = st.frozensets(st.sampled_from(["A", "B", "C"]), min_size=1)


def view_bytes(sender="b", inc=1, serial=5, grants=(), queue=(), lc=1, done=()) -> bytes:
    return encode(OccupancyView(sender, lc, inc, serial, tuple(grants), tuple(queue), tuple(done)))


def state_of(node: ReservationNode) -> dict:
    """Everything of a node but its counters, clocks and liveness: what a planning-only message must not change."""
    snap = node.snapshot()
    for key in ("counters", "peers_alive", "retransmit_timeout_s"):
        snap.pop(key)
    return snap


@st.composite
def hostile_views(draw):
    """A view in the exact wire shape, from any roster node, about requests of any roster courier."""
    rids = st.builds(lambda c, s: f"{c}#{s}", st.sampled_from(ROSTER), st.integers(0, 50))
    entries = draw(st.lists(st.tuples(rids, st.integers(0, 10**6), AREAS), max_size=6, unique_by=lambda e: e[0]))
    cut = draw(st.integers(0, len(entries)))
    done = draw(st.lists(rids, max_size=4, unique=True).filter(lambda d: not {e[0] for e in entries} & set(d)))
    sender = draw(st.sampled_from(ROSTER))
    return sender, draw(st.integers(0, 3)), draw(st.integers(0, MAX_INT)), entries[:cut], entries[cut:], done


# ------------------------------------------------------------------------------- 1. planning only, never safety
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])  # a factory
@given(st.lists(hostile_views(), min_size=1, max_size=6))
def test_no_view_changes_a_vote_a_grant_a_request_or_the_store(manual, sequence) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    cluster.request("e", {"A"})  # e holds A (votes of b, c, d); a waits for B behind it
    cluster.deliver_all()
    cluster.request("a", {"B"})
    cluster.deliver_all()
    assert cluster.nodes["e"].held == {"A"} and cluster.nodes["a"].held == set()
    before = {n: (state_of(node), cluster.stores[n].load()) for n, node in cluster.nodes.items()}
    for sender, inc, serial, grants, queue, done in sequence:
        for to in ROSTER:
            if to == sender:
                continue
            out = cluster.nodes[to].receive(view_bytes(sender, inc, serial, grants, queue, 1, done), sender,
                                            cluster.now)
            # nothing but (maybe) this node's own due view refresh: no vote, grant, queue report or Granted
            assert all(isinstance(o, Send) and o.data.startswith(b'{"v":4,"t":"view"') for o in out), out
    after = {n: (state_of(node), cluster.stores[n].load()) for n, node in cluster.nodes.items()}
    assert after == before


# --------------------------------------------------------------------------------------------- 2. ingress
def test_hostile_views_are_dropped_counted_and_logged_at_most_once_per_interval(manual, caplog) -> None:
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    node = cluster.nodes["a"]
    before = node.occupancy_view()
    held = [("e#0", 1, frozenset({"A"}))]
    raw = json.loads(view_bytes(grants=held))
    cases = {
        "malformed": [
            json.dumps({**raw, "serial": "5"}).encode(),  # wrong type
            json.dumps({**raw, "serial": True}).encode(),
            json.dumps({**raw, "inc": MAX_INT + 1}).encode(),  # beyond the integer bound
            json.dumps({**raw, "grants": [["e#0", 1.5, ["A"]]]}).encode(),
            json.dumps({**raw, "done": ["e#0"]}).encode(),  # finished and granted at once
            json.dumps({**raw, "queue": [["e#0", 1, ["A"]]]}).encode(),  # granted and waiting at once
            json.dumps({**raw, "done": ["e#1", "e#1"]}).encode(),
            json.dumps({**raw, "grants": [[f"e#{i}", 1, ["A"]] for i in range(2049)]}).encode(),
            b'{"v":4,"t":"view"' + b" " * MAX_MESSAGE_BYTES + b"}",  # oversize
        ],
        "out_of_bounds_clock": [view_bytes(lc=2**41), view_bytes(grants=[("e#0", 2**41, frozenset({"A"}))])],
        "out_of_bounds_inc": [view_bytes(inc=2**21)],
        "out_of_bounds_seq": [view_bytes(done=[f"e#{2**33}"]), view_bytes(queue=[(f"e#{2**33}", 1, frozenset("A"))])],
        "out_of_bounds_area": [view_bytes(queue=[("e#0", 1, frozenset({"Z"}))])],
        "out_of_bounds_courier": [view_bytes(queue=[("zz#0", 1, frozenset({"A"}))])],
    }
    caplog.set_level(logging.WARNING, logger="minifab.protocol.node")  # (a CLI test may have quieted "minifab")
    for counter, payloads in cases.items():
        for data in payloads * 50:
            assert node.receive(data, "b", cluster.now) == []
        assert node.counters[counter] == 50 * len(payloads), counter
    assert node.occupancy_view() is before and node.occupancy_sources == COMMITTEE
    # one warning line per kind (malformed, and each out-of-bounds kind) within the 10 s interval, not one per drop
    assert len(caplog.records) == len(cases) == len({r.getMessage().split(": ", 2)[1] for r in caplog.records})
    # a forged sender: from e (not a roster voter) or a view naming b on c's key
    node.receive(view_bytes(sender="e", serial=99, grants=held), "e", cluster.now)
    node.receive(view_bytes(sender="b", serial=99, grants=held), "c", cluster.now)
    assert node.counters["ignored_not_a_voter"] == 1 and node.occupancy_view() is before


def test_a_view_at_the_highest_serial_hides_a_voter_s_real_views_only_for_regression_after(manual) -> None:
    """A (buggy or hijacked) voter identity that sends serial 2^53−1 is planned with for 3 s (then stale), and the real
    numbering is heard again after `REGRESSION_AFTER` × 3 s (an older order is a late view until then: F1)."""
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    node = cluster.nodes["a"]
    node.receive(view_bytes(serial=MAX_INT, grants=[("e#0", 1, frozenset({"A"}))]), "b", cluster.now)
    node.receive(view_bytes(serial=7), "b", cluster.now + 1.0)
    assert node.counters["ignored_old_view"] == 1 and node.occupancy_view()[0] == (("e", frozenset({"A"})),)
    node.receive(view_bytes(serial=8), "b", cluster.now + CONFIG.view_stale_after)
    assert node.counters["ignored_old_view"] == 2
    node.receive(view_bytes(serial=9), "b", cluster.now + REGRESSION_AFTER * CONFIG.view_stale_after)
    assert node.occupancy_view() == ((), ())


def test_a_late_view_of_an_older_incarnation_never_overrides_a_newer_one(manual) -> None:
    """Review finding F1 (low; fixed: an older order is heard again only after `REGRESSION_AFTER` × 3 s): the stale
    exemption of the ordering rule let any older view in, not only the views of a voter that numbers from scratch:
    a view of incarnation 1 that arrives late (3 s after the newest view of incarnation 2, e.g. the receiver was cut
    off from the voter) showed a grant of incarnation 1 as fresh again for another 3 s. A voter's incarnation only
    grows (a recovery resumes it above what every peer saw: 0 regressions measured below with amnesia)."""
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    node = cluster.nodes["a"]
    t = cluster.now
    node.receive(view_bytes(inc=2, serial=1), "b", t)  # b restarted: it grants nothing now
    for voter in ("c", "d"):
        node.receive(view_bytes(sender=voter, inc=1, serial=10), voter, t + CONFIG.view_stale_after)
    late = view_bytes(inc=1, serial=400, grants=[("e#0", 1, frozenset({"A"}))])  # from b's life before
    node.receive(late, "b", t + CONFIG.view_stale_after + 0.1)
    assert node.counters["ignored_old_view"] == 1  # (was: accepted, and e#0 planned with for another 3 s)
    assert node.occupancy_view() == ((), ())


def test_an_abstaining_voter_keeps_a_bounded_list_of_finished_requests(manual) -> None:
    """Review finding F2 (medium, memory; fixed with a bounded deque): `Voter.finished` is emptied only when a view
    is sent, and a voter sends none while it abstains, but it still handles releases (tombstones, low-water marks),
    each of which appends to `finished`. The start check waits for *every* peer (`Resync._waiting_for`), so a voter
    restarted while a peer is down abstains until that peer is back: hours, one entry per release it hears."""
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    cluster.crash("b")
    cluster.boot("b")  # not a new store: b abstains until every peer answered its start check
    voter = cluster.nodes["b"]
    assert voter.checking_state
    for seq in range(3000):  # releases of requests b never saw (a thrifty courier's, or withdrawn ones)
        voter.receive(encode(Release("e", 10 + seq, 1, f"e#{seq}", frozenset(), 0)), "e", cluster.now)
    assert voter.counters["sent_view"] == 0
    assert len(voter._voter.finished) <= MAX_VIEW_ENTRIES  # (was 3000, one per release heard)


# ------------------------------------------------------------------------------------ 3, 4. the simulator
def _run(seed: int, duration: float, net: NetConfig, crash_voters: bool, amnesia: float = 0.0):
    """A committee of 5 among 9 (lazy held, thrifty), couriers acquiring and releasing; after every event, for every
    node outside the committee: how long a held area goes unshown, how long a shown grant has no voter behind it."""
    rng = random.Random(seed)
    roster = [f"n{i}" for i in range(9)]
    committee = default_committee(roster)
    assert committee is not None
    config = NodeConfig(voters=committee, lazy_held=True, thrifty=True)
    areas = ["A", "B", "C", "D", "E", "F"]
    relation = ConflictRelation(areas, [("A", "B"), ("C", "D")])
    cluster = Cluster(roster, relation, random.Random(seed), net, config, voters=committee)
    outside = [n for n in roster if n not in committee]
    unshown: dict[tuple[str, str, str], float] = {}  # (viewer, courier, area) held but not shown → since
    orphan: dict[tuple[str, str, str], float] = {}  # shown granted, no live voter grants it → since
    worst = {"unshown": 0.0, "orphan": 0.0, "inc_regressions": 0, "wipes": 0, "done_then_granted": 0}
    done_seen: set[str] = set()  # every request id some view said finished
    newest_inc: dict[str, int] = {}  # voter → the highest incarnation of its views sent so far
    received: Counter[tuple[str, int]] = Counter()  # (viewer, whole second) → views received

    def on_output(node: str, item) -> None:
        if isinstance(item, Granted):
            worst["done_then_granted"] += item.request_id in done_seen  # a finished id is never held again
            hold = rng.uniform(0.05, 0.4)
            cluster.loop.after(hold, lambda n=node, a=item.areas: cluster.alive(n) and cluster.release(n, a))

    cluster.listeners.append(on_output)

    def monitor() -> None:
        cluster.check_safety()
        now = cluster.loop.now
        live_grants = {(c, area) for v in committee if cluster.alive(v)
                       for c, held in cluster.nodes[v].voter_view()[0] for area in held}
        for viewer in outside:
            if not cluster.alive(viewer):
                continue
            shown = {(c, area) for c, held in cluster.nodes[viewer].occupancy_view()[0] for area in held}
            for courier in roster:
                node = cluster.nodes.get(courier)
                for area in node.held if node is not None and courier != viewer else ():
                    key = (viewer, courier, area)
                    if (courier, area) in shown:
                        unshown.pop(key, None)
                    else:
                        worst["unshown"] = max(worst["unshown"], now - unshown.setdefault(key, now))
            for courier, area in shown:
                key = (viewer, courier, area)
                if (courier, area) in live_grants:
                    orphan.pop(key, None)
                else:
                    worst["orphan"] = max(worst["orphan"], now - orphan.setdefault(key, now))
            for key in [k for k in orphan if k[0] == viewer and (k[1], k[2]) not in shown]:
                del orphan[key]
            for key in [k for k in unshown if k[0] == viewer
                        and (cluster.nodes.get(k[1]) is None or k[2] not in cluster.nodes[k[1]].held)]:
                del unshown[key]

    original = cluster._deliver

    def counting(sender: str, to: str, data: bytes) -> None:
        if data.startswith(b'{"v":4,"t":"view"'):
            received[(to, int(cluster.loop.now))] += 1
            view = json.loads(data)
            inc = view["inc"]
            done_seen.update(view["done"])
            worst["inc_regressions"] += inc < newest_inc.get(sender, 0)
            newest_inc[sender] = max(newest_inc.get(sender, 0), inc)
        original(sender, to, data)

    cluster._deliver = counting  # type: ignore[method-assign]
    for node in roster:
        cluster.start(node)

    def courier_loop(node: str) -> None:
        if cluster.alive(node) and not cluster.nodes[node].held and not cluster.nodes[node].snapshot()["waiting"]:
            cluster.request(node, frozenset(rng.sample(areas, rng.randint(1, 2))))
        cluster.loop.after(rng.uniform(0.05, 0.3), lambda: courier_loop(node))

    for node in roster:
        cluster.loop.after(rng.uniform(0, 0.2), lambda n=node: courier_loop(n))
    if crash_voters:
        def crash_one() -> None:
            victim = rng.choice([v for v in committee if cluster.alive(v)])
            cluster.crash(victim)
            if rng.random() < amnesia:
                worst["wipes"] += 1
                cluster.wipe(victim)  # the voter recovers from its peers and resumes above its old incarnation
            cluster.loop.after(rng.uniform(0.5, 2.0), lambda: cluster.start(victim))
            cluster.loop.after(rng.uniform(3.0, 5.0), crash_one)

        cluster.loop.after(1.0, crash_one)
    cluster.loop.run_until(duration, monitor)
    return cluster, worst, received, outside


@pytest.mark.parametrize("seed", range(2))
def test_without_loss_a_held_area_shows_within_a_refresh_and_a_finished_grant_goes_within_one(seed: int) -> None:
    cluster, worst, received, _ = _run(seed, 20.0, NetConfig(drop=0.0, duplicate=0.0), crash_voters=False)
    assert cluster.violations == [] and worst["done_then_granted"] == 0
    bound = NodeConfig().view_refresh + NodeConfig().view_interval + NetConfig().delay_max
    assert 0 < worst["unshown"] <= bound, worst  # thrifty: shown at the next refresh of a voter that granted it
    assert worst["orphan"] <= bound, worst
    # rate: a node outside receives at most 50 change views from its voter + 5 refreshes per second
    assert max(received.values()) <= 1 / NodeConfig().view_interval + 5 + 1, max(received.values())


def test_with_voter_crashes_and_loss_the_views_stay_bounded_and_converge() -> None:
    cluster, worst, _, outside = _run(7, 40.0, NetConfig(drop=0.1, duplicate=0.05), crash_voters=True,
                                             amnesia=0.5)
    assert cluster.violations == [] and worst["wipes"] >= 2
    assert worst["done_then_granted"] == 0
    assert worst["inc_regressions"] == 0  # a restarted voter's views never number below its earlier ones
    for viewer in outside:
        board = cluster.nodes[viewer]._board
        assert len(board._gone) <= 200, len(board._gone)  # bounded by ~3 s of finished requests
    for voter in cluster.voters or ():
        if cluster.alive(voter):
            assert len(cluster.nodes[voter]._publisher._done) <= 100
    # a crashed voter's grants and a lost view: never shown wrongly for longer than a stale period and two refreshes
    assert worst["orphan"] <= NodeConfig().view_stale_after + 2 * NodeConfig().view_refresh, worst


def test_a_view_that_is_ignored_leaves_the_receiver_s_lamport_clock_alone(manual) -> None:
    """Review finding F3 (low; fixed: `_dispatch` advances the clock after its role checks): a view from a roster
    node outside the committee (``ignored_not_a_voter``) or one at a voter (``ignored_view_at_voter``) was counted
    and ignored, but `ReservationNode._dispatch` had already moved the node's Lamport clock to its ``c`` (before
    the committee check, like for every ``_FROM_VOTERS`` message), and the next commit persisted it. The clock
    budget bounds it (one burst of 2^40, then 2^20/s) and the clock decides only request priority, never safety."""
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    for to, sender, counter in (("a", "e", "ignored_not_a_voter"), ("b", "c", "ignored_view_at_voter")):
        node = cluster.nodes[to]
        before = node._ctx.clock
        node.receive(view_bytes(sender=sender, serial=99, lc=2**39), sender, cluster.now)
        assert node.counters[counter] == 1
        assert node._ctx.clock == before  # (was 2^39 + 1)


def test_a_restarted_voter_s_first_view_replaces_its_old_one_at_once(manual) -> None:
    """A voter restarts in a new incarnation and numbers its views from 1 again: (inc, serial) still orders them
    above its views of before, so nothing waits for the old view to go stale."""
    cluster = manual(ROSTER, RELATION, CONFIG)
    cluster.deliver_all()
    cluster.request("e", {"A"})
    cluster.deliver_all()
    cluster.tick_all(CONFIG.view_refresh)
    cluster.deliver_all()
    a = cluster.nodes["a"]
    assert a.occupancy_view()[0] == (("e", frozenset({"A"})),) and "b" in a.occupancy_sources
    cluster.crash("b")
    cluster.take("e", cluster.nodes["e"].release({"A"}, cluster.now))
    cluster.drop(lambda w: w.to == "b")
    cluster.deliver_all()  # e's release reaches c and d; b keeps its vote on disk
    cluster.boot("b", check=True)
    ignored = a.counters["ignored_old_view"]
    cluster.deliver_all()
    assert a.counters["ignored_old_view"] == ignored and "b" in a.occupancy_sources
    assert a._board._views["b"].order == (cluster.nodes["b"].snapshot()["incarnation"], 1)  # its new life's first
    cluster.settle(rounds=40)  # e's release is retransmitted to b, which frees its vote and says so
    assert a.occupancy_view() == ((), ()) and cluster.nodes["b"].voter_grants() == {}
