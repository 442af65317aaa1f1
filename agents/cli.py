"""The `minifab` command line: discovers subcommands in `minifab.agents.commands`.

Each module there defines ``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning an exit status). Errors of bad input print one line and exit with status 2.

Start-up stays fast (``minifab --help`` in about 0.1 s) because only the chosen command's module is imported: the
command names and one-line helps come from reading the modules' ``register`` source (`command_index`, the literal
``add_parser("NAME", help="...")`` call), and a name that cannot be found that way imports every module as before.
Every parser, nested ones included, gets ``-v/--verbose`` and ``-q/--quiet`` (logging levels: warnings by default,
``-v`` info, ``-vv`` debug, ``-q`` errors only); the top-level parser has ``--version``.
"""

from __future__ import annotations

import argparse
import ast
import functools
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence
from pathlib import Path

from minifab.agents import commands
from minifab.agents.errors import InputError
from minifab.control.errors import ControlError
from minifab.layouts.errors import LayoutError
from minifab.protocol.errors import ProtocolError

USER_ERRORS = (InputError, LayoutError, ControlError, ProtocolError)
LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"


@functools.cache
def command_index() -> dict[str, tuple[str, str | None]]:
    """Command name → (module, help), read from each command module's ``register`` without importing it."""
    index: dict[str, tuple[str, str | None]] = {}
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        path = Path(commands.__path__[0]) / f"{info.name}.py"
        try:
            tree = ast.parse(path.read_text(encoding="utf-8"))
        except (OSError, SyntaxError):
            continue
        for node in tree.body:
            if not (isinstance(node, ast.FunctionDef) and node.name == "register"):
                continue
            for call in ast.walk(node):
                if (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
                        and call.func.attr == "add_parser" and call.args
                        and isinstance(call.args[0], ast.Constant) and isinstance(call.args[0].value, str)):
                    helps = [k.value.value for k in call.keywords
                             if k.arg == "help" and isinstance(k.value, ast.Constant)]
                    index[call.args[0].value] = (info.name, helps[0] if helps else None)
                    break
    return index


def _add_verbosity(parser: argparse.ArgumentParser, *, top: bool) -> None:
    """``-v``/``-q`` on ``parser`` and every parser below it (sub-parsers leave the top level's count alone unless
    given)."""
    default = 0 if top else argparse.SUPPRESS
    present = parser._option_string_actions
    verbose = [s for s in ("-v", "--verbose") if s not in present]
    quiet = [s for s in ("-q", "--quiet") if s not in present]
    if verbose:
        parser.add_argument(*verbose, dest="verbose", action="count", default=default,
                            help="more log output (-v info, -vv debug)")
    if quiet:
        parser.add_argument(*quiet, dest="quiet", action="count", default=default,
                            help="less log output (errors only)")
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _add_verbosity(sub, top=False)


def _wanted(argv: Sequence[str]) -> str | None:
    """The command named in ``argv`` (the first word that is not an option), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with ``argv`` only the command it names is imported (all of them if it names none known)."""
    from minifab import __version__

    parser = argparse.ArgumentParser(
        prog="minifab",
        description="Robot couriers on a shared platen: hybrid control, peer-to-peer reservations over Zenoh.",
    )
    parser.add_argument("--version", action="version", version=f"minifab {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    index = command_index()
    wanted = None if argv is None else _wanted(argv)
    everything = argv is not None and wanted is not None and wanted not in index
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        names = [name for name, (module, _) in index.items() if module == info.name]
        if argv is not None and not everything and names and wanted not in names:
            subparsers.add_parser(names[0], help=index[names[0]][1])  # listed in --help, never imported
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    _add_verbosity(parser, top=True)
    return parser


def log_level(args: argparse.Namespace) -> int:
    """WARNING by default; each -v one level more (INFO, DEBUG), each -q one less (ERROR, CRITICAL)."""
    steps = int(getattr(args, "verbose", 0) or 0) - int(getattr(args, "quiet", 0) or 0)
    return min(logging.CRITICAL, max(logging.DEBUG, logging.WARNING - 10 * steps))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=log_level(args), format=LOG_FORMAT, stream=sys.stderr)
    logging.getLogger("minifab").setLevel(log_level(args))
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
