"""`minifab audit FILE.jsonl [FILE ...]`: check a recording offline with the monitor's `Auditor`.

Exit 0 if clean, 1 if any violation (collision, area violation, reservation overlap, stuck courier), 2 on bad input.
A corrupt recording is refused by default: every bad line is listed as ``FILE:LINE: rule`` and the exit status is
2 with no verdict (a line that cannot be read could hide a violation). ``--skip-bad-lines`` audits the readable
lines instead, lists the bad ones in the summary (``invalid_lines``) and never reports such a run as clean.
"""

from __future__ import annotations

import argparse

from minifab.agents.monitor.report import audit_files, print_summary, write_summary
from minifab.agents.options import add_check_options, settings_from
from minifab.agents.recording import DEFAULT_REORDER_WINDOW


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
