"""`minifab host SPEC.json`: several courier agents in one process (docs/agents.md "Many couriers per process").

The spec file is written by `minifab up/run --per-process K` (`runtime.launcher`); its format is
`minifab.agents.runtime.host`'s. Each courier is the same agent as `minifab agent`'s, with its own identity, Zenoh
session, store and recording; one control thread steps them all.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``minifab host``."""
    parser = subparsers.add_parser("host", help="run several courier agents in one process (a launcher's spec file)")
    parser.add_argument("spec", metavar="SPEC.json", help="the host's spec file (written by up/run --per-process)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the host's couriers until every one has ended."""
    from minifab.agents.runtime.host import read_spec, run_host

    return run_host(read_spec(Path(args.spec)))
