"""`--zenoh-config FILE` and `--mode`: the file lies under a command's own settings; nothing listens everywhere."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from minifab.protocol.zenoh_config import SessionSettings, ZenohConfigError, build_config, file_mode, load_zenoh_file


def value(config, key: str):
    return json.loads(config.get_json(key))


def write(tmp_path: Path, text: str, name: str = "z.json5") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def minifab(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "minifab.agents", *args], capture_output=True, text=True,
                          timeout=60, check=False)


def test_without_listen_endpoints_a_session_listens_nowhere_not_on_every_interface():
    for settings in (SessionSettings(), SessionSettings(connect=("tcp/127.0.0.1:7447",)),
                     SessionSettings(mode="client", connect=("tcp/127.0.0.1:7447",))):
        assert value(build_config(settings), "listen/endpoints") == []
    asked = SessionSettings(listen=("tcp/0.0.0.0:7447",))  # asked for explicitly: fine
    assert value(build_config(asked), "listen/endpoints") == ["tcp/0.0.0.0:7447"]


def test_the_file_lies_under_the_commands_own_settings(tmp_path):
    path = write(tmp_path, """{ // a JSON5 file: comments and trailing commas
        connect: { endpoints: ["tcp/10.0.0.9:7447"] },
        listen: { endpoints: ["tcp/10.0.0.5:7447"] },
        scouting: { multicast: { enabled: true } },
        transport: { link: { tx: { lease: 4000 } } },
    }""")
    kept = build_config(SessionSettings(config_file=path))
    assert value(kept, "connect/endpoints") == ["tcp/10.0.0.9:7447"]  # none given: the file's
    assert value(kept, "listen/endpoints") == ["tcp/10.0.0.5:7447"]
    assert value(kept, "transport/link/tx/lease") == 4000  # a key the command does not set: the file's
    assert value(kept, "scouting/multicast/enabled") is False  # the command's scouting wins
    ours = build_config(SessionSettings(listen=("tcp/127.0.0.1:7000",), connect=("tcp/127.0.0.1:7001",),
                                        config_file=path))
    assert value(ours, "listen/endpoints") == ["tcp/127.0.0.1:7000"]
    assert value(ours, "connect/endpoints") == ["tcp/127.0.0.1:7001"]


def test_the_mode_comes_from_the_option_else_the_file_else_peer(tmp_path):
    client = write(tmp_path, '{ mode: "client" }')
    assert file_mode(client) == "client"
    assert file_mode(write(tmp_path, "{}", "empty.json5")) is None
    assert file_mode(None) is None


@pytest.mark.parametrize(("text", "problem"), [
    ('{ mode: "client", bogus: 1 }', "unknown field `bogus`"),
    ('{ mode: "client" ', "1:"),
    ('{ mode: "sideways" }', "unknown variant `sideways`"),
])  # fmt: skip
def test_a_bad_file_is_one_error_naming_the_file_and_the_problem(tmp_path, text, problem):
    path = write(tmp_path, text)
    with pytest.raises(ZenohConfigError) as error:
        load_zenoh_file(path)
    assert str(path) in str(error.value) and problem in str(error.value)
    assert ".rs:" not in str(error.value)


def test_every_session_command_takes_the_options_and_a_bad_file_exits_2(tmp_path):
    from minifab.agents.cli import build_parser
    from minifab.agents.errors import InputError
    from minifab.agents.options import zenoh_options

    for command in ("agent", "protocol-agent", "monitor", "view", "reservations", "release", "up", "run", "demo",
                    "router"):
        sub = build_parser([command])._subparsers._group_actions[0].choices[command]
        options = sub._option_string_actions
        assert "--zenoh-config" in options and ("--mode" in options) == (command != "router"), command
    bad = write(tmp_path, "{ bogus: 1 }")
    missing = tmp_path / "missing.json5"
    calls = [["reservations", "--factory", "f", "--zenoh-config", str(bad)],
             ["release", "--factory", "f", "--courier", "C1", "--force", "--zenoh-config", str(bad)],
             ["router", "--listen", "tcp/127.0.0.1:1", "--zenoh-config", str(bad)],
             ["reservations", "--factory", "f", "--zenoh-config", str(missing)]]
    with ThreadPoolExecutor(2) as pool:  # independent processes: run side by side
        done = list(pool.map(lambda argv: minifab(*argv), calls))
    for argv, answer in zip(calls[:3], done, strict=False):
        assert answer.returncode == 2 and str(bad) in answer.stderr and "bogus" in answer.stderr, (argv, answer)
        assert "Traceback" not in answer.stderr
    assert done[3].returncode == 2 and f"--zenoh-config {missing}: no such file" in done[3].stderr
    argv = ["monitor", "--factory", "f", "--layout", "minifactory", "--mode", "client", "--listen", "tcp/127.0.0.1:1"]
    with pytest.raises(InputError, match="--mode client"):
        zenoh_options(build_parser(argv).parse_args(argv))


def test_the_launchers_pass_the_file_and_the_mode_to_every_process(tmp_path):
    from minifab.agents.cli import build_parser
    from minifab.agents.errors import InputError
    from minifab.agents.options import spec_from
    from minifab.agents.runtime.launcher import Fleet

    path = write(tmp_path, '{ transport: { link: { tx: { lease: 4000 } } } }')
    argv = ["up", "minifactory", "--couriers", "2", "--zenoh-config", str(path), "--workdir", str(tmp_path / "run")]
    args = build_parser(argv).parse_args(argv)
    spec = spec_from(args, seed=0)
    assert spec.zenoh_config == path and spec.mode == "peer"
    fleet = Fleet(spec)
    try:
        for name, cmd in fleet.commands().items():
            assert cmd[cmd.index("--zenoh-config") + 1] == str(path) and cmd[cmd.index("--mode") + 1] == "peer", name
    finally:
        fleet.supervisor.close()
    argv = ["up", "minifactory", "--couriers", "2", "--mode", "client"]
    with pytest.raises(InputError, match="--mode client: clients reach each other only through a router"):
        Fleet(spec_from(build_parser(argv).parse_args(argv), seed=0))  # no file naming the router
    bad = write(tmp_path, "{ bogus: 1 }", "bad.json5")
    argv = ["run", "minifactory", "--couriers", "1", "--duration", "1", "--zenoh-config", str(bad)]
    with pytest.raises(ZenohConfigError, match="bogus"):
        spec_from(build_parser(argv).parse_args(argv), seed=0)
