"""`minifab pki init DIR` / `minifab pki issue DIR --courier C1 ...`: the factory CA and identity folders.

``init`` creates the factory CA in ``DIR/ca`` (its key never leaves it). ``issue`` writes one identity folder per
name, ``DIR/<name>`` (0700: ``cert.pem``, ``key.pem`` 0600, ``ca.pem``, ``factory.json``), the folder that
``--tls`` of every other command takes. See docs/deployment.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROLE_OPTIONS = ("courier", "operator", "router", "viewer")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("pki", help="factory CA and identity certificates for --tls")
    inner = parser.add_subparsers(dest="pki", metavar="ACTION", required=True)
    init = inner.add_parser("init", help="create the factory CA in DIR")
    init.add_argument("dir", metavar="DIR", type=Path)
    init.add_argument("--factory", default="minifab", help="name in the CA's common name (default %(default)s)")
    init.set_defaults(func=run_init)
    issue = inner.add_parser("issue", help="issue identity folders DIR/<name> (certificate CN = name)")
    issue.add_argument("dir", metavar="DIR", type=Path)
    for role in ROLE_OPTIONS:
        issue.add_argument(f"--{role}", action="append", default=[], metavar="NAME",
                           help=f"issue a {role} identity (repeatable, or comma separated)")
    issue.add_argument("--host", action="append", default=[], metavar="NAME",
                       help="an extra host name or address for the certificates (besides localhost, 127.0.0.1)")
    issue.set_defaults(func=run_issue)


def run_init(args: argparse.Namespace) -> int:
    from minifab.agents.pki.authority import init_ca

    path = init_ca(args.dir, args.factory)
    print(f"factory CA created: {path} (its key {path.parent / 'ca-key.pem'} stays here, owner-only)")
    return 0


def run_issue(args: argparse.Namespace) -> int:
    from minifab.agents.errors import InputError
    from minifab.agents.pki.authority import issue

    wanted = [(name.strip(), role) for role in ROLE_OPTIONS for value in getattr(args, role)
              for name in value.split(",") if name.strip()]
    if not wanted:
        raise InputError("pki issue: name at least one identity (--courier, --operator, --router or --viewer)")
    hosts = [h.strip() for value in args.host for h in value.split(",") if h.strip()]
    for name, role in wanted:
        issued = issue(args.dir, name, role, hosts)
        print(f"issued {role} {name}: {issued.folder}")
    return 0
