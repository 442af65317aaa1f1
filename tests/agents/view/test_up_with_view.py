"""`minifab up grid --couriers 2 --view` as a person runs it: the view's URL is printed and serves the fleet's state,
Ctrl-C prints one summary, the exit status is the audit's verdict, and the temporary run folder keeps only the merged
recording (real agent processes and Zenoh on loopback)."""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration


def lines_of(stream, out: queue.Queue, keep: list[str]) -> None:
    for line in stream:
        keep.append(line)
        out.put(line)
    out.put(None)


def wait_line(lines: queue.Queue, pattern: str, timeout: float) -> re.Match:
    deadline = time.monotonic() + timeout
    while True:
        line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
        assert line is not None, f"the process ended before printing {pattern!r}"
        match = re.search(pattern, line)
        if match:
            return match


def test_up_with_view_then_ctrl_c(tmp_path):
    cmd = [sys.executable, "-m", "minifab", "up", "grid", "--couriers", "2", "--seed", "1", "--view",
           "--view-port", "0", "--realtime", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    err: queue.Queue = queue.Queue()
    out_lines: list[str] = []
    err_lines: list[str] = []
    threading.Thread(target=lines_of, args=(proc.stderr, err, err_lines), daemon=True).start()
    reader = threading.Thread(target=lines_of, args=(proc.stdout, queue.Queue(), out_lines), daemon=True)
    reader.start()
    try:
        url = wait_line(err, r"live view: (http://127\.0\.0\.1:\d+/)", 90).group(1)
        wait_line(err, r"all 2 agents running after \d+\.\d s", 120)  # the launcher's start-up phase line

        deadline = time.monotonic() + 60
        while True:  # the view follows the fleet: both couriers have a pose
            state = json.load(urllib.request.urlopen(url + "api/state", timeout=10))
            if sum(c["x"] is not None for c in state["couriers"].values()) == 2:
                break
            assert time.monotonic() < deadline, state
            time.sleep(0.2)  # polling an HTTP endpoint, not synchronisation
        proc.send_signal(signal.SIGINT)
        assert proc.wait(120) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    reader.join(10)
    out = "".join(out_lines)
    assert out.count("collisions:") == 1, out  # one summary
    assert "removed the run folder's scratch files" in out
    recording = Path(re.search(r"stopped; recording (\S+)", out).group(1))
    assert recording.is_file() and [p.name for p in recording.parent.iterdir()] == ["run.jsonl"]
    assert not any("collisions:" in line for line in err_lines)  # the monitor's own summary is not echoed
    recording.unlink()
    recording.parent.rmdir()
