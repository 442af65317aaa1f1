"""`TelemetryWatch.settle` (used by `Factory.kill`) and `seed` with a recording (used by `Factory.restart`): after a
kill the dead courier's held areas are what its own final recording says, late samples of its dead life change
nothing, and its restart reads what the new life recorded first. The watch is built without a Zenoh session."""

import queue
import threading
from collections import deque

from minifab.agents import recording as rec
from minifab.agents.recording.records import Header, encode
from minifab.testing.telemetry import TelemetryWatch

HEADER = Header(layout="two-lanes.toml", footprint=(0.12, 0.12), couriers=("C1",))


class NoAudit:
    def feed(self, record) -> None:
        pass


def watch() -> TelemetryWatch:
    w = TelemetryWatch.__new__(TelemetryWatch)
    w.cond, w.held, w.dead, w.last_state, w.records = threading.Condition(), {}, set(), {}, 0
    w.recent, w.auditor, w.closed, w._inbox = deque(maxlen=100), NoAudit(), False, queue.SimpleQueue()
    threading.Thread(target=w._work, daemon=True).start()
    return w


def deliver(w: TelemetryWatch, *samples: bytes) -> None:
    """Hand samples to the worker and wait (on the watch's condition, no sleep) until it has handled them."""
    target = w.records + len(samples)
    for sample in samples:
        w._inbox.put(sample)
    w.wait_until(lambda: w.records >= target, 10.0, "the samples handled")


def test_a_late_sample_of_a_dead_life_changes_nothing(tmp_path):
    path = tmp_path / "C1.jsonl"
    with rec.RecordingWriter(path, HEADER) as writer:  # release A published (in flight), A granted again and
        writer.write(rec.grant(1.0, "C1", "A"))        # written, then SIGKILL before that grant was published
        late = writer.write(rec.release(2.0, "C1", "A"))
        writer.write(rec.grant(2.01, "C1", "A"))
    w = watch()
    w.settle("C1", path)
    assert w.held["C1"] == {"A"}
    deliver(w, late)
    assert w.held["C1"] == {"A"}  # the final recording has the last word


def test_a_restart_reads_what_the_new_life_recorded_while_it_counted_as_dead(tmp_path):
    path = tmp_path / "C1.jsonl"
    with rec.RecordingWriter(path, HEADER) as writer:
        writer.write(rec.grant(1.0, "C1", "A"))
        writer.write(rec.grant(1.5, "C1", "B"))
    w = watch()
    w.settle("C1", path)
    with rec.RecordingWriter(path, HEADER) as writer:  # the new life: a release the kill cut from its record
        published = writer.write(rec.release(5.0, "C1", "B"))
    deliver(w, published)  # published before the restart was reported: ignored as a sample ...
    assert w.held["C1"] == {"A", "B"}
    w.seed("C1", ["A"], 5.0, recording=path)  # ... but the restart reads the file
    assert w.held["C1"] == {"A"}
    deliver(w, encode(rec.grant(6.0, "C1", "C")))  # alive again: samples count
    assert w.held["C1"] == {"A", "C"}


def test_a_recording_killed_before_its_header_leaves_the_view_as_it_was(tmp_path):
    path = tmp_path / "C1.jsonl"
    path.write_bytes(b"")  # the writer opened the file and was killed before the header's write
    w = watch()
    w.held["C1"] = {"A"}
    w.settle("C1", path)
    assert w.held["C1"] == {"A"} and "C1" not in w.dead
