"""Where a process's CPU goes, thread by thread (Linux ``/proc``): for the real-time budget of a period.

`name_this_thread` gives the calling thread an OS-visible name (``prctl(PR_SET_NAME)``; 15 bytes), so the control
threads (``mf-control``) can be told apart from the asyncio thread (the process's main thread: protocol node, Zenoh
callbacks handed over, store commits, brains' outputs) and Zenoh's own runtime threads (named by Zenoh). `sample`
reads every thread's user + system CPU time; `breakdown` groups the difference of two samples by role. Elsewhere
than Linux both are empty: the breakdown is then simply absent.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from collections.abc import Iterable
from pathlib import Path

__all__ = ["CONTROL_THREAD", "ROLES", "breakdown", "name_this_thread", "sample"]

#: The OS name of every control thread (a lone agent's `ControlLoop`, a host's `HostedControl`).
CONTROL_THREAD = "mf-control"
#: The roles of `breakdown`, in report order.
ROLES = ("control", "asyncio", "zenoh")
_PR_SET_NAME = 15
_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def name_this_thread(name: str) -> bool:
    """Name the calling OS thread (best effort; False where it cannot)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return libc.prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def sample(pids: Iterable[int]) -> dict[tuple[int, int], tuple[str, float]]:
    """``{(pid, tid): (thread name, CPU seconds so far)}`` of every thread of ``pids`` (gone ones are skipped)."""
    out: dict[tuple[int, int], tuple[str, float]] = {}
    for pid in pids:
        try:
            tasks = list(Path(f"/proc/{pid}/task").iterdir())
        except OSError:
            continue
        for task in tasks:
            try:
                text = (task / "stat").read_text()
            except OSError:
                continue
            name = text[text.index("(") + 1 : text.rindex(")")]
            fields = text[text.rindex(")") + 2 :].split()
            out[(pid, int(task.name))] = (name, (int(fields[11]) + int(fields[12])) / _TICKS)  # utime, stime
    return out


def role(pid: int, tid: int, name: str) -> str:
    """``control`` (a named control thread), ``asyncio`` (the main thread) or ``zenoh`` (every other thread: the
    Zenoh runtime's, and any helper a library starts)."""
    if name == CONTROL_THREAD:
        return "control"
    return "asyncio" if tid == pid else "zenoh"


def breakdown(before: dict, after: dict) -> dict[str, float]:
    """CPU seconds per role between two `sample`s (threads that started in between count from zero)."""
    spent = dict.fromkeys(ROLES, 0.0)
    for key, (name, cpu) in after.items():
        spent[role(key[0], key[1], name)] += cpu - (before[key][1] if key in before else 0.0)
    return spent
