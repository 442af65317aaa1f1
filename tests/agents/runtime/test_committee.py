"""The voter committee and protocol paths of a fleet (`runtime.committee.ProtocolChoice`, the options of
`agents/options.py`): every command derives the same committee from the same roster, the launcher hands every
process (lone agents and agent hosts) the same one explicitly, and bad choices are refused naming the option."""

from __future__ import annotations

import random
import shlex
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.agents.cli import build_parser, main
from minifab.agents.commands.agent import settings_from
from minifab.agents.errors import InputError
from minifab.agents.options import protocol_choice
from minifab.agents.planning.missions import courier_ids
from minifab.agents.runtime.committee import ProtocolChoice
from minifab.agents.runtime.host import read_spec, settings_from_json, settings_json
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.loader import bundled_layout
from minifab.protocol.config import default_committee

MINIFACTORY = str(bundled_layout("minifactory"))
ROSTER = courier_ids(7)

# each command's required arguments, with a roster of 7 couriers
COMMANDS = {
    "agent": ["agent", "--layout", MINIFACTORY, "--id", "C1", "--roster", ",".join(ROSTER)],
    "up": ["up", "minifactory", "--couriers", "7"],
    "run": ["run", "minifactory", "--couriers", "7", "--duration", "5"],
    "demo": ["demo", "--couriers", "7"],
    "simulate-fleet": ["simulate-fleet", "grid", "--couriers", "7", "--sim-seconds", "5"],
}
CHOICES = {  # options → the committee and fast paths they mean for ROSTER
    "defaults": ([], default_committee(ROSTER), True, True),
    "size 3": (["--committee-size", "3"], default_committee(ROSTER, 3), True, True),
    "voters K": (["--voters", "3"], default_committee(ROSTER, 3), True, True),
    "explicit": (["--voters", "C2,C4,C6"], ("C2", "C4", "C6"), True, True),
    "all": (["--committee-size", "all"], None, True, True),
    "size 0": (["--committee-size", "0"], None, True, True),
    "slow paths": (["--no-lazy-held", "--no-thrifty"], default_committee(ROSTER), False, False),
}


def parse(argv: list[str]):
    return build_parser(argv).parse_args(argv)


@pytest.mark.parametrize("choice", sorted(CHOICES))
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_derives_the_same_committee(command, choice):
    options, voters, lazy_held, thrifty = CHOICES[choice]
    protocol = protocol_choice(parse([*COMMANDS[command], *options]))
    config = protocol.node_config(ROSTER)
    assert (config.voters, config.lazy_held, config.thrifty) == (voters, lazy_held, thrifty)


def test_the_default_is_five_drawn_from_the_roster_or_everybody():
    assert ProtocolChoice().committee(ROSTER) == default_committee(ROSTER) and len(default_committee(ROSTER)) == 5
    assert ProtocolChoice().committee(courier_ids(5)) is None  # at most 5 couriers: every one votes
    config = ProtocolChoice().node_config(courier_ids(4))
    assert config.voters is None and config.lazy_held and config.thrifty
    assert settings_from(parse(COMMANDS["agent"])).protocol == ProtocolChoice()


@given(st.integers(1, 40), st.integers(1, 9), st.booleans(), st.booleans(), st.randoms(use_true_random=False))
def test_any_roster_order_and_the_launchers_argv_give_the_same_node_config(n, size, lazy_held, thrifty, rng):
    roster = courier_ids(n)
    choice = ProtocolChoice(committee_size=size, lazy_held=lazy_held, thrifty=thrifty)
    shuffled = list(roster)
    rng.shuffle(shuffled)
    assert choice.committee(shuffled) == choice.committee(roster)
    # what a launcher passes (`argv`) parses, in `minifab agent`, to exactly the same node configuration
    argv = ["agent", "--layout", MINIFACTORY, "--id", roster[0], "--roster", ",".join(shuffled),
            *choice.argv(roster)]
    assert protocol_choice(parse(argv)).node_config(shuffled) == choice.node_config(roster)
    assert choice.resolved(roster).node_config(shuffled) == choice.node_config(roster)
    assert ProtocolChoice.from_json(choice.as_json()) == choice


@pytest.mark.parametrize("per_process", [1, 3])
def test_the_launcher_hands_every_process_the_same_committee(tmp_path: Path, per_process: int):
    spec = FleetSpec(layout=Path(MINIFACTORY), couriers=7, workdir=tmp_path, monitor=False, seed=0,
                     per_process=per_process)
    fleet = Fleet(spec)
    try:
        configs = []
        for name, cmd in fleet.commands().items():
            argv = cmd[cmd.index("-m") + 2:]  # after `python -m minifab.agents`
            if argv[0] == "agent":
                assert "--voters" in argv, shlex.join(argv)  # explicit, never left to each process
                settings = [settings_from(parse(argv))]
            else:
                assert argv[0] == "host", name
                settings = list(read_spec(Path(argv[1])).couriers)
            configs += [(s.courier, s.protocol.node_config(s.roster)) for s in settings]
    finally:
        fleet.supervisor.close()
    assert sorted(c for c, _ in configs) == sorted(ROSTER)
    assert {config for _, config in configs} == {ProtocolChoice().node_config(ROSTER)}
    assert configs[0][1].voters == default_committee(ROSTER)


def test_an_explicit_committee_reaches_every_process(tmp_path: Path):
    choice = ProtocolChoice(voters=("C7", "C3", "C5"), lazy_held=False)
    fleet = Fleet(FleetSpec(layout=Path(MINIFACTORY), couriers=7, workdir=tmp_path, monitor=False, seed=0,
                            protocol=choice))
    try:
        settings = [settings_from(parse(cmd[cmd.index("-m") + 2:])) for cmd in fleet.commands().values()]
    finally:
        fleet.supervisor.close()
    assert {s.protocol.node_config(s.roster) for s in settings} == {choice.node_config(ROSTER)}
    assert choice.node_config(ROSTER).voters == ("C7", "C3", "C5") and not choice.node_config(ROSTER).lazy_held


def test_the_host_spec_keeps_the_choice():
    settings = settings_from(parse([*COMMANDS["agent"], "--voters", "C1,C2,C3", "--no-thrifty"]))
    back = settings_from_json(settings_json(settings), "spec")
    assert back.protocol == settings.protocol == ProtocolChoice(voters=("C1", "C2", "C3"), thrifty=False)


@pytest.mark.parametrize("options, message", [
    (["--voters", "C9"], "C9 not in the roster"),
    (["--voters", "0"], "--voters 0"),
    (["--voters", ","], "at least one courier"),
    (["--committee-size", "three"], "--committee-size 'three'"),
])
def test_bad_choices_are_refused_naming_the_option(options, message, capsys):
    with pytest.raises(InputError, match=message):
        settings_from(parse([*COMMANDS["agent"], *options]))
    assert main([*COMMANDS["agent"], *options]) == 2  # one line, nothing started
    assert message.split()[0] in capsys.readouterr().err


def test_voters_and_committee_size_exclude_each_other(capsys):
    with pytest.raises(SystemExit):
        parse([*COMMANDS["agent"], "--voters", "C1", "--committee-size", "3"])
    assert "not allowed with" in capsys.readouterr().err


def test_random_rosters_agree_across_processes():
    """Seven hand-started agents given the same roster in seven orders (no launcher) vote in one committee."""
    rng = random.Random(7)
    seen = set()
    for courier in ROSTER:
        order = list(ROSTER)
        rng.shuffle(order)
        argv = ["agent", "--layout", MINIFACTORY, "--id", courier, "--roster", ",".join(order)]
        settings = settings_from(parse(argv))
        seen.add(settings.protocol.node_config(settings.roster).voters)
    assert seen == {default_committee(ROSTER)}
