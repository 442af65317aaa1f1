"""`minifab release --factory NAME --courier ID --force`: operator force-release of a removed courier's areas.

Only for a courier that was physically removed from the platen: its grants are dropped everywhere, so another
courier may then enter its areas. Refused without ``--force``, and refused while the courier's liveliness token
is present (stop the courier first). The command asks one live agent (``minifab/<f>/admin/force-release/<node>``)
to broadcast the force-release, and logs the action (a printed line and a ``minifab.operator`` log record).

With ``--tls DIR`` (an *operator* identity folder) the request carries the operator's signed authorization
(`minifab.protocol.operator_auth.sign_force`) of the courier's incarnations up to the newest one any live agent
reports: every agent of a TLS factory checks it (chain to the factory CA, role operator, this factory and courier,
and that the courier is not back in a newer incarnation) before it drops anything, and the factory's access
control lets only operator identities reach ``admin/force-release``. Without TLS (plain loopback development) any
process that reaches an agent can force-release: insecure, see docs/deployment.md.
"""

from __future__ import annotations

import argparse
import getpass
import json
import logging
import sys

from minifab.agents.errors import InputError
from minifab.agents.monitor.reservations import collect
from minifab.agents.options import add_session_options, session_settings
from minifab.protocol.keys import KeyNameError, check_name
from minifab.protocol.operator_auth import sign_force
from minifab.protocol.transport import decode_json_replies, open_client_session, query_blocking

log = logging.getLogger("minifab.operator")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("release", help="operator: force-release a removed courier's areas (--force)")
    add_session_options(parser)
    parser.set_defaults(tls_role="operator")  # --tls must be an operator's identity folder
    parser.add_argument("--courier", required=True)
    parser.add_argument("--force", action="store_true", help="confirm: the courier is physically off the platen")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        courier = check_name(args.courier, "--courier")
    except KeyNameError as error:
        raise InputError(str(error)) from None
    if not args.force:
        raise InputError(
            f"--courier {courier}: refusing to release without --force; force-release only a courier that was "
            "removed from the platen (its areas become free for others)"
        )
    keys, settings = session_settings(args)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s")
    session = open_client_session(settings)
    try:
        alive, snapshots = collect(session, keys, args.timeout)
        if courier in alive:
            raise InputError(
                f"--courier {courier}: its agent is live (token minifab/{args.factory}/alive/{courier}); "
                "stop and remove the courier before force-releasing it"
            )
        if not alive:
            print(f"no live agent of factory {args.factory!r}: nothing released")
            return 1
        request = {"courier": courier, "operator": getpass.getuser()}
        if settings.tls is not None:
            request["operator"] = settings.tls.identity.name
            # the newest incarnation of the courier any live agent heard of: the token removes those up to it only
            heard = [snap.get("incarnations") for snap in snapshots.values()]
            incarnation = max((h[courier] for h in heard if isinstance(h, dict) and type(h.get(courier)) is int),
                              default=0)
            request["auth"] = sign_force(settings.tls.identity.folder, keys.factory, courier, incarnation)
        payload = json.dumps(request).encode()
        answers = []
        for node in sorted(alive):
            answers = decode_json_replies(query_blocking(session, keys.force_release(node), payload, args.timeout))
            if answers:
                break
    finally:
        session.close()
    if not answers:
        print(f"no live agent answered the force-release of {courier} within {args.timeout} s")
        return 1
    answer = answers[0]
    if "error" in answer:
        raise InputError(f"--courier {courier}: agent {answer.get('node')} refused: {answer['error']}")
    log.warning("operator %s force-released courier %s via agent %s", getpass.getuser(), courier, answer["node"])
    print(f"force-released courier {courier} via agent {answer['node']} (broadcast to every agent)")
    return 0
