"""The child-process supervisor shared by the launcher and the protocol benchmark: tiny Python children, waits on
their lines (never sleeps), lives, logs, stopping with a grace period and SIGKILL."""

from __future__ import annotations

import asyncio
import signal
import sys
import threading

import pytest

from minifab.agents.runtime.agent import first_error
from minifab.agents.runtime.supervisor import EXITED, ChildExited, Supervisor, parse_event

#: A child that prints a ready event, a plain line and garbage, echoes every stdin line as an event, ends on 'quit'.
ECHO = """
import json, sys
print(json.dumps({"event": "ready"}), flush=True)
print("hello", flush=True)
print("{not json", flush=True)
print("oops", file=sys.stderr, flush=True)
for line in sys.stdin:
    if line.strip() == "quit":
        sys.exit(3)
    print(json.dumps({"event": "echo", "line": line.strip()}), flush=True)
"""
#: A child that ignores SIGTERM and waits for stdin to close.
STUBBORN = """
import json, signal, sys
signal.signal(signal.SIGTERM, signal.SIG_IGN)
print(json.dumps({"event": "ready"}), flush=True)
sys.stdin.read()
"""


def python(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_parse_event():
    assert parse_event('{"event": "x", "a": 1}') == {"event": "x", "a": 1}
    assert parse_event('{"a": 1}') is None and parse_event("[1]") is None and parse_event("{bad") is None
    assert parse_event("monitor 3 missions") is None


def test_events_lines_lives_and_logs(tmp_path):
    lines: list[tuple[str, str]] = []
    supervisor = Supervisor(workdir=tmp_path, on_line=lambda name, line: lines.append((name, line)))
    child = supervisor.add("a", python(ECHO), tmp_path / "a.stderr", log_per_life=True)
    child.spawn()
    assert child.wait_event(lambda e: e["event"] == "ready", 20) == {"event": "ready", "life": 1}
    mark = child.mark()
    child.send("ping")
    assert child.wait_event(lambda e: e["event"] == "echo", 20, mark)["line"] == "ping"
    with pytest.raises(RuntimeError, match="still running"):
        child.spawn()
    child.send("quit")
    supervisor.wait_until(lambda: child.select(lambda e: e["event"] == EXITED), 20, "a to exit")
    with pytest.raises(ChildExited, match="oops"):  # the current life exited before a matching line
        child.wait_event(lambda e: e["event"] == "never", 20, mark)
    assert ("a", "hello") in lines and ("a", "{not json") in lines
    assert child.popen.wait(20) == 3
    child.spawn()  # a second life: events stamped 2, its own log
    assert child.wait_event(lambda e: e["event"] == "ready", 20, mark)["life"] == 2
    assert child.lives == 2 and (tmp_path / "a.1.stderr").exists() and (tmp_path / "a.2.stderr").exists()
    codes = supervisor.stop(ask=lambda c: c.send("quit"), grace=20)
    assert codes == {"a": 3}
    supervisor.close()
    assert tmp_path.exists()  # a given folder is never removed


def test_garbage_kept_and_timeout(tmp_path):
    supervisor = Supervisor(workdir=tmp_path, life_key="incarnation_of_process", keep_garbage=True)
    child = supervisor.add("g", python(ECHO), tmp_path / "g.log").spawn()
    garbage = child.wait_event(lambda e: e["event"] == "garbage" and e["line"] == "{not json", 20)
    assert garbage["incarnation_of_process"] == 1
    with pytest.raises(TimeoutError, match="no matching event"):
        child.wait_event(lambda e: e["event"] == "never", 0.2)
    supervisor.close()
    assert not child.alive()


def test_stop_kills_a_child_ignoring_sigterm_after_the_grace(tmp_path):
    supervisor = Supervisor()  # its own temporary folder
    workdir = supervisor.workdir
    child = supervisor.add("s", python(STUBBORN), workdir / "s.log").spawn()
    child.wait_event(lambda e: e["event"] == "ready", 20)
    assert supervisor.stop(["s"], grace=0.3) == {"s": -signal.SIGKILL}
    supervisor.close()
    assert not workdir.exists()


def test_cancel_ends_a_wait(tmp_path):
    supervisor = Supervisor(workdir=tmp_path)
    timer = threading.Timer(0.1, supervisor.cancel.set)
    timer.start()
    with pytest.raises(InterruptedError, match="nothing"):
        supervisor.wait_until(lambda: False, 30, "nothing")
    timer.join()


def test_first_error_of_a_task_group():
    async def fail(error: BaseException) -> None:
        raise error

    async def main() -> None:
        async with asyncio.TaskGroup() as group:
            group.create_task(fail(ValueError("boot")))
            await asyncio.Event().wait()  # cancelled by the failing task

    with pytest.raises(BaseExceptionGroup) as caught:
        asyncio.run(main())
    error = first_error(caught.value)
    assert isinstance(error, ValueError) and str(error) == "boot"
