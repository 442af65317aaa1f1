"""Writing recordings (docs/recording-format.md): the run's shared clock and the append-only writer."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from minifab.agents.recording.reader import read_header
from minifab.agents.recording.records import (
    Header,
    Record,
    RecordingError,
    encode,
    record_from_dict,
)

__all__ = ['RecordingWriter', 'RunClock', 'write_records']

class RunClock:
    """The run's shared clock: t = seconds since ``epoch`` (unix time, chosen by the launcher, passed to every
    process). Read through `time.monotonic` plus an offset calibrated once against `time.time`, so t never goes
    back within a process (NTP steps) and agrees across the processes of one machine to the calibration error."""

    def __init__(self, epoch: float | None = None) -> None:
        self.epoch = time.time() if epoch is None else float(epoch)
        self._offset = time.time() - time.monotonic() - self.epoch

    def now(self) -> float:
        return time.monotonic() + self._offset


class RecordingWriter:
    """Append-only JSON Lines writer of one agent process; each record is flushed as it is written.

    A new or empty file gets ``header`` as its first line. Reopening an existing file (a restarted agent) keeps
    its header, which must agree with ``header`` on layout and footprint, and cuts a torn last line (a record
    whose write was interrupted: never a whole record). `write` is synchronous and short, so it may be called
    from asyncio code directly; a lock makes it safe from other threads too.
    """

    def __init__(self, path: str | Path, header: Header, *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.header = header
        self.fsync = fsync
        self._lock = threading.Lock()
        self.count = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existing = self.path.exists() and self.path.stat().st_size > 0
        if existing:
            self._prepare_append()
        self._file = self.path.open("ab")
        if not existing:
            self._put(encode(header))
        self.reopened = existing

    def _prepare_append(self) -> None:
        old = read_header(self.path)
        if Path(old.layout).name != Path(self.header.layout).name or old.footprint != self.header.footprint:
            raise RecordingError(
                f"{self.path}:1: cannot append: the file's header names layout {old.layout!r} with footprint "
                f"{list(old.footprint)}, this writer {self.header.layout!r} with {list(self.header.footprint)}"
            )
        with self.path.open("rb+") as handle:
            handle.seek(0, os.SEEK_END)
            size = handle.tell()
            handle.seek(max(0, size - 65536))
            tail = handle.read()
            if not tail.endswith(b"\n"):
                cut = tail.rfind(b"\n")
                handle.truncate(size - len(tail) + cut + 1 if cut >= 0 else 0)

    def _put(self, data: bytes) -> None:
        self._file.write(data)
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    def write(self, record: Record | dict[str, Any]) -> bytes:
        """Validate and append one record; return its encoded line (the telemetry payload)."""
        if isinstance(record, dict):
            record = record_from_dict(record)
        if isinstance(record, Header):
            raise RecordingError(f"{self.path}: the header is written once, by the constructor")
        data = encode(record)
        with self._lock:
            if self._file.closed:
                raise RecordingError(f"{self.path}: writer is closed")
            self._put(data)
            self.count += 1
        return data

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_records(path: str | Path, records: Iterable[Record]) -> Path:
    """Write a whole recording (header first) at once: for tests, simulations and merged runs."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as handle:
        for record in records:
            handle.write(encode(record))
    return path
