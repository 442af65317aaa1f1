"""Benchmark targets: a measured figure against its goal, printed PASS/FAIL, and the exit status of ``--check``.

Every `minifab bench` that compares with a target builds `Target` values, prints them with `report` (one
``PASS``/``FAIL`` line each, after its own figures) and returns `exit_status`: with ``--check`` a failed target is
exit 1, without it the benchmark only reports (exit 0, unless it found a safety violation of its own).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = ["Target", "add_check_option", "exit_status", "report", "targets_json"]


@dataclass(frozen=True)
class Target:
    """One goal of a benchmark: what it asks, what was measured, and whether that meets it."""

    goal: str  # e.g. "uncontended p50 ≤ 2 ms (10 agents)"
    measured: str  # e.g. "1.8 ms"; "not measured" when the run gave no figure
    met: bool

    def line(self) -> str:
        return f"{'PASS' if self.met else 'FAIL'}  {self.goal}: {self.measured}"


def add_check_option(parser: argparse.ArgumentParser) -> None:
    """``--check``: exit 1 unless every target is met."""
    parser.add_argument("--check", action="store_true", help="exit 1 unless every target is met (PASS/FAIL each)")


def report(targets: Sequence[Target], out: TextIO | None = None) -> None:
    """Print one PASS/FAIL line per target."""
    out = out or sys.stdout
    for target in targets:
        print(target.line(), file=out)


def exit_status(targets: Sequence[Target], check: bool) -> int:
    """1 if ``check`` and a target failed, else 0."""
    return 1 if check and not all(t.met for t in targets) else 0


def targets_json(targets: Sequence[Target]) -> list[dict[str, Any]]:
    """The targets as JSON-ready dicts (``goal``, ``measured``, ``met``)."""
    return [{"goal": t.goal, "measured": t.measured, "met": t.met} for t in targets]
