"""The audit report: audit recordings with the monitor's `Auditor`, print or write its summary.

Used by `minifab audit`, `run`, `up`, `monitor` and `demo`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.monitor.auditor import AuditGeometry, Auditor, AuditSettings, load_audit_layout
from minifab.agents.recording import DEFAULT_REORDER_WINDOW, Header, ReadReport, RecordingError, merge_recordings

MAX_LISTED = 50


def resolve_layout(header: Header, recording: Path, override: str | None) -> Path:
    """The layout file: ``override``, else the header's path as given, else relative to the recording."""
    if override:
        from minifab.layouts.loader import resolve_layout as resolve_named

        return resolve_named(override)
    named = Path(header.layout)
    for candidate in (named, recording.parent / named, recording.parent / named.name):
        if candidate.is_file():
            return candidate
    try:
        from minifab.layouts.loader import bundled_layout

        bundled = bundled_layout(named.stem)
        if bundled.is_file():
            return bundled
    except (ImportError, ModuleNotFoundError):  # pragma: no cover
        pass
    raise InputError(f"{recording}:1: header names layout {header.layout!r}, which is not a file (here or beside "
                     "the recording): give it with --layout")


def audit_files(
    files: list[str], layout: str | None, settings: AuditSettings, *, skip_bad_lines: bool = False,
    window: float = DEFAULT_REORDER_WINDOW,
) -> tuple[dict[str, Any], ReadReport]:
    """Audit a run's recording files; return the summary and what the reader skipped."""
    report = ReadReport()
    stream = merge_recordings(files, window=window, report=report)
    header = next(stream)
    assert isinstance(header, Header)
    geometry = AuditGeometry.from_layout(load_audit_layout(resolve_layout(header, Path(files[0]), layout)))
    auditor = Auditor(geometry, settings)
    auditor.feed(header)
    auditor.feed_all(stream)
    if report.errors and not skip_bad_lines:
        listed = [str(issue) for issue in report.errors[:MAX_LISTED]]
        more = len(report.errors) - len(listed)
        if more:
            listed.append(f"... and {more} more bad lines")
        message = (f"{report.errors[0].path}: {len(report.errors)} bad line(s), recording refused (use "
                   "--skip-bad-lines to audit the rest)")
        raise RecordingError(message, problems=[*listed, message])
    summary = auditor.summary()
    summary["files"] = [str(f) for f in files]
    summary["invalid_lines"] = [str(issue) for issue in report.errors[:MAX_LISTED]]
    summary["invalid_line_count"] = len(report.errors)
    summary["skipped_torn_lines"] = [str(issue) for issue in report.warnings]
    if report.errors:
        summary["clean"] = False
    return summary, report


def print_summary(summary: dict[str, Any], out=None) -> None:
    out = out or sys.stdout
    latency = summary["acquire_latency_ms"]
    fmt = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
    print(
        f"{summary['couriers']} couriers, {summary['duration_s']:.2f} s, {summary['records']} records: "
        f"{summary['missions_completed']} missions done ({summary['throughput_per_min']:.2f}/min: missions ÷ the "
        f"{summary['duration_s']:.1f} s recorded), "
        f"acquire latency p50 {fmt(latency['p50'])} ms p99 {fmt(latency['p99'])} ms, "
        f"longest wait {summary['longest_wait_s']:.3f} s, deadlocks {summary['deadlocks_detected']} detected / "
        f"{summary['deadlocks_resolved']} resolved", file=out,
    )
    for key in ("collisions", "area_violations", "reservation_overlaps", "stuck"):
        count = summary[key]
        line = f"  {key}: {count}"
        first = summary["first_events"].get(key)
        if count and first:
            event = first[0]
            who = event.get("couriers") or event.get("courier")
            line += f" (first at t = {event['t']:.3f} s: {who})"
        print(line, file=out)
    for issue in summary.get("skipped_torn_lines", []):
        print(f"  warning: {issue}", file=out)
    for issue in summary.get("invalid_lines", []):
        print(f"  skipped bad line: {issue}", file=out)
    warnings = summary.get("warnings") or {}
    if warnings:
        print("  notes: " + ", ".join(f"{k} {v}" for k, v in warnings.items()), file=out)


def write_summary(summary: dict[str, Any], path: str | None) -> None:
    if path:
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
