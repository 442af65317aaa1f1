"""Recording format: line validation (file:line: rule), torn last lines, merge order, the writer."""

from __future__ import annotations

import asyncio
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.agents.recording import (
    Header,
    ReadReport,
    RecordingError,
    RecordingWriter,
    State,
    grant,
    merge_recordings,
    parse_record,
    read_recording,
    release,
    write_merged,
)

HEADER = Header(layout="two-lanes.toml", footprint=(0.12, 0.12), couriers=("C1", "C2"))


def state(t, courier="C1", x=0.15):
    return State(t, courier, (x, 0.15, 0.0), (0.0, 0.0, 0.0), "v", "sw", ("sw",))


@pytest.mark.parametrize(("line", "rule"), [
    ('{"type": "state", "t": 1.0, "courier": "C1", "x": [1, 2], "v": [0], "mode": "v", "area": "a", "held": []}',
     "'x' must be 3 finite numbers"),
    ('{"type": "grant", "t": "soon", "courier": "C1", "area": "a"}', "'t' must be a finite number"),
    ('{"type": "mission", "t": 1, "courier": "C1", "event": "begin", "to": "s"}', "'event' must be one of start, done"),
    ('{"type": "teleport", "t": 1, "courier": "C1"}', "'type' must be one of header"),
    ('{"type": "release", "t": 1, "courier": "", "area": "a"}', "'courier' must be a non-empty string"),
    ('[1, 2]', "a record must be a JSON object"),
    ('{"type": "grant", "t": 1, "courier": "C1", "area": "a"', "not valid JSON"),
])
def test_bad_lines_name_the_place_and_the_rule(line, rule):
    with pytest.raises(RecordingError) as error:
        parse_record(line, "run.jsonl:7")
    assert str(error.value).startswith("run.jsonl:7: ")
    assert rule in str(error.value)


def test_records_round_trip():
    for record in (HEADER, state(0.5), grant(1.0, "C1", "se"), release(1.5, "C1", "sw")):
        assert parse_record(json.dumps(record.as_dict())) == record


def test_strict_read_stops_at_the_first_bad_line_with_file_and_line(tmp_path):
    path = tmp_path / "run.jsonl"
    lines = [HEADER.as_dict(), state(0.0).as_dict(), {"type": "grant", "t": 0.1, "courier": "C1"},
             state(0.01).as_dict()]
    path.write_text("".join(json.dumps(o) + "\n" for o in lines))
    with pytest.raises(RecordingError, match=rf"{path}:3: 'area' must be a non-empty string"):
        list(read_recording(path))
    report = ReadReport()
    assert [n for n, _ in read_recording(path, report)] == [1, 2, 4]
    assert [(i.line, i.message) for i in report.errors] == [(3, "'area' must be a non-empty string, got None")]


def test_header_must_come_first_and_couriers_must_be_listed(tmp_path):
    path = tmp_path / "run.jsonl"
    path.write_text(json.dumps(state(0.0).as_dict()) + "\n")
    with pytest.raises(RecordingError, match=r":1: the first line must be a .*header"):
        list(read_recording(path))
    path.write_text(json.dumps(HEADER.as_dict()) + "\n" + json.dumps(state(0.0, "C9").as_dict()) + "\n")
    with pytest.raises(RecordingError, match=r":2: courier 'C9' is not one of the header's couriers"):
        list(read_recording(path))


def test_torn_last_line_is_skipped_with_a_warning(tmp_path):
    path = tmp_path / "run.jsonl"
    text = json.dumps(HEADER.as_dict()) + "\n" + json.dumps(state(0.0).as_dict()) + "\n"
    path.write_text(text + '{"type": "state", "t": 0.01, "cou')
    report = ReadReport()
    assert len(list(read_recording(path, report))) == 2
    assert report.errors == [] and report.warnings[0].line == 3
    assert len(list(read_recording(path))) == 2  # strict readers skip it too


def test_merge_orders_by_t_and_is_stable(tmp_path):
    a = tmp_path / "C1.jsonl"
    b = tmp_path / "C2.jsonl"
    with RecordingWriter(a, Header("two-lanes.toml", (0.12, 0.12), ("C1",))) as w:
        for t in (0.0, 0.02, 0.01, 0.03):  # one line slightly out of order (within the window)
            w.write(state(t, "C1"))
        w.write(grant(0.03, "C1", "se"))
    with RecordingWriter(b, Header("two-lanes.toml", (0.12, 0.12), ("C2",))) as w:
        for t in (0.005, 0.02, 0.03):
            w.write(state(t, "C2"))
    merged = list(merge_recordings([a, b]))
    assert isinstance(merged[0], Header) and merged[0].couriers == ("C1", "C2")
    order = [(r.t, r.courier, r.type) for r in merged[1:]]
    assert order == [(0.0, "C1", "state"), (0.005, "C2", "state"), (0.01, "C1", "state"), (0.02, "C1", "state"),
                     (0.02, "C2", "state"), (0.03, "C1", "state"), (0.03, "C1", "grant"), (0.03, "C2", "state")]
    out = tmp_path / "run.jsonl"
    assert write_merged([a, b], out) == len(merged)
    assert [r for _, r in read_recording(out)] == merged


def test_merge_refuses_lines_far_out_of_order_and_mismatched_headers(tmp_path):
    a = tmp_path / "C1.jsonl"
    with RecordingWriter(a, Header("two-lanes.toml", (0.12, 0.12), ("C1",))) as w:
        w.write(state(5.0))
        w.write(state(1.0))
    with pytest.raises(RecordingError, match=r"C1.jsonl:3: t = 1.000000 s goes back more than"):
        list(merge_recordings([a], window=1.0))
    b = tmp_path / "C2.jsonl"
    RecordingWriter(b, Header("grid.toml", (0.12, 0.12), ("C2",))).close()
    with pytest.raises(RecordingError, match=r"C2.jsonl:1: header names layout 'grid.toml'"):
        list(merge_recordings([tmp_path / "C1.jsonl", b]))


@given(st.lists(st.lists(st.integers(0, 50), max_size=20), min_size=1, max_size=4))
def test_merge_is_a_stable_sort_of_sorted_files(tmp_path_factory, streams):
    directory = tmp_path_factory.mktemp("merge")
    paths = []
    for i, times in enumerate(streams):
        path = directory / f"C{i}.jsonl"
        path.unlink(missing_ok=True)
        with RecordingWriter(path, Header("x.toml", (0.1, 0.1), (f"C{i}",))) as w:
            for k, t in enumerate(sorted(times)):
                w.write(State(t / 10, f"C{i}", (float(k), 0.0, 0.0), (0.0,), 0, None, ()))
        paths.append(path)
    got = [(r.t, r.courier, r.x[0]) for r in list(merge_recordings(paths))[1:]]
    expected = sorted(((t / 10, f"C{i}", float(k)) for i, times in enumerate(streams)
                       for k, t in enumerate(sorted(times))), key=lambda r: (r[0], int(r[1][1:]), r[2]))
    assert got == expected


def test_writer_reopen_cuts_a_torn_tail_and_keeps_the_header(tmp_path):
    path = tmp_path / "C1.jsonl"
    with RecordingWriter(path, HEADER) as w:
        w.write(state(0.0))
    with path.open("ab") as f:
        f.write(b'{"type":"state","t":0.0')  # killed mid-line
    with RecordingWriter(path, HEADER) as w:
        assert w.reopened
        w.write(state(0.5))
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[2])["t"] == 0.5
    with pytest.raises(RecordingError, match="cannot append"):
        RecordingWriter(path, Header("other.toml", (0.12, 0.12), ("C1",)))
    with pytest.raises(RecordingError, match="'area' must be"):
        RecordingWriter(path, HEADER).write({"type": "grant", "t": 1.0, "courier": "C1"})


async def test_writer_from_concurrent_asyncio_tasks(tmp_path):
    path = tmp_path / "C1.jsonl"
    writer = RecordingWriter(path, HEADER)

    async def task(offset: int) -> None:
        for k in range(50):
            writer.write(state(k * 0.01 + offset * 1e-4))
            await asyncio.sleep(0)

    await asyncio.gather(*(task(i) for i in range(4)))
    writer.close()
    assert len([r for _, r in read_recording(path)]) == 201
