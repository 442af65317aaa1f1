"""`minifab protocol-agent`: one reservation node in its own process, scripted through stdin.

Used by the integration tests and `minifab bench protocol`. It opens a Zenoh peer session, runs a
`ReservationNode` (SQLite store at ``--db``) under a `NodeRunner`, and reads one command per line on stdin:

=====================================  ===================================================================
``acquire TAG AREA [AREA ...]``        request the areas; answered by a ``granted``/``refused``/``timeout``
``release AREA [AREA ...]``            release held areas (``releasing`` is printed *before* the node acts)
``withdraw TAG``                       withdraw a pending request
``loop TAG AREA COUNT [HOLD_MS]``      COUNT × (acquire AREA, hold, release); one ``loop_done`` line
``snapshot`` / ``stats``               print the node's snapshot / message and grant counters
``quit``                               close cleanly (also on EOF or SIGTERM)
=====================================  ===================================================================

Every output is one JSON line with ``event`` and ``t`` (``time.monotonic()``, the same clock for every process
of the machine), e.g. ``{"event": "granted", "tag": "x", "areas": ["A1"], "t": ...}``. Lines ``ready`` (node
started) and ``mesh`` (every roster peer's liveliness token seen) let a driver wait without sleeping.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from pathlib import Path

from minifab.agents.options import add_tls_options, add_zenoh_options
from minifab.agents.runtime.protocol_agent import serve


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "protocol-agent", help="run one reservation node in this process, scripted through stdin (JSON lines out)"
    )
    parser.add_argument("--factory", required=True)
    parser.add_argument("--id", required=True, dest="node_id")
    parser.add_argument("--roster", required=True, help="comma-separated node ids, this one included")
    parser.add_argument("--conflicts", type=Path, help='JSON: {"areas": [...], "pairs": [[a, b], ...]} or adjacency')
    parser.add_argument("--conflict", action="append", default=[], metavar="A:B", help="one conflicting pair")
    parser.add_argument("--areas", default="", help="comma-separated area ids (each conflicts with itself)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--multicast", action="store_true", help="turn multicast scouting on (LAN)")
    add_zenoh_options(parser)
    add_tls_options(parser, role="courier", name_from="node_id")
    parser.add_argument("--db", type=Path, required=True, help="SQLite file of this node's durable state")
    parser.add_argument(
        "--voters",
        help="comma-separated voter committee, a subset of --roster, the same on every node (default: every node)",
    )
    parser.add_argument(
        "--durability",
        choices=["full", "process"],
        default="full",
        help="full: fsync every commit (default); process: synchronous=NORMAL, survives process crashes only",
    )
    parser.add_argument(
        "--lazy-held",
        action="store_true",
        help="report a grant without waiting for the disk (NodeConfig.lazy_held; docs/protocol.md, \"Lazy held\")",
    )
    parser.add_argument(
        "--thrifty",
        action="store_true",
        help="send a new request to a quorum of the voters first (NodeConfig.thrifty)",
    )
    parser.add_argument(
        "--retransmit-ms", type=float, help="first retransmission of an unanswered message (node default if unset)"
    )
    parser.add_argument("--acquire-timeout", type=float, default=60.0, help="seconds before a request is withdrawn")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s")
    profile_to = os.environ.get("MINIFAB_PROFILE_DIR")  # diagnostics: cProfile of each agent process
    if not profile_to:
        return asyncio.run(serve(args))
    import cProfile

    profiler = cProfile.Profile()
    try:
        return profiler.runcall(asyncio.run, serve(args))
    finally:
        profiler.dump_stats(str(Path(profile_to) / f"{args.node_id}.prof"))


def main(argv: list[str] | None = None) -> int:
    """Run without the CLI's discovery of every command (faster start, independent of other commands)."""
    from minifab.agents.cli import USER_ERRORS

    parser = argparse.ArgumentParser(prog="minifab")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["protocol-agent", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except USER_ERRORS as error:
        for problem in getattr(error, "problems", None) or [str(error)]:
            print(f"minifab protocol-agent: error: {problem}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
