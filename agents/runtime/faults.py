"""Test-only faults of one courier agent (`minifab agent --test-faults`, docs/testing.md): a broken drive that carries
the courier out of the areas it holds, a slow control loop, and a crash of the control loop.

Faults are reachable only from the process that started the agent: with ``--test-faults`` the agent reads lines
``fault ...`` from its stdin (the launcher's pipe); there is no Zenoh key for them, so nothing on the network can
inject one. Without the flag such lines are ignored (and logged). The lines:

* ``fault drive-out DX DY DISTANCE`` — from now on the drive ignores the controller and follows a saturated PD law to
  the point DISTANCE metres along the direction (DX, DY) from where the courier is, and holds it there: a courier
  leaving its held areas, which the monitor must report as an area violation;
* ``fault slow MS`` — every control tick takes MS milliseconds longer (the drive watchdog brakes over the missed
  periods, as on an overloaded machine); ``fault slow 0`` ends it;
* ``fault crash`` — the next control tick raises outside the brain's guard: the courier's control loop stops and its
  agent ends (in an agent host, that courier alone: `runtime.host`);
* ``fault clear`` — the drive and slow faults end (after a drive-out the brain takes over again from wherever the
  courier is).

`Faults` is written by the asyncio thread (`Faults.apply`) and read by the control thread (`Faults.delay`,
`Faults.command`): each fault is one attribute holding an immutable value, swapped atomically.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from minifab.agents.errors import InputError

__all__ = ["DRIVE_ACCEL", "DRIVE_GAIN", "DriveOut", "Faults", "parse_fault"]

#: Largest acceleration (m/s², rad/s²) of the broken drive.
DRIVE_ACCEL = 1.0
#: Gain of the broken drive's PD law (u = k²·e − 2k·ẋ, critically damped).
DRIVE_GAIN = 3.0


@dataclass(frozen=True)
class DriveOut:
    """The broken drive: DISTANCE metres along the unit direction (dx, dy) from where the courier is when it
    starts."""

    dx: float
    dy: float
    distance: float


def parse_fault(line: str) -> tuple[str, Any]:
    """``fault ...`` (without the word ``fault``) → (kind, value); InputError naming the line and the rule."""
    words = line.split()
    kind, args = (words[0], words[1:]) if words else ("", [])
    try:
        numbers = [float(a) for a in args]
    except ValueError:
        numbers = None
    if numbers is not None and not all(math.isfinite(n) for n in numbers):
        numbers = None
    if kind == "drive-out" and numbers is not None and len(numbers) == 3:
        dx, dy, distance = numbers
        norm = math.hypot(dx, dy)
        if norm > 0 and distance > 0:
            return kind, DriveOut(dx / norm, dy / norm, distance)
    elif kind == "slow" and numbers is not None and len(numbers) == 1 and 0 <= numbers[0] <= 1000:
        return kind, numbers[0] / 1000.0
    elif kind in ("clear", "crash") and not args:
        return kind, None
    raise InputError(f"stdin line 'fault {line}': expected 'fault drive-out DX DY DISTANCE' (a non-zero direction, "
                     "DISTANCE > 0 m), 'fault slow MS' (0-1000 ms), 'fault crash' or 'fault clear'")


class Faults:
    """The faults in force in one agent (see the module docstring)."""

    def __init__(self) -> None:
        self.slow_s = 0.0
        self.drive: DriveOut | None = None
        self.crash = False
        self._target: tuple[float, float, float] | None = None  # control thread only

    def apply(self, line: str) -> dict[str, Any]:
        """One ``fault ...`` line (without ``fault``); what is in force now, for the agent's ``fault`` event."""
        kind, value = parse_fault(line)
        if kind == "drive-out":
            self._target = None
            self.drive = value
        elif kind == "slow":
            self.slow_s = value
        elif kind == "crash":
            self.crash = True
        else:
            self.drive, self.slow_s = None, 0.0
        return {"kind": kind, "slow_ms": round(self.slow_s * 1000.0, 3), "drive_out": self.drive is not None}

    def delay(self) -> None:
        """Control thread, every tick: the slow-loop fault (a deliberately late tick, not synchronisation)."""
        slow = self.slow_s
        if slow > 0:
            time.sleep(slow)

    def command(self, u: tuple[float, float, float], x, v) -> tuple[float, float, float]:
        """Control thread, every tick: the drive's command — the controller's ``u``, or the broken drive's."""
        if self.crash:
            raise RuntimeError("test-only fault: the control loop crashes")
        drive = self.drive
        if drive is None:
            self._target = None
            return u
        target = self._target
        if target is None:
            target = self._target = (x[0] + drive.dx * drive.distance, x[1] + drive.dy * drive.distance, x[2])
        k = DRIVE_GAIN
        return tuple(max(-DRIVE_ACCEL, min(DRIVE_ACCEL, k * k * (target[i] - x[i]) - 2.0 * k * v[i]))
                     for i in range(3))
