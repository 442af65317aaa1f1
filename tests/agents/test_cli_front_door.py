"""The command line a person expects: ``--version``, ``python -m minifab``, ``-v``/``-q`` on every command, a
``--help`` that imports no heavy module, bundled layout and scenario names accepted from any directory."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from minifab import __version__
from minifab.agents.cli import build_parser, command_index, log_level, main
from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import resolve_layout
from minifab.layouts.scenario import resolve_scenario

ROOT = Path(__file__).resolve().parents[2]


def parsers(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from parsers(sub)


def test_version_and_python_dash_m(tmp_path):
    out = subprocess.run([sys.executable, "-m", "minifab", "--version"], capture_output=True, text=True, cwd=tmp_path,
                         timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == f"minifab {__version__}"


def test_every_command_and_subcommand_takes_verbose_and_quiet():
    full = build_parser()
    every = list(parsers(full))
    assert len(every) > 25  # the top level, every command, every benchmark
    for parser in every:
        options = parser._option_string_actions
        assert "-v" in options and "-q" in options, parser.prog
    assert log_level(full.parse_args(["-v", "audit", "x.jsonl"])) == 20
    assert log_level(full.parse_args(["audit", "-vv", "x.jsonl"])) == 10
    assert log_level(full.parse_args(["audit", "x.jsonl", "-qq"])) == 50
    assert log_level(full.parse_args(["audit", "x.jsonl"])) == 30


def test_the_command_index_names_every_command_without_importing_it():
    registered = set(build_parser()._subparsers._group_actions[0].choices)
    assert set(command_index()) == registered
    code = ("import sys; from minifab.agents.cli import build_parser; build_parser(['--help']); "
            "heavy = [m for m in ('numpy', 'zenoh', 'shapely', 'matplotlib', 'aiohttp') if m in sys.modules]; "
            "print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_bundled_names_work_from_any_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["layout", "check", "grid"]) == 0
    assert "layout 'grid' is valid" in capsys.readouterr().out
    assert main(["route", "l-corridor", "--from", "load", "--to", "unload"]) == 0
    with pytest.raises(LayoutError, match="bundled: grid, l-corridor, minifactory"):
        resolve_layout("gird")
    assert main(["layout", "check", "gird"]) == 2
    assert "bundled: grid, l-corridor, minifactory" in capsys.readouterr().err
    example = resolve_scenario("example")
    assert example.read_bytes() == (ROOT / "docs" / "examples" / "scenario.toml").read_bytes()
    assert main(["sim", "example", "--json", str(tmp_path / "run.json")]) == 0
    with pytest.raises(LayoutError, match="bundled: example"):
        resolve_scenario("exmaple")
