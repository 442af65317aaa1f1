"""`minifab audit FILE.jsonl [FILE ...]`: check a recording offline with the monitor's `Auditor`.

Exit 0 if clean, 1 if any violation (collision, area violation, reservation overlap, stuck courier), 2 on bad input.
A corrupt recording is refused by default: every bad line is listed as ``FILE:LINE: rule`` and the exit status is
2 with no verdict (a line that cannot be read could hide a violation). ``--skip-bad-lines`` audits the readable
lines instead, lists the bad ones in the summary (``invalid_lines``) and never reports such a run as clean.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.agents.monitor import AuditGeometry, Auditor, AuditSettings, load_audit_layout
from minifab.agents.recording import DEFAULT_REORDER_WINDOW, Header, ReadReport, RecordingError, merge_recordings

MAX_LISTED = 50


def add_check_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by `audit` and `monitor`."""
    defaults = AuditSettings()
    parser.add_argument("--stuck-bound", type=float, default=defaults.stuck_bound, metavar="S",
                        help=f"seconds on a mission without moving before a courier counts as stuck "
                             f"(default {defaults.stuck_bound:g})")
    parser.add_argument("--sync-window", type=float, default=defaults.sync_window, metavar="S",
                        help="states of two couriers at most this far apart in t are checked for collision "
                             f"(default {defaults.sync_window:g})")


def settings_from(args: argparse.Namespace) -> AuditSettings:
    for name in ("stuck_bound", "sync_window"):
        value = getattr(args, name)
        if not value > 0:
            raise InputError(f"--{name.replace('_', '-')} {value!r}: must be a positive number of seconds")
    return AuditSettings(stuck_bound=args.stuck_bound, sync_window=args.sync_window)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("audit", help="check a recording: collisions, area violations, overlaps, stuck")
    parser.add_argument("files", nargs="+", metavar="FILE.jsonl",
                        help="recording (several files of one run are merged by t)")
    parser.add_argument("--layout", metavar="FILE", help="layout file (default: the one the header names)")
    parser.add_argument("--json", metavar="SUMMARY.json", help="write the summary JSON here")
    add_check_options(parser)
    parser.add_argument("--skip-bad-lines", action="store_true",
                        help="audit the readable lines of a corrupt recording instead of refusing it")
    parser.add_argument("--reorder-window", type=float, default=DEFAULT_REORDER_WINDOW, metavar="S",
                        help="how far (s) lines of one file may be out of t order (default %(default)g)")
    parser.set_defaults(func=run)


def resolve_layout(header: Header, recording: Path, override: str | None) -> Path:
    """The layout file: ``override``, else the header's path as given, else relative to the recording."""
    if override:
        return Path(override)
    named = Path(header.layout)
    for candidate in (named, recording.parent / named, recording.parent / named.name):
        if candidate.is_file():
            return candidate
    try:
        from minifab.agents.layout import bundled_layout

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
        f"{summary['missions_completed']} missions done ({summary['throughput_per_min']:.2f}/min), "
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


def run(args: argparse.Namespace) -> int:
    summary, _ = audit_files(args.files, args.layout, settings_from(args), skip_bad_lines=args.skip_bad_lines,
                             window=args.reorder_window)
    print_summary(summary)
    write_summary(summary, args.json)
    verdict = "clean" if summary["clean"] else f"NOT clean: {summary['violations']} violation(s)"
    if summary.get("invalid_line_count"):
        verdict += f", {summary['invalid_line_count']} bad line(s) skipped"
    print(f"{', '.join(args.files)}: {verdict}")
    return 0 if summary["clean"] else 1
