"""When a courier's release is recorded (review of 2026-12-21): once it is on disk and before it is sent, in the
brain's record order; never when the store failed; and a release a kill cut from its record is recorded at the next
start, before the node's first send. Stubs stand in for the runner (no Zenoh, no store)."""

from types import SimpleNamespace

from minifab.agents import recording as rec
from minifab.agents.brain.actions import BrainOutput, ReleaseAreas, RequestAreas
from minifab.agents.recording.records import Header
from minifab.agents.runtime.agent import Agent
from minifab.protocol.runner import NodeRunner
from minifab.protocol.store import StoreFailure

HEADER = Header(layout="two-lanes.toml", footprint=(0.12, 0.12), couriers=("C1",))


class FakeRunner:
    """`NodeRunner.release` as the agent sees it: the commit, then ``before_send``, then the send."""

    def __init__(self, log: list, fail: bool = False) -> None:
        self.failed, self.log, self.fail = "", log, fail

    def submit(self, areas):
        self.log.append(("submit", tuple(areas)))
        return "rid"

    async def wait_for(self, *args):
        return None

    def release(self, areas, before_send=None):
        self.log.append(("commit", tuple(areas)))
        if self.fail:
            self.failed = "disk full"
            return
        if before_send is not None:
            before_send()
        self.log.append(("send", tuple(areas)))


def agent(log: list, fail: bool = False) -> Agent:
    courier = Agent.__new__(Agent)
    courier.runner = FakeRunner(log, fail)
    courier.record = lambda r: log.append(("record", r.type, getattr(r, "area", None)))
    courier.persist = lambda: log.append(("persist",))
    courier._spawn = lambda coro: coro.close()
    return courier


def test_a_release_is_recorded_between_its_commit_and_its_send():
    log: list = []
    agent(log).execute(BrainOutput(actions=[ReleaseAreas(frozenset({"A"}))], records=[rec.release(1.0, "C1", "A")]))
    assert log == [("persist",), ("commit", ("A",)), ("record", "release", "A"), ("send", ("A",))]


def test_records_keep_the_brain_s_order_around_a_release():
    log: list = []
    out = BrainOutput(actions=[ReleaseAreas(frozenset({"A"})), RequestAreas(frozenset({"B"}))],
                      records=[rec.Request(1.0, "C1", "B0"), rec.release(1.0, "C1", "A"), rec.Request(1.0, "C1", "B")])
    agent(log).execute(out)
    assert [e[1:] for e in log if e[0] == "record"] == [("request", "B0"), ("release", "A"), ("request", "B")]
    assert log.index(("record", "release", "A")) > log.index(("commit", ("A",)))


def test_two_releases_are_each_recorded_after_their_own_commit():
    log: list = []
    out = BrainOutput(actions=[ReleaseAreas(frozenset({"A"})), ReleaseAreas(frozenset({"B", "C"}))],
                      records=[rec.release(1.0, "C1", "A"), rec.release(1.0, "C1", "B"), rec.release(1.0, "C1", "C")])
    agent(log).execute(out)
    assert log == [("persist",), ("commit", ("A",)), ("record", "release", "A"), ("send", ("A",)),
                   ("persist",), ("commit", ("B", "C")), ("record", "release", "B"), ("record", "release", "C"),
                   ("send", ("B", "C"))]


def test_a_release_record_without_its_action_is_written_in_place():
    log: list = []
    agent(log).execute(BrainOutput(actions=[], records=[rec.release(1.0, "C1", "A")]))
    assert log == [("record", "release", "A")]


def test_no_release_is_recorded_when_the_store_fails_or_has_failed():
    log: list = []
    out = BrainOutput(actions=[ReleaseAreas(frozenset({"A"}))], records=[rec.release(1.0, "C1", "A")])
    agent(log, fail=True).execute(out)
    assert not [e for e in log if e[0] == "record"]
    log.clear()
    failed = agent(log)
    failed.runner.failed = "disk full"
    failed.execute(BrainOutput(actions=[ReleaseAreas(frozenset({"A"}))],
                               records=[rec.release(1.0, "C1", "A"), rec.Request(1.0, "C1", "B")]))
    assert log == [("record", "request", "B")]  # what happened is recorded; nothing was released or sent


def test_the_runner_runs_before_send_only_after_a_call_that_returned():
    for error, ran in ((None, True), (StoreFailure("disk"), False), (RuntimeError("bug"), False)):
        calls: list = []
        runner = SimpleNamespace(closed=False, failed="", clock=lambda: 0.0, stats=SimpleNamespace(node_errors=0),
                                 node_id="n", _store_failed=lambda e, calls=calls: calls.append("store_failed"),
                                 _apply=lambda outs, calls=calls: calls.append(("apply", list(outs))))

        def call(now, error=error):
            if error is not None:
                raise error
            return ["out"]

        NodeRunner._step(runner, call, lambda calls=calls: calls.append("before"))
        assert ("before" in calls) is ran, error
        if ran:
            assert calls.index("before") < calls.index(("apply", ["out"]))


def test_a_release_cut_from_its_record_is_recorded_at_the_next_start(tmp_path):
    path = tmp_path / "C1.jsonl"
    with rec.RecordingWriter(path, HEADER) as writer:
        for record in (rec.grant(1.0, "C1", "A"), rec.grant(1.5, "C1", "B"), rec.grant(1.6, "C2", "D"),
                       rec.release(2.0, "C1", "B"), rec.grant(2.5, "C1", "B"), rec.grant(3.0, "C1", "C")):
            writer.write(record)
    assert rec.recorded_holdings(path, "C1") == {"A", "B", "C"}
    # the store holds A, may hold C (recovering); B's release reached the disk but not the recording
    again = rec.releases_beyond(path, "C1", frozenset({"A", "C"}), 9.0)
    assert again == [rec.release(9.0, "C1", "B")]
    assert rec.recorded_holdings(tmp_path / "none.jsonl", "C1") == frozenset()
