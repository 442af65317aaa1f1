"""Shared test configuration: deterministic hypothesis runs; pytester for the plugin's tests (tests/testing); the
`agent_lines` helper of the real-process `minifab agent` tests; `small_tmpfs` and `fill_disk` for the disk-full
tests."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

pytest_plugins = ("pytester",)

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, max_examples=200)
settings.load_profile(os.environ.get("MINIFAB_HYPOTHESIS_PROFILE", "ci"))



_OWN_CACHE: list[str] = []


def pytest_configure(config) -> None:
    """The suite's certification cache (`minifab.layouts.cache`) is a fresh temporary folder shared by every test and
    agent process of the run (removed at the end), never the user's ``~/.cache/minifab``."""
    if "MINIFAB_CACHE_DIR" not in os.environ:
        import tempfile

        _OWN_CACHE.append(tempfile.mkdtemp(prefix="minifab-test-cache-"))
        os.environ["MINIFAB_CACHE_DIR"] = _OWN_CACHE[0]


def pytest_unconfigure(config) -> None:
    import shutil

    for folder in _OWN_CACHE:
        shutil.rmtree(folder, ignore_errors=True)


class AgentLines:
    """One `minifab agent` process: its JSON stdout lines collected by a thread, waited on with a condition."""

    def __init__(self, cmd: list[str], stderr: Path) -> None:
        self.stderr_path = stderr
        self.popen = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=stderr.open("wb"), text=True)
        self.lines: list[dict] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for raw in self.popen.stdout:
            with self.cond:
                if raw.startswith("{"):
                    self.lines.append(json.loads(raw))
                self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def wait(self, event: str, timeout: float = 60.0) -> dict:
        """The first ``event`` line (waiting for it, or for the process to exit, at most ``timeout`` s)."""
        with self.cond:
            found = self.cond.wait_for(
                lambda: any(e["event"] == event for e in self.lines) or self.popen.poll() is not None, timeout)
            matches = [e for e in self.lines if e["event"] == event]
            seen = [e["event"] for e in self.lines][-12:]
        who = self.popen.args[self.popen.args.index("--id") + 1] if "--id" in self.popen.args else "?"
        assert found and matches, (f"{who}: no {event!r} line after {timeout:g} s (exit {self.popen.poll()}; lines so "
                                   f"far {seen}): {self.stderr()[-2000:]}")
        return matches[0]

    def send(self, line: str) -> None:
        """One line on the agent's stdin (e.g. ``go``)."""
        assert self.popen.stdin is not None
        self.popen.stdin.write(line + "\n")
        self.popen.stdin.flush()

    def stop(self) -> int:
        """EOF on stdin (``--stop-on-eof``): a clean stop; the exit status."""
        if self.popen.poll() is None and self.popen.stdin and not self.popen.stdin.closed:
            self.popen.stdin.close()
        return self.popen.wait(30)

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")


@pytest.fixture(scope="session")
def agent_lines() -> type[AgentLines]:
    """`AgentLines`, for the test modules (which cannot import this conftest)."""
    return AgentLines


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 1 MiB tmpfs (needs root and mount); skipped where it cannot be mounted."""
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1M", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(folder: Path) -> None:
    """Write zeros into ``folder/filler`` until its file system is full (large, then small writes)."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        for size in (65536, 512):
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * size)
    finally:
        os.close(fd)


@pytest.fixture
def fill_disk():
    """``fill_disk(folder)``: fill the file system holding ``folder`` (e.g. `small_tmpfs`)."""
    return _fill
