"""`IngressGuard` bounds and `DropLog` rate limiting (pure, no I/O)."""

from __future__ import annotations

import logging

from hypothesis import given
from hypothesis import strategies as st

from minifab.protocol.ingress import DropLog, IngressBounds, IngressGuard
from minifab.protocol.messages import Blocker, ForceRelease, Grant, Probe, Release, Request

ROSTER = ("a", "b", "c")
BOUNDS = IngressBounds()


def guard() -> IngressGuard:
    return IngressGuard(ROSTER, {"A", "B"})


def req(lc: int = 1, seq: int = 0, areas=("A",), sender: str = "b", inc: int = 1) -> Request:
    return Request(sender, lc, inc, seq, lc, frozenset(areas), 0)


def test_a_voter_with_a_new_disk_accepts_peers_within_the_window_and_refuses_beyond_it():
    fresh = guard()  # own clock 0, nothing known of anybody
    assert fresh.check(req(lc=BOUNDS.clock_window), own_clock=0) is None
    assert fresh.check(req(lc=BOUNDS.clock_window + 1), own_clock=0)[0] == "clock"
    assert fresh.check(req(seq=BOUNDS.seq_window), own_clock=0) is None
    assert fresh.check(req(seq=BOUNDS.seq_window + 1), own_clock=0)[0] == "seq"
    assert fresh.check(req(inc=BOUNDS.inc_window + 1), own_clock=0)[0] == "inc"


@given(st.integers(0, 2**52), st.integers(0, 2**52))
def test_the_clock_window_is_relative_to_the_own_clock_and_the_senders_last_accepted(own: int, last: int):
    g = guard()
    g.accept(req(lc=last))
    limit = max(own, last) + BOUNDS.clock_window
    assert g.check(req(lc=limit), own_clock=own) is None
    assert g.check(req(lc=limit + 1), own_clock=own)[0] == "clock"


def test_unknown_couriers_and_areas_are_out_of_bounds():
    g = guard()
    assert g.check(req(areas=("A", "Z")), 0)[0] == "area"
    assert g.check(ForceRelease("b", 1, "ghost", "b#op"), 0)[0] == "courier"
    assert g.check(Grant("b", 1, "ghost#1", 1), 0)[0] == "courier"
    assert g.check(Release("b", 1, 1, "b#3", frozenset({"Q"}), 0), 0)[0] == "area"
    probe = Probe("b", 1, "b", (Blocker("b", "b#1", 1), Blocker("ghost", "ghost#1", 1)), "a#0")
    assert g.check(probe, 0)[0] == "courier"
    assert g.check(Grant("b", 1, "a#1", BOUNDS.vote_window + 1), 0)[0] == "vote"
    assert g.check(Grant("b", 1, "a#1", 7), 0) is None


def test_drop_log_writes_one_line_per_kind_and_interval_with_the_count(caplog):
    log = DropLog(logging.getLogger("test.droplog"), "n", interval=10.0)
    with caplog.at_level(logging.WARNING, logger="test.droplog"):
        for i in range(1000):
            log.drop("malformed", "b", "junk", now=i * 0.01)  # 0 .. 9.99 s: one line
        log.drop("malformed", "b", "junk", now=10.5)  # the next interval: a line with the 999 since
        log.drop("oversize", "b", "big", now=10.6)  # another kind: its own line
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert "999 more malformed messages dropped since the last such line" in lines[1]
    assert lines[2].startswith("n: dropped a message from 'b' (oversize): big")


def test_a_state_message_is_bounded_like_the_others():
    from minifab.protocol.messages import SyncState

    def state(held=(), vseq=0, forced=()) -> SyncState:
        return SyncState("b", 1, 7, 1, vseq, 0, tuple(held), (), (), (), tuple(forced))

    g = guard()
    assert g.check(state(held=[("b#1", 1, frozenset({"A"}))]), 0) is None
    assert g.check(state(held=[("b#1", 1, frozenset({"Z"}))]), 0)[0] == "area"
    assert g.check(state(held=[("ghost#1", 1, frozenset({"A"}))]), 0)[0] == "courier"
    assert g.check(state(vseq=BOUNDS.seq_window + 1), 0)[0] == "seq"
    assert g.check(state(forced=[("ghost", 1)]), 0)[0] == "courier"


def test_a_peer_cannot_creep_the_clock_towards_the_cap_faster_than_the_budget_refills():
    """Each accepted jump is charged to the sender's clock budget (at most clock_window, refilled at clock_rate/s):
    after one burst, a peer raises the receiver's clock by at most clock_rate per second of the receiver's time."""
    g, own, now = guard(), 0, 0.0
    step = BOUNDS.clock_window  # the largest jump the window allows
    assert g.check(req(lc=own + step), own, now) is None  # a rejoining voter's first jump: the full burst
    g.accept(req(lc=own + step), own, now)
    own += step + 1
    refused = g.check(req(lc=own + step), own, now + 1.0)
    assert refused is not None and refused[0] == "clock" and "clock budget" in refused[1]
    small = int(BOUNDS.clock_rate)  # one second later, a jump of clock_rate is within the refilled budget ...
    assert g.check(req(lc=own + small), own, now + 1.0) is None
    g.accept(req(lc=own + small), own, now + 1.0)
    own += small + 1
    assert g.check(req(lc=own + 2), own, now + 1.0)[0] == "clock"  # ... and spends it
    assert g.check(req(lc=own), own, now + 1.0) is None  # a message that does not raise the clock costs nothing
    assert g.check(req(lc=own + 10), own, now + 1.0 + 1e-5) is None  # 10 µs later: ~10 more
    other = Request("c", own + step, 1, 0, own + step, frozenset({"A"}), 0)
    assert g.check(other, own, now + 1.0) is None  # the budget is per sender: one peer cannot starve the others


@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=40))
def test_the_clock_raised_by_one_peer_is_bounded_by_burst_plus_rate_times_time(gaps):
    g, own, now = guard(), 0, 0.0
    for gap in gaps:
        now += gap
        lc = own + BOUNDS.clock_window
        while g.check(req(lc=lc), own, now) is not None and lc > own + 1:
            lc = own + (lc - own) // 2
        if g.check(req(lc=lc), own, now) is None:
            g.accept(req(lc=lc), own, now)
            own = max(own, lc) + 1
    assert own <= BOUNDS.clock_window + BOUNDS.clock_rate * now + 2 * len(gaps) + 1
