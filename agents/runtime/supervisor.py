"""Child processes watched from the parent: one supervisor for the launcher's agents and monitor and for the
benchmark's protocol agents.

A `Supervisor` owns a group of `Child` processes and one condition variable. Each child runs with piped stdin and
stdout and its stderr in a log file; a daemon thread reads its stdout: a JSON object line with an ``event`` key is
recorded in `Child.events`, stamped with the child's life (1 for the first spawn, 2 after a restart, ...) under the
supervisor's ``life_key``; any other line goes to ``on_line`` (or, with ``keep_garbage``, is recorded as a
``garbage`` event). When stdout closes, an ``exited`` event is recorded. Every record notifies the condition, so
waits (`Supervisor.wait_until`, `Child.wait_event`) wake on output and end on a timeout, never on a sleep.

Stopping (`Supervisor.stop`): ask every child of a group to stop (SIGTERM by default, or e.g. a ``quit`` line), give
the group one grace period, SIGKILL the stragglers, close their stdin and return the exit codes. `Supervisor.close`
kills what still runs and removes the temporary run folder if the supervisor made one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["CANCEL_CHECK", "EXITED", "KILL_WAIT", "Child", "ChildExited", "Event", "Supervisor", "parse_event"]

Event = dict[str, Any]
#: The event recorded when a child's stdout closes (the process ended or closed it).
EXITED = "exited"
#: Seconds to reap a process after SIGKILL.
KILL_WAIT = 10.0
#: Longest a wait blocks before it re-checks `Supervisor.cancel` (set from any thread, e.g. a signal handler).
CANCEL_CHECK = 0.5

T = TypeVar("T")


class ChildExited(RuntimeError):
    """A wait for a child's line ended because the child's current life exited first."""


def parse_event(line: str) -> Event | None:
    """The event of one stdout line: a JSON object with an ``event`` key, else None."""
    if not line.startswith("{"):
        return None
    try:
        value = json.loads(line)
    except ValueError:
        return None
    return value if isinstance(value, dict) and "event" in value else None


class Child:
    """One supervised child process: its command line, its lives (spawns) and the events read from its stdout."""

    def __init__(self, supervisor: Supervisor, name: str, cmd: Sequence[str], log: Path | None = None, *,
                 log_per_life: bool = False) -> None:
        self.supervisor = supervisor
        self.name = name
        self.cmd = list(cmd)
        self.log = log  # stderr; with log_per_life one file per life, NAME.LIFE.SUFFIX beside it
        self.log_per_life = log_per_life
        self.popen: subprocess.Popen[bytes] | None = None
        self.lives = 0
        self.events: list[Event] = []

    def __repr__(self) -> str:
        return f"Child({self.name!r}, lives={self.lives}, alive={self.alive()})"

    # --- process ------------------------------------------------------------------------------------------
    def log_path(self, life: int | None = None) -> Path | None:
        """The stderr log of ``life`` (default: the current one)."""
        if self.log is None or not self.log_per_life:
            return self.log
        return self.log.with_name(f"{self.log.stem}.{self.lives if life is None else life}{self.log.suffix}")

    def spawn(self) -> Child:
        """Start a new life with the same command line; RuntimeError if it still runs."""
        if self.alive():
            raise RuntimeError(f"{self.name} is still running")
        life = self.lives + 1
        path = self.log_path(life)
        stderr = path.open("wb" if self.log_per_life else "ab") if path is not None else subprocess.DEVNULL
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        try:
            popen = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr,
                                     start_new_session=self.supervisor.new_session, env=env)
        finally:
            if path is not None:
                stderr.close()  # the child holds its own copy
        self.popen, self.lives = popen, life
        threading.Thread(target=self._read, args=(popen, life), daemon=True, name=f"read-{self.name}").start()
        return self

    def _read(self, popen: subprocess.Popen[bytes], life: int) -> None:
        supervisor = self.supervisor
        assert popen.stdout is not None
        with popen.stdout:
            for raw in popen.stdout:
                line = raw.decode(errors="replace").rstrip("\n")
                event = parse_event(line)
                if event is None and supervisor.keep_garbage:
                    event = {"event": "garbage", "line": line}
                if event is not None:
                    event[supervisor.life_key] = life
                    self.record(event)
                elif supervisor.on_line is not None:
                    supervisor.on_line(self.name, line)
        self.record({"event": EXITED, "t": time.monotonic(), supervisor.life_key: life})

    def record(self, event: Event) -> None:
        """Append an event and wake every waiter."""
        with self.supervisor.cond:
            self.events.append(event)
            self.supervisor.cond.notify_all()

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def send(self, line: str) -> None:
        """Write one line to its stdin (OSError if the pipe is gone, RuntimeError if never started)."""
        if self.popen is None or self.popen.stdin is None:
            raise RuntimeError(f"{self.name} was never started")
        self.popen.stdin.write(line.encode() + b"\n")
        self.popen.stdin.flush()

    def try_send(self, line: str) -> bool:
        """`send` if it runs; False if it does not or the pipe is gone."""
        if not self.alive():
            return False
        try:
            self.send(line)
        except (OSError, ValueError):
            return False
        return True

    def terminate(self) -> None:
        """SIGTERM (its clean shutdown)."""
        if self.popen is not None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL and reap: no clean shutdown at all."""
        if self.alive():
            self.popen.kill()
            self.popen.wait(KILL_WAIT)

    def close_stdin(self) -> None:
        if self.popen is not None and self.popen.stdin is not None:
            with contextlib.suppress(OSError, ValueError):
                self.popen.stdin.close()

    def log_tail(self, chars: int = 2000) -> str:
        """The end of the current life's stderr log ('' if none)."""
        path = self.log_path()
        if path is not None:
            with contextlib.suppress(OSError):
                return path.read_text(errors="replace")[-chars:]
        return ""

    # --- events -------------------------------------------------------------------------------------------
    def mark(self) -> int:
        """An index into `events`: pass it as ``since`` to see only later events."""
        with self.supervisor.cond:
            return len(self.events)

    def select(self, predicate: Callable[[Event], bool], since: int = 0) -> list[Event]:
        """The events at index ≥ ``since`` matching ``predicate``, now (no waiting)."""
        with self.supervisor.cond:
            return [e for e in self.events[since:] if predicate(e)]

    def wait_event(self, predicate: Callable[[Event], bool], timeout: float, since: int = 0) -> Event:
        """The first event at index ≥ ``since`` matching ``predicate``; `ChildExited` if the current life exits
        first, TimeoutError after ``timeout`` s."""
        index = since
        key = self.supervisor.life_key

        def scan() -> Event | None:
            nonlocal index
            while index < len(self.events):
                event = self.events[index]
                index += 1
                if predicate(event):
                    return event
                if event.get("event") == EXITED and event.get(key) == self.lives:
                    raise ChildExited(f"{self.name} exited; stderr: {self.log_tail()}")
            return None

        return self.supervisor.wait_until(
            scan, timeout, f"an event of {self.name}",
            describe=lambda: f"{self.name}: no matching event within {timeout} s; last: {self.events[-5:]}")


class Supervisor:
    """A group of `Child` processes sharing one condition variable (see the module docstring).

    ``workdir``: the run folder (created if missing; default: a new temporary folder, removed by `close` unless
    ``keep_temp``). ``new_session``: children run in their own session (Ctrl-C reaches the parent only).
    """

    def __init__(self, *, workdir: Path | str | None = None, temp_prefix: str = "minifab-", keep_temp: bool = False,
                 life_key: str = "life", keep_garbage: bool = False, new_session: bool = False,
                 on_line: Callable[[str, str], None] | None = None) -> None:
        self.cond = threading.Condition()  # reentrant: predicates may call `Child.select`
        self.cancel = threading.Event()  # set (e.g. by Ctrl-C) to abandon every wait
        self.children: dict[str, Child] = {}
        self.life_key = life_key
        self.keep_garbage = keep_garbage
        self.new_session = new_session
        self.on_line = on_line  # (child name, line) for stdout lines that are not events; called on a reader thread
        self._temp: Path | None = None
        if workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=temp_prefix))
            self._temp = None if keep_temp else self.workdir
        else:
            self.workdir = Path(workdir)
            self.workdir.mkdir(parents=True, exist_ok=True)

    def add(self, name: str, cmd: Sequence[str], log: Path | None = None, *, log_per_life: bool = False) -> Child:
        """A new (not yet started) child."""
        if name in self.children:
            raise ValueError(f"a child named {name!r} exists already")
        child = self.children[name] = Child(self, name, cmd, log, log_per_life=log_per_life)
        return child

    def __getitem__(self, name: str) -> Child:
        return self.children[name]

    def wait_until(self, predicate: Callable[[], T], timeout: float, what: str = "condition", *,
                   describe: Callable[[], str] | None = None) -> T:
        """Block until ``predicate()`` is truthy and return it, re-checked whenever a child records an event.
        TimeoutError (message ``describe()``) after ``timeout`` s; InterruptedError once `cancel` is set."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                value = predicate()
                if value:
                    return value
                if self.cancel.is_set():
                    raise InterruptedError(f"stopped while waiting for {what}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(describe() if describe is not None
                                       else f"timed out after {timeout:g} s waiting for {what}")
                self.cond.wait(min(left, CANCEL_CHECK))

    def stop(self, names: Iterable[str] | None = None, grace: float = 15.0,
             ask: Callable[[Child], None] = Child.terminate) -> dict[str, int | None]:
        """Ask the running children of ``names`` (default: all) to stop with ``ask`` (default SIGTERM), give them
        ``grace`` s together, SIGKILL the stragglers, close their stdin; the exit code of every one ever started."""
        group = [self.children[n] for n in (self.children if names is None else names)]
        for child in group:
            if child.alive():
                with contextlib.suppress(OSError, ValueError):
                    ask(child)
        deadline = time.monotonic() + grace
        codes: dict[str, int | None] = {}
        for child in group:
            popen = child.popen
            if popen is None:
                continue
            try:
                popen.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                popen.kill()
                popen.wait(KILL_WAIT)
            child.close_stdin()
            codes[child.name] = popen.returncode
        return codes

    def close(self) -> None:
        """Kill what still runs, close the pipes, remove the temporary run folder (if this supervisor made it)."""
        for child in self.children.values():
            child.kill()
            child.close_stdin()
        if self._temp is not None:
            shutil.rmtree(self._temp, ignore_errors=True)
            self._temp = None
