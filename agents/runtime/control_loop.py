"""The agent's 1 kHz control loop: a dedicated thread stepping the simulated plant and the `CourierBrain`.

The loop never waits on the network (issue 6): it owns the brain and the plant, takes the protocol's outputs from a
thread-safe inbox (filled by the asyncio side), and hands the brain's protocol actions and records to the asyncio
side with a non-blocking callback (``post``, normally ``loop.call_soon_threadsafe``). Nothing in a tick blocks.

Timing (docs/agents.md): tick k has the absolute deadline ``start + k·dt`` on ``time.monotonic`` (drift-compensated:
deadlines never accumulate sleep overshoot). The thread sleeps until the deadline, then runs tick k. When it wakes
after the deadline of tick k+1 or later, the ticks in between were missed: the plant kept its last command over them
(a zero-order hold, as a real drive would), and each missed period counts as one **overrun**. The fraction
overruns / periods is what `minifab bench realtime` reports.

State records (docs/recording-format.md): the deadlines are aligned with the run's clock (period boundary j is at
t = j·dt), and the plant is advanced boundary by boundary; at every boundary with j ≡ 0 (mod `STATE_EVERY`) the
loop records the simulated truth there, so states lie exactly on the 10 ms grid with no gap whatever the loop's
lateness: a tick that wakes several periods late records each grid instant it passed (the plant's state at that
instant under the held command or the watchdog's stop, exact for a zero-order hold), before its own records.

Plants (docs/agents.md "Plant"): `PlanarPlant`, the planar-motor model of `minifab.control.plant` (four motors with
skew derating, quantised noisy sensor, observer, optional disturbance pulses) stepped one control period at a time
(`minifab.control.plant_sim.PlantStepper`); the brain then sees the observer's estimate (``plant.x``, ``plant.v``) and
runs controllers certified for that plant on shrunk domains (`minifab.layouts.plant`). `IdealPlant`, ẍ = u of
eq. (1) integrated exactly (the model the layout's own certificates are for), where the estimate is the truth.
Records and the persisted physical state carry the simulated truth (``plant.true_x``, ``plant.true_v``): that is what
the monitor audits against the held areas.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from minifab.agents import recording as rec
from minifab.agents.brain.actions import BrainOutput
from minifab.agents.brain.brain import CourierBrain
from minifab.agents.runtime.pose_store import PhysicalState
from minifab.agents.runtime.thread_cpu import CONTROL_THREAD, name_this_thread
from minifab.control.plant import PlantConfig
from minifab.control.plant_sim import PlantStepper
from minifab.control.stop import StopController

log = logging.getLogger("minifab.agents.runtime.control_loop")

#: Control periods between two state records (1 kHz loop → 100 Hz states): a state is recorded at every instant
#: t = n · STATE_EVERY · dt of the run's clock, whether or not a tick ran then (`ControlLoop` "State records").
STATE_EVERY = 10
#: Missed periods the drive keeps the last command (zero-order hold) before its watchdog brakes (Φ_S). One: Φ_V's
#: feedback −k(ẋ − v̂) held over n periods scales a velocity error by 1 − n·k·dt (k·dt = 0.8 at 1 kHz), so holding
#: n = 3 periods (−1.4) grows the error geometrically while ticks keep coming 3 periods late (harmless on ẍ = u, where
#: a courier at rest has no velocity error; not on the planar plant's sensor-level one). n = 2 gives −0.6; Φ_S runs
#: period by period (K·dt = 0.8).
WATCHDOG_PERIODS = 1
#: Seconds between two overrun records (cumulative counters).
OVERRUN_EVERY = 1.0


class IdealPlant:
    """ẍ = u (eq. 1), exact under a zero-order hold over any number of periods; the sensed state is the truth.

    The interface `ControlLoop` uses (shared with `PlanarPlant`): ``x``, ``v`` (the state the controller sees, lists
    of 3 floats), ``true_x``, ``true_v`` (the simulated truth, for records), ``advance(u, seconds)`` (hold u) and
    ``exact`` (whether the drive may snap a stopped courier's velocity to zero: only when the estimate is the truth).
    """

    exact = True

    def __init__(self, x, v=(0.0, 0.0, 0.0)) -> None:
        self.x = [float(c) for c in x]
        self.v = [float(c) for c in v]

    @property
    def true_x(self) -> list[float]:
        return self.x

    @property
    def true_v(self) -> list[float]:
        return self.v

    def advance(self, u, seconds: float) -> None:
        h = 0.5 * seconds * seconds
        x, v = self.x, self.v
        for i in range(3):
            x[i] += v[i] * seconds + h * u[i]
            v[i] += seconds * u[i]


class PlanarPlant(PlantStepper):
    """The planar-motor plant (`minifab.control.plant`) at the loop's control period: ``x``, ``v`` are the
    observer's estimate from the quantised noisy sensor, ``true_x``, ``true_v`` the simulated truth; ``advance``
    holds the command over whole control periods (the sensor and observer run every period)."""

    def __init__(self, x, v=(0.0, 0.0, 0.0), *, dt: float = 1e-3, config: PlantConfig | None = None,
                 seed: int = 0) -> None:
        super().__init__(config if config is not None else PlantConfig(), dt, x, v, seed)


@dataclass
class LoopStats:
    ticks: int = 0  # control steps run
    periods: int = 0  # periods elapsed (ticks + missed)
    overruns: int = 0  # periods missed
    late_ticks: int = 0  # ticks that started more than one period late
    max_lateness_s: float = 0.0
    max_step_s: float = 0.0
    step_total_s: float = 0.0
    max_plant_s: float = 0.0  # the plant's share of a tick (simulating the drive, sensor and observer)
    plant_total_s: float = 0.0
    max_tick_s: float = 0.0  # plant + brain, one tick
    brain_errors: int = 0
    watchdog_stops: int = 0  # stalls longer than the watchdog: the drive braked (Φ_S) over the missed periods

    def as_dict(self) -> dict[str, Any]:
        return {"ticks": self.ticks, "periods": self.periods, "overruns": self.overruns,
                "overrun_fraction": round(self.overruns / self.periods, 6) if self.periods else 0.0,
                "late_ticks": self.late_ticks, "max_lateness_ms": round(self.max_lateness_s * 1e3, 3),
                "max_step_ms": round(self.max_step_s * 1e3, 3),
                "mean_step_us": round(self.step_total_s / self.ticks * 1e6, 1) if self.ticks else None,
                "max_plant_ms": round(self.max_plant_s * 1e3, 3),
                "mean_plant_us": round(self.plant_total_s / self.ticks * 1e6, 1) if self.ticks else None,
                "max_tick_ms": round(self.max_tick_s * 1e3, 3),
                "mean_tick_us": round((self.step_total_s + self.plant_total_s) / self.ticks * 1e6, 1)
                if self.ticks else None,
                "brain_errors": self.brain_errors, "watchdog_stops": self.watchdog_stops}


def schedule_fifo(priority: int, who: str) -> str:
    """Make the calling thread real-time, SCHED_FIFO at ``priority`` when > 0 (needs CAP_SYS_NICE; else it stays
    SCHED_OTHER, with a warning naming ``who``); its scheduling as reported (``SCHED_FIFO:P`` or ``SCHED_OTHER``)."""
    if priority <= 0:
        return "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as error:
        log.warning("%s: cannot use SCHED_FIFO (%s); running SCHED_OTHER", who, error)
        return "SCHED_OTHER"
    return f"SCHED_FIFO:{priority}"


def next_period(start: float, k: int, dt: float) -> tuple[int, float]:
    """Sleep until period boundary k + 1 (monotonic time ``start + (k + 1)·dt``); the periods elapsed since boundary
    k — normally 1, more means missed periods (overruns) — and the lateness after that deadline (s)."""
    deadline = start + (k + 1) * dt
    now = time.monotonic()
    if deadline > now:
        time.sleep(deadline - now)
        now = time.monotonic()
    return max(1, math.floor((now - start) / dt) - k), now - deadline


class ControlLoop(threading.Thread):
    """Runs ``brain`` over ``plant`` at ``1/dt`` Hz until `stop`.

    ``clock`` gives the run's shared t; ``post(kind, payload)`` hands ("out", `BrainOutput`, `PhysicalState`) and
    ("records", [...]) to the asyncio side without blocking. `inbox` takes ``(item, occupancy)`` from it.
    """

    def __init__(self, brain: CourierBrain, plant: IdealPlant | PlanarPlant, clock: Callable[[], float],
                 post: Callable[[str, Any], None], *, dt: float = 1e-3, first: BrainOutput | None = None,
                 counters: dict[str, int] | None = None, inbox: queue.SimpleQueue | None = None,
                 incarnation: int = 1, realtime: int = 0, faults: Any = None) -> None:
        super().__init__(name=f"control-{brain.id}", daemon=True)
        self.brain = brain
        self.plant = plant
        self.clock = clock
        self.post = post
        self.dt = dt
        self.inbox: queue.SimpleQueue = inbox if inbox is not None else queue.SimpleQueue()
        self.stats = LoopStats()
        self.counters = counters if counters is not None else {"missions_started": 0, "missions_done": 0}
        self.incarnation = incarnation
        self.realtime = realtime
        self.faults = faults  # test-only faults (`runtime.faults.Faults`, ``--test-faults``), or None
        self.scheduling = "SCHED_OTHER"
        self._halt = threading.Event()
        self._first = first
        self._u = (0.0, 0.0, 0.0)
        self._mode = "s"
        self._phase = brain.phase
        self._stoppers: dict[int, StopController] = {}
        self._j = 0  # the plant's state is at period boundary j of the run's clock (t = j·dt)
        self._grid: list[rec.State] = []  # state records of the grid instants passed since the last tick
        self.latest: tuple[PhysicalState, Any] | None = None  # (state, active certificate), swapped every tick
        self.finished = threading.Event()  # set once no thread steps this loop any more (its own or a host's)
        self._last_overrun_record = -math.inf
        self._snapshot()

    def stop(self) -> None:
        self._halt.set()

    @property
    def halted(self) -> bool:
        """Whether `stop` was called."""
        return self._halt.is_set()

    # --- physical state -----------------------------------------------------------------------------------
    def _snapshot(self, t: float | None = None) -> PhysicalState:
        """Publish this tick's state (an immutable value, swapped atomically) for the persister to read."""
        b = self.brain
        x, v = self.plant.true_x, self.plant.true_v
        pose = (x[0], x[1], x[2])
        state = PhysicalState(self.clock() if t is None else t, pose, (v[0], v[1], v[2]), pose, b.area, b.target,
                              b.station, self.counters["missions_started"], self.counters["missions_done"],
                              self.incarnation)
        leg = b.current_leg
        self.latest = (state, leg.certificate if leg is not None else None)
        return state

    def physical_state(self) -> PhysicalState | None:
        """The latest tick's state with the rest pose the drive's safety stop (Φ_S of the active area) reaches
        from it; computed by the caller's thread, never by the control loop."""
        latest = self.latest
        if latest is None:
            return None
        state, certificate = latest
        x, v = state.x, state.v
        if certificate is None or math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) < 1e-9:
            return state
        stopper = self._stoppers.get(id(certificate))
        if stopper is None:
            stopper = self._stoppers[id(certificate)] = StopController.from_certificate(certificate)
        plan = stopper.plan(x, v)
        if plan is None:
            return state
        p = plan.stop_point
        return dataclasses.replace(state, rest=(float(p[0]), float(p[1]), float(p[2])))

    # --- the loop -----------------------------------------------------------------------------------------
    def run(self) -> None:
        name_this_thread(CONTROL_THREAD)  # its CPU apart from the asyncio thread's (`thread_cpu`, bench realtime)
        self.scheduling = schedule_fifo(self.realtime, f"control thread of {self.brain.id}")
        try:
            self._run()
        except Exception:  # never leave the courier without a loop silently
            log.exception("control loop of %s crashed", self.brain.id)
            self.post("crashed", None)
        finally:
            self.finished.set()

    def begin(self, k: int) -> None:
        """Start at period boundary k of the run's clock (t = k·dt): the plant's state is there; hand over the
        brain's first output."""
        self._j = k
        if self._first is not None:
            self._emit(self._first, self.clock())
            self._first = None

    def account(self, elapsed: int, lateness: float) -> None:
        """Count ``elapsed`` periods since the last tick (more than one: missed periods, overruns) and the tick's
        lateness after its deadline."""
        stats = self.stats
        if elapsed > 1:
            stats.overruns += elapsed - 1
            stats.late_ticks += 1
        if lateness > stats.max_lateness_s:
            stats.max_lateness_s = lateness
        stats.periods += elapsed

    def step(self, k: int, plant_spent: float) -> None:
        """The tick at period boundary k, after the plant was advanced there (``plant_spent`` s): the brain, the
        test-only delay, the timing counters and, once a second, an overrun record."""
        mono = time.monotonic
        stepped = mono()
        t = self.clock()
        self._tick(t, k)
        if self.faults is not None:
            self.faults.delay()
        spent = mono() - stepped
        stats = self.stats
        stats.ticks += 1
        stats.step_total_s += spent
        stats.plant_total_s += plant_spent
        if spent > stats.max_step_s:
            stats.max_step_s = spent
        if plant_spent > stats.max_plant_s:
            stats.max_plant_s = plant_spent
        if spent + plant_spent > stats.max_tick_s:
            stats.max_tick_s = spent + plant_spent
        if t - self._last_overrun_record >= OVERRUN_EVERY:
            self._last_overrun_record = t
            self.post("records", [rec.Overrun(t, self.brain.id, stats.overruns, stats.periods)])

    def _run(self) -> None:
        dt = self.dt
        mono = time.monotonic
        # Period boundary j is at run time j·dt, i.e. at monotonic time start + j·dt (the clock is monotonic plus
        # an offset, `recording.RunClock`); k counts boundaries from there, the plant's state is at boundary k.
        now = mono()
        t_now = self.clock()
        start = now - t_now
        k = math.floor(t_now / dt)
        self.begin(k)
        while not self._halt.is_set():
            elapsed, lateness = next_period(start, k, dt)
            self.account(elapsed, lateness)
            began = mono()
            self.advance(elapsed)
            k += elapsed
            self.step(k, mono() - began)

    def advance(self, elapsed: int) -> None:
        """The drive over ``elapsed`` periods since the last tick (`drive`), on this loop's own plant."""
        plant, dt = self.plant, self.dt
        for u, mode in self.drive(elapsed):
            plant.advance(u, dt)
            self.passed(mode)
        self.flush_grid()

    def drive(self, elapsed: int) -> Iterator[tuple[Any, str | int]]:
        """The command of each of the ``elapsed`` periods since the last tick, with the mode a state record shows:
        the last command held (ZOH) for up to 1 + `WATCHDOG_PERIODS` periods, then the watchdog's safety stop over
        the rest. The caller advances the plant one period after each command, then calls `passed`."""
        hold = 1 + WATCHDOG_PERIODS
        for _ in range(min(elapsed, hold)):
            yield self._u, self._mode
        if elapsed > hold:
            yield from self._stop_commands(elapsed - hold)

    @property
    def held(self) -> tuple[Any, str | int]:
        """The command the drive holds now (the last tick's) and the mode a state record shows for it: what
        `drive` yields for the first 1 + `WATCHDOG_PERIODS` periods."""
        return self._u, self._mode

    def passed(self, mode: str | int) -> None:
        """The plant reached the next period boundary: at a state-grid boundary, queue the simulated truth there
        (what the monitor audits) as a state record showing ``mode``."""
        self._j += 1
        if self._j % STATE_EVERY == 0:
            plant = self.plant
            self._grid.append(self.brain.state_record(round(self._j * self.dt, 9), plant.true_x, plant.true_v,
                                                      mode))

    def flush_grid(self) -> None:
        """Hand over the state records of the grid instants passed, before the tick's own records (t order)."""
        if self._grid:
            self.post("records", self._grid)
            self._grid = []

    def _drive_stop(self, periods: int) -> None:
        """The watchdog's safety stop (`_stop_commands`) over ``periods`` periods on this loop's own plant."""
        plant, dt = self.plant, self.dt
        for u, mode in self._stop_commands(periods):
            plant.advance(u, dt)
            self.passed(mode)

    def _stop_commands(self, periods: int) -> Iterator[tuple[Any, str]]:
        """The drive's watchdog: no new command for `WATCHDOG_PERIODS` periods, so it runs the safety stop Φ_S of
        the active area (a stop inside that area's domain, `minifab.control.stop`) over the missed periods, period
        by period on the sensed state. Only on an exact plant (the estimate is the truth) does it snap a stopped
        courier's velocity to zero and hold; on the planar plant it keeps commanding the stop (noise-level u)."""
        self.stats.watchdog_stops += 1
        self._u = (0.0, 0.0, 0.0)  # after the stall the next tick's brain commands afresh
        brain = self.brain
        leg = brain.current_leg
        # The active controller's area: the leg's while travelling; while dwelling (or idle at a goal) the brain's
        # controller still holds the last goal (its feedback must not be held over a long stall either).
        certificate = leg.certificate if leg is not None else getattr(brain.controller, "certificate", None)
        plant = self.plant
        zero = (0.0, 0.0, 0.0)
        if certificate is None:  # no active controller: nothing commanded
            for _ in range(periods):
                yield zero, "s"
            return
        stopper = self._stoppers.get(id(certificate))
        if stopper is None:
            stopper = self._stoppers[id(certificate)] = StopController.from_certificate(certificate)
        plan = stopper.plan(tuple(plant.x), tuple(plant.v))
        for done in range(periods):
            v = plant.v
            if plan is None or (plant.exact and abs(v[0]) + abs(v[1]) + abs(v[2]) < 1e-7):
                if plan is not None:
                    plant.v = [0.0, 0.0, 0.0]
                for _ in range(periods - done):
                    yield zero, "s"
                return
            yield stopper.command(plan, v), "s"

    def _tick(self, t: float, k: int) -> None:
        brain = self.brain
        x, v = self.plant.x, self.plant.v
        out = BrainOutput()
        while True:
            try:
                item, occupancy = self.inbox.get_nowait()
            except queue.Empty:
                break
            try:
                out.extend(brain.on_protocol(t, item, occupancy))
            except Exception:
                stats = self.stats
                stats.brain_errors += 1
                log.exception("brain of %s failed on %r", brain.id, item)
        try:
            out.extend(brain.step(t, x, v))
            command = out.command
        except Exception:
            self.stats.brain_errors += 1
            log.exception("brain step of %s failed; the active controller keeps the courier in its area", brain.id)
            command = None
            if brain.controller is not None:
                try:
                    control = brain.controller.step(x, v)
                    self._u, self._mode = control.u, control.mode
                except Exception:
                    self._u, self._mode = (0.0, 0.0, 0.0), "s"
        if command is not None:
            self._u, self._mode = command.u, command.mode
        if self.faults is not None:
            self._u = self.faults.command(self._u, self.plant.x, self.plant.v)
        if out.actions or out.records:
            self._emit(out, t)
        else:
            self._snapshot(t)
        if brain.phase != self._phase:
            self._phase = brain.phase
            self.post("phase", brain.phase)

    def _emit(self, out: BrainOutput, t: float) -> None:
        for record in out.records:
            if isinstance(record, rec.Mission) and record.event == "done":
                self.counters["missions_done"] += 1
        state = self._snapshot(t)
        self.post("out", (out, state))
