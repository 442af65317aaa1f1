"""Reading recordings (docs/recording-format.md): line-checked reader, reorder buffer, merge of a run's files.

Every line is validated by `minifab.agents.recording.records.parse_record`; a bad line raises `RecordingError`
naming the file, the line number and the rule broken. A last line without its newline that does not parse is a torn
write (the writer was killed mid-line): readers skip it with a warning instead of failing. `merge_recordings` merges
the files of a run into one stream ordered by ``t`` (stable: ties keep file order, then line order).
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from minifab.agents.recording.records import (
    DEFAULT_REORDER_WINDOW,
    Event,
    Header,
    Record,
    RecordingError,
    Reservation,
    encode,
    parse_record,
)

__all__ = [
    'LineIssue',
    'ReadReport',
    'ReorderBuffer',
    'merge_headers',
    'merge_recordings',
    'read_header',
    'read_recording',
    'recorded_holdings',
    'releases_beyond',
    'write_merged',
]

@dataclass(frozen=True)
class LineIssue:
    """A line a reader rejected (or skipped, for a torn last line)."""

    path: str
    line: int
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}"


@dataclass
class ReadReport:
    """What a lenient read skipped: bad lines (errors) and a torn last line (a warning)."""

    errors: list[LineIssue] = field(default_factory=list)
    warnings: list[LineIssue] = field(default_factory=list)


def _check_event(event: Event, header: Header | None, where: str) -> None:
    if header is not None and header.couriers and event.courier not in header.couriers:
        raise RecordingError(
            f"{where}: courier {event.courier!r} is not one of the header's couriers ({', '.join(header.couriers)})"
        )


def read_recording(path: str | Path, report: ReadReport | None = None) -> Iterator[tuple[int, Record]]:
    """Yield ``(line number, record)`` of one file, the header first.

    Strict by default: the first bad line raises `RecordingError` (``FILE:LINE: rule``). With a ``report``, bad
    lines are recorded in ``report.errors`` and skipped. A torn last line (no newline, not JSON) is always skipped
    with a warning in ``report.warnings`` (if given). A missing or misplaced header is an error either way.
    """
    path = Path(path)
    try:
        handle = path.open("rb")
    except OSError as error:
        raise RecordingError(f"{path}: cannot read recording: {error.strerror or error}") from None
    header: Header | None = None
    with handle:
        number = 0
        for raw in handle:
            number += 1
            where = f"{path}:{number}"
            if not raw.strip():
                continue
            try:
                record = parse_record(raw, where)
            except RecordingError as error:
                if not raw.endswith(b"\n") and "not valid JSON" in str(error):
                    if report is not None:
                        report.warnings.append(
                            LineIssue(
                                str(path),
                                number,
                                "torn last line (no newline, not JSON: the writer stopped mid-line) skipped",
                            )
                        )
                    continue
                if report is None or header is None:
                    if header is None and number == 1 and report is not None:
                        raise RecordingError(
                            f"{where}: the first line must be a valid header: {str(error).split(': ', 1)[-1]}"
                        ) from None
                    raise
                report.errors.append(LineIssue(str(path), number, str(error).split(f"{where}: ", 1)[-1]))
                continue
            if isinstance(record, Header):
                if header is not None:
                    message = "a second header line (only the first line is a header)"
                    if report is None:
                        raise RecordingError(f"{where}: {message}")
                    report.errors.append(LineIssue(str(path), number, message))
                    continue
                header = record
            elif header is None:
                raise RecordingError(
                    f'{where}: the first line must be a {{"type": "header", ...}} record, got a {record.type!r} record'
                )
            else:
                try:
                    _check_event(record, header, where)
                except RecordingError as error:
                    if report is None:
                        raise
                    report.errors.append(LineIssue(str(path), number, str(error).split(f"{where}: ", 1)[-1]))
                    continue
            yield number, record
    if header is None:
        raise RecordingError(f"{path}: empty recording: the first line must be a header")


def recorded_holdings(path: str | Path, courier: str) -> frozenset[str]:
    """The areas ``courier``'s grant and release records in the recording at ``path`` leave held (what the file
    says it holds at its end). Only grant and release lines are decoded (a restart reads its whole file: hours of
    state records); bad ones are skipped. A missing file holds nothing; one without a valid header raises
    `RecordingError`."""
    path = Path(path)
    if not path.exists():
        return frozenset()
    read_header(path)
    held: set[str] = set()
    with path.open("rb") as handle:
        for line in handle:
            if b'"grant"' not in line and b'"release"' not in line:
                continue
            try:
                record = parse_record(line)
            except (RecordingError, ValueError):
                continue
            if isinstance(record, Reservation) and record.courier == courier:
                (held.add if record.kind == "grant" else held.discard)(record.area)
    return frozenset(held)


def releases_beyond(path: str | Path, courier: str, keep: frozenset[str], t: float) -> list[Reservation]:
    """Release records at ``t`` for the areas the recording at ``path`` still holds for ``courier`` beyond ``keep``
    (what its store holds or may hold): at a restart, a release whose commit a kill cut from its record."""
    return [Reservation("release", t, courier, area) for area in sorted(recorded_holdings(path, courier) - keep)]


def read_header(path: str | Path) -> Header:
    """The header of a recording (its first line)."""
    for _, record in read_recording(path):
        assert isinstance(record, Header)
        return record
    raise RecordingError(f"{path}: empty recording")  # pragma: no cover - read_recording raises first


# --- merging --------------------------------------------------------------------------------------------------
class ReorderBuffer:
    """Puts records that arrive slightly out of t order back in order: a record is released once a record
    ``window`` seconds later has been seen (or on `drain`). Ties keep arrival order. A record older than one
    more than ``window`` older than the newest one seen is *late*: `push` returns False and the caller decides
    (the merge fails, the live monitor counts it and feeds it anyway)."""

    def __init__(self, window: float = DEFAULT_REORDER_WINDOW) -> None:
        self.window = window
        self._heap: list[tuple[float, int, Any]] = []
        self._seq = 0
        self._newest = -math.inf
        self.released_t = -math.inf

    def push(self, t: float, item: Any) -> bool:
        if t < self.released_t or t < self._newest - self.window:
            return False
        heapq.heappush(self._heap, (t, self._seq, item))
        self._seq += 1
        self._newest = max(self._newest, t)
        return True

    def pop_ready(self) -> Iterator[Any]:
        horizon = self._newest - self.window
        while self._heap and self._heap[0][0] < horizon:
            t, _, item = heapq.heappop(self._heap)
            self.released_t = t
            yield item

    def drain(self) -> Iterator[Any]:
        while self._heap:
            t, _, item = heapq.heappop(self._heap)
            self.released_t = t
            yield item

    @property
    def newest(self) -> float:
        return self._newest

    def __len__(self) -> int:
        return len(self._heap)


def merge_headers(headers: Sequence[tuple[str, Header]]) -> Header:
    """One header for a merged run; the files must agree on the layout and the footprint."""
    first_path, first = headers[0]
    couriers: list[str] = []
    for path, header in headers:
        if Path(header.layout).name != Path(first.layout).name or header.footprint != first.footprint:
            raise RecordingError(
                f"{path}:1: header names layout {header.layout!r} with footprint {list(header.footprint)}, but "
                f"{first_path} names {first.layout!r} with {list(first.footprint)}: files of one run share both"
            )
        if header.factory != first.factory:
            raise RecordingError(
                f"{path}:1: header names factory {header.factory!r}, but {first_path} names "
                f"{first.factory!r}: files of one run share the factory"
            )
        couriers.extend(c for c in header.couriers if c not in couriers)
    if len(headers) == 1:
        return first
    return Header(
        layout=first.layout,
        footprint=first.footprint,
        couriers=tuple(couriers),
        factory=first.factory,
        epoch=first.epoch,
        source="merge",
        extra=dict(first.extra),
    )


def merge_recordings(
    paths: Sequence[str | Path], *, window: float = DEFAULT_REORDER_WINDOW, report: ReadReport | None = None
) -> Iterator[Record]:
    """The records of the run's files as one stream: a merged header, then every event ordered by t.

    Stable: equal t keep the order of ``paths``, then line order. Within a file, lines may be up to ``window``
    seconds out of t order (asyncio tasks of one agent stamp and write independently); a line further back is an
    error naming file and line. ``report`` as in `read_recording` (lenient: bad lines skipped and listed).
    """
    if not paths:
        raise RecordingError("no recording files given")
    readers = [read_recording(p, report) for p in paths]
    headers: list[tuple[str, Header]] = []
    for path, reader in zip(paths, readers, strict=True):
        _, header = next(reader)
        assert isinstance(header, Header)
        headers.append((str(path), header))
    merged = merge_headers(headers)
    yield merged

    def ordered(index: int, path: str, reader: Iterator[tuple[int, Record]]) -> Iterator[tuple[float, int, int, Event]]:
        buffer = ReorderBuffer(window)
        for number, record in reader:
            assert not isinstance(record, Header)
            _check_event(record, merged, f"{path}:{number}")
            if not buffer.push(record.t, (number, record)):
                raise RecordingError(
                    f"{path}:{number}: t = {record.t:.6f} s goes back more than the reordering window "
                    f"({window:g} s) behind t = {buffer.newest:.6f} s of an earlier line: lines of one file must "
                    "be in t order (within the window)"
                )
            for n, r in buffer.pop_ready():
                yield r.t, index, n, r
        for n, r in buffer.drain():
            yield r.t, index, n, r

    streams = [ordered(i, str(p), r) for i, (p, r) in enumerate(zip(paths, readers, strict=True))]
    for _, _, _, record in heapq.merge(*streams, key=lambda item: (item[0], item[1], item[2])):
        yield record


def write_merged(paths: Sequence[str | Path], out: str | Path, *, window: float = DEFAULT_REORDER_WINDOW) -> int:
    """Merge the run's files into ``out`` (written to a temporary file, then renamed); return the record count."""
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    count = 0
    with tmp.open("wb") as handle:
        for record in merge_recordings(paths, window=window):
            handle.write(encode(record))
            count += 1
    os.replace(tmp, out)
    return count


# --- the clock and the writer ---------------------------------------------------------------------------------
