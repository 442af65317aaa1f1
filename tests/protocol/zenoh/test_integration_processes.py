"""Agents in separate processes over real Zenoh sessions on loopback (multicast scouting off).

Every wait is for a specific output line of an agent, with a timeout; no test sleeps to synchronise.
Partition method: the agents' connect endpoints split them into two groups that never link (Zenoh 1.x peers do
not relay, and gossip only spreads within a connected group), so the minority cannot reach a majority.
"""

from __future__ import annotations

import itertools

import pytest

from minifab.agents.runtime.protocol_fleet import Fleet, count_overlaps

pytestmark = pytest.mark.integration


def holds(events, area):
    """``(start, end, holder)`` of every hold of ``area``: from its ``granted`` to its ``releasing`` event."""
    out = []
    for agent, agent_events in events.items():
        start = None
        for event in agent_events:
            if event["event"] == "granted" and area in event["areas"]:
                start = event["t"]
            elif event["event"] == "releasing" and area in event["areas"] and start is not None:
                out.append((start, event["t"], agent))
                start = None
        if start is not None:
            out.append((start, float("inf"), agent))
    return sorted(out)


def test_contention_one_holder_at_a_time(tmp_path):
    """Four agents loop on one area; the recorded holds never overlap, and everyone gets its turns."""
    rounds = 8
    with Fleet(4, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        marks = [agent.mark() for agent in fleet.agents]
        for agent in fleet.agents:
            agent.send(f"loop c A {rounds} 2")
        done = [agent.wait("loop_done", 60, mark) for agent, mark in zip(fleet.agents, marks, strict=True)]
    intervals = [tuple(iv) for d in done for iv in d["intervals"]]
    assert all(d["failures"] == 0 for d in done)
    assert len(intervals) == 4 * rounds
    assert count_overlaps(intervals) == 0, "two agents held area A at the same time"
    for (_, end), (start, _) in itertools.pairwise(sorted(intervals)):
        assert start >= end


def test_contention_from_granted_and_releasing_lines(tmp_path):
    """Three agents request one area at once; each releases once granted; holds never overlap."""
    with Fleet(3, areas=["A"], workdir=tmp_path) as fleet:
        fleet.wait_mesh(30)
        marks = fleet.marks()
        for agent in fleet.agents:
            agent.send(f"acquire {agent.node_id} A")
        order: list[str] = []
        for _ in fleet.agents:
            holder, _event = fleet.wait_any(
                lambda agent, e: e["event"] == "granted" and agent.node_id not in order, 20, marks
            )
            order.append(holder.node_id)
            holder.request("release A", "released", 10)
        events = {agent.node_id: agent.events[marks[agent.node_id] :] for agent in fleet.agents}
    spans = holds(events, "A")
    assert sorted(order) == ["n00", "n01", "n02"] and len(spans) == 3
    for (_, end, first), (start, _, second) in itertools.pairwise(spans):
        assert start >= end, f"{second} was granted A before {first} released it"


def granted(event):
    return event["event"] == "granted"


def kill_holder_of_a_and_ask_again(fleet):
    """The first agent acquires A and is SIGKILLed; once the third saw it vanish, the second asks for A. Returns
    ``(holder, waiter, voter, mark)``, ``mark`` being the waiter's mark before its request."""
    fleet.wait_mesh(30)
    holder, waiter, voter = fleet.agents
    assert holder.request("acquire h A", "granted", 10)["areas"] == ["A"]
    holder.kill()
    voter.wait(lambda e: e["event"] == "peer" and e["peer"] == holder.node_id and not e["alive"], 10)
    mark = waiter.mark()
    waiter.send("acquire w A")
    return holder, waiter, voter, mark


def test_sigkilled_holder_keeps_its_areas_until_it_restarts_and_releases(tmp_path):
    with Fleet(3, areas=["A", "B"], workdir=tmp_path) as fleet:
        holder, waiter, voter, mark = kill_holder_of_a_and_ask_again(fleet)
        # The waiter is queued behind the dead holder's grant (a voter reported it as the blocker) ...
        snap = waiter.poll_snapshot(
            lambda s: any(w["areas"] == ["A"] and holder.node_id in w["blocked_by"] for w in s["waiting"]), 10
        )
        assert snap["held"] == []
        # ... while other areas are still granted (the live majority works).
        assert voter.request("acquire v B", "granted", 10)["areas"] == ["B"]
        assert not waiter.seen(granted, mark), "a SIGKILLed courier's area was granted to another"
        # Restart: the holder still holds A (persisted), reconciles and releases it.
        restart_mark = holder.mark()
        holder.start()
        ready = holder.wait("ready", 30, restart_mark)
        assert ready["held"] == ["A"], "after restart the courier still holds its area"
        holder.wait("mesh", 30, restart_mark)
        assert not waiter.seen(granted, mark)
        released_at = holder.request("release A", "releasing", 10)["t"]
        answer = waiter.wait("granted", 20, mark)
        assert answer["areas"] == ["A"] and answer["t"] > released_at


def test_lazy_held_sigkilled_holder_recovers_its_area_from_the_voters(tmp_path):
    """With lazy held the grant is reported before "held" is on disk: a SIGKILL right after it leaves the request
    "pending" on disk; the restart recovers it from the voters (nobody else gets A in between) and the holder
    releases it afterwards."""
    with Fleet(3, areas=["A", "B"], workdir=tmp_path, extra=["--lazy-held"]) as fleet:
        holder, waiter, _voter, mark = kill_holder_of_a_and_ask_again(fleet)
        waiter.poll_snapshot(lambda s: any(w["areas"] == ["A"] for w in s["waiting"]), 10)
        restart_mark = holder.mark()
        holder.start()
        ready = holder.wait("ready", 30, restart_mark)
        assert ready["held"] == ["A"] or ready["recovering"], ready
        if ready["held"] != ["A"]:  # recovered once the voters answer the new incarnation
            holder.wait(lambda e: e["event"] == "granted" and e["areas"] == ["A"], 30, restart_mark)
        assert not waiter.seen(granted, mark), "A was granted to another while its holder recovered it"
        released_at = holder.request("release A", "releasing", 10)["t"]
        answer = waiter.wait("granted", 20, mark)
        assert answer["areas"] == ["A"] and answer["t"] > released_at


def test_partitioned_minority_never_grants(tmp_path):
    """Five agents split 2 | 3 by endpoints: the majority side grants, the minority never does."""
    with Fleet(5, areas=["A", "B"], workdir=tmp_path, groups=[[0, 1], [2, 3, 4]],
               extra=["--acquire-timeout", "2"]) as fleet:  # fmt: skip
        fleet.wait_mesh(30)
        minority, majority = fleet.agents[:2], fleet.agents[2:]
        marks = [agent.mark() for agent in minority]
        minority[0].send("acquire m A")
        minority[1].send("acquire m2 B")
        assert majority[0].request("acquire M A", "granted", 10)["areas"] == ["A"]
        assert majority[1].request("acquire M2 B", "granted", 10)["areas"] == ["B"]
        for agent, mark in zip(minority, marks, strict=True):
            answer = agent.wait(lambda e: e["event"] in ("granted", "refused", "timeout"), 20, mark)
            assert answer["event"] == "timeout", f"{agent.node_id} on the minority side got {answer}"
            snap = agent.request("snapshot", "snapshot", 10)["snapshot"]
            assert snap["held"] == []


def test_committee_contention_and_committee_minority(tmp_path):
    """Five agents, committee n02..n04: holds of one area never overlap, non-voters send 2 messages per voter;
    with two committee members cut off (n03, n04 alone) nobody on the other side can ever be granted."""
    voters = ["--voters", "n02,n03,n04"]
    rounds = 5
    for sub in ("one", "two"):
        (tmp_path / sub).mkdir()
    with Fleet(5, areas=["A", "B"], workdir=tmp_path / "one", extra=voters) as fleet:
        fleet.wait_mesh(30)
        assert all(agent.wait("ready", 10)["voters"] == ["n02", "n03", "n04"] for agent in fleet.agents)
        marks = [agent.mark() for agent in fleet.agents]
        for agent in fleet.agents:
            agent.send(f"loop c A {rounds} 2")
        done = [agent.wait("loop_done", 60, mark) for agent, mark in zip(fleet.agents, marks, strict=True)]
        non_voter = fleet.agents[0]
        snapshot = non_voter.request("snapshot", "snapshot")["snapshot"]
        assert snapshot["voters"] == ["n02", "n03", "n04"] and snapshot["voter_grants"] == []
    intervals = [tuple(iv) for d in done for iv in d["intervals"]]
    assert all(d["failures"] == 0 for d in done) and len(intervals) == 5 * rounds
    assert count_overlaps(intervals) == 0, "two agents held area A at the same time"
    groups = [[0, 1, 2], [3, 4]]  # the big side holds only one voter of three
    extra = [*voters, "--acquire-timeout", "1.5"]
    with Fleet(5, areas=["A"], workdir=tmp_path / "two", groups=groups, extra=extra) as fleet:
        fleet.wait_mesh(30)
        agent = fleet.agents[0]
        answer = agent.request("acquire m A", "timeout", 20)
        assert answer["tag"] == "m"
        assert not agent.seen(lambda e: e.get("event") == "granted")
