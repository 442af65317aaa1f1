"""The ≥ 100 Hz state contract (docs/recording-format.md) under an artificially slowed control thread: every state
record lies exactly on the 10 ms grid of the run's clock, no grid instant is missing, and each is the plant's exact
state at that instant (ẍ = u under a zero-order hold)."""

from __future__ import annotations

import random
import threading
import time

import pytest

from minifab.agents.recording import RunClock, State
from minifab.agents.runtime.control_loop import STATE_EVERY, ControlLoop, IdealPlant

DT = 1e-3
GRID = STATE_EVERY * DT


class LateTicks:
    """A test fault: every tick ends 1–6 periods late (seeded), as on a loaded machine."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def delay(self) -> None:
        time.sleep(self.rng.randint(1, 6) * DT)  # load simulation, not synchronisation

    def command(self, u, x, v):
        return u


@pytest.mark.parametrize("seed", [1, 2])
def test_states_keep_the_10ms_grid_when_every_tick_is_late(seed, rt):
    states: list[State] = []
    enough = threading.Event()

    def post(kind, payload):
        if kind == "records":
            states.extend(r for r in payload if isinstance(r, State))
            if len(states) >= 80:
                enough.set()

    x0, v0 = (0.5, 0.4, 0.0), (0.02, -0.01, 0.001)
    plant = IdealPlant(x0, v0)
    loop = ControlLoop(rt.FakeBrain(), plant, RunClock(time.time() - 12.3456).now, post, dt=DT, faults=LateTicks(seed))
    loop.start()
    assert enough.wait(60)
    loop.stop()
    loop.join(5)
    stats = loop.stats
    assert stats.overruns > stats.ticks  # the loop really was late: most periods missed
    assert stats.watchdog_stops > 0
    index = [round(s.t / GRID) for s in states]
    assert all(abs(s.t / GRID - n) < 1e-6 for s, n in zip(states, index, strict=True))  # exactly on the grid
    assert index == list(range(index[0], index[0] + len(index)))  # in order, no gap, no repeat
    first = states[0]
    for s in states:  # the exact state at its instant: the plant coasts at v0 (u = 0 held, the watchdog's Φ_S
        # has no active controller here and commands nothing)
        for i in range(3):
            assert s.v[i] == pytest.approx(v0[i], abs=1e-12)
            assert s.x[i] == pytest.approx(first.x[i] + v0[i] * (s.t - first.t), abs=1e-9)
