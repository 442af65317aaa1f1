"""The `minifab` command line: discovers subcommands in `minifab.agents.commands`.

Each module there defines ``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning an exit status). Errors of bad input print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from minifab.agents import commands
from minifab.agents.errors import InputError
from minifab.control.errors import ControlError
from minifab.layouts.errors import LayoutError
from minifab.protocol.errors import ProtocolError

USER_ERRORS = (InputError, LayoutError, ControlError, ProtocolError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="minifab",
        description="Robot couriers on a shared platen: hybrid control, peer-to-peer reservations over Zenoh.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except USER_ERRORS as error:
        problems = getattr(error, "problems", None) or [str(error)]
        for problem in problems:
            print(f"minifab {args.command}: error: {problem}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
