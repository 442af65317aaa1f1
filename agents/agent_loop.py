"""The agent's 1 kHz control loop: a dedicated thread stepping the simulated plant and the `CourierBrain`.

The loop never waits on the network (issue 6): it owns the brain and the plant, takes the protocol's outputs from a
thread-safe inbox (filled by the asyncio side), and hands the brain's protocol actions and records to the asyncio
side with a non-blocking callback (``post``, normally ``loop.call_soon_threadsafe``). Nothing in a tick blocks.

Timing (docs/agents.md): tick k has the absolute deadline ``start + k·dt`` on ``time.monotonic`` (drift-compensated:
deadlines never accumulate sleep overshoot). The thread sleeps until the deadline, then runs tick k. When it wakes
after the deadline of tick k+1 or later, the ticks in between were missed: the plant kept its last command over them
(a zero-order hold, as a real drive would), and each missed period counts as one **overrun**. The fraction
overruns / periods is what `minifab bench realtime` reports.

Plant: the ideal planar motor of eq. (1), ẍ = u, integrated exactly under a zero-order hold (the model the layout's
controllers are certified for). `minifab.control.plant`'s planar-motor model (skew derating, quantised sensor,
observer, disturbances) needs controllers certified on shrunk domains (`certify_for_plant`), which the layouts do not
carry yet, so the agent does not use it (docs/agents.md "Plant").
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from minifab.agents import recording as rec
from minifab.agents.agent_state import PhysicalState
from minifab.agents.courier import BrainOutput, CourierBrain
from minifab.control.stop import StopController

log = logging.getLogger("minifab.agents.agent_loop")

#: Control periods between two state records (1 kHz loop → 100 Hz states).
STATE_EVERY = 10
#: Missed periods the drive keeps the last command (zero-order hold) before its watchdog brakes (Φ_S).
WATCHDOG_PERIODS = 2
#: Seconds between two overrun records (cumulative counters).
OVERRUN_EVERY = 1.0


class IdealPlant:
    """ẍ = u (eq. 1), exact under a zero-order hold over any number of periods."""

    def __init__(self, x, v=(0.0, 0.0, 0.0)) -> None:
        self.x = [float(c) for c in x]
        self.v = [float(c) for c in v]

    def advance(self, u, seconds: float) -> None:
        h = 0.5 * seconds * seconds
        x, v = self.x, self.v
        for i in range(3):
            x[i] += v[i] * seconds + h * u[i]
            v[i] += seconds * u[i]


@dataclass
class LoopStats:
    ticks: int = 0  # control steps run
    periods: int = 0  # periods elapsed (ticks + missed)
    overruns: int = 0  # periods missed
    late_ticks: int = 0  # ticks that started more than one period late
    max_lateness_s: float = 0.0
    max_step_s: float = 0.0
    step_total_s: float = 0.0
    brain_errors: int = 0
    watchdog_stops: int = 0  # stalls longer than the watchdog: the drive braked (Φ_S) over the missed periods

    def as_dict(self) -> dict[str, Any]:
        return {"ticks": self.ticks, "periods": self.periods, "overruns": self.overruns,
                "overrun_fraction": round(self.overruns / self.periods, 6) if self.periods else 0.0,
                "late_ticks": self.late_ticks, "max_lateness_ms": round(self.max_lateness_s * 1e3, 3),
                "max_step_ms": round(self.max_step_s * 1e3, 3),
                "mean_step_us": round(self.step_total_s / self.ticks * 1e6, 1) if self.ticks else None,
                "brain_errors": self.brain_errors, "watchdog_stops": self.watchdog_stops}


class ControlLoop(threading.Thread):
    """Runs ``brain`` over ``plant`` at ``1/dt`` Hz until `stop`.

    ``clock`` gives the run's shared t; ``post(kind, payload)`` hands ("out", `BrainOutput`, `PhysicalState`) and
    ("records", [...]) to the asyncio side without blocking. `inbox` takes ``(item, occupancy)`` from it.
    """

    def __init__(self, brain: CourierBrain, plant: IdealPlant, clock: Callable[[], float],
                 post: Callable[[str, Any], None], *, dt: float = 1e-3, first: BrainOutput | None = None,
                 counters: dict[str, int] | None = None, inbox: queue.SimpleQueue | None = None,
                 incarnation: int = 1, realtime: int = 0) -> None:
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
        self.scheduling = "SCHED_OTHER"
        self._halt = threading.Event()
        self._first = first
        self._u = (0.0, 0.0, 0.0)
        self._mode = "s"
        self._phase = brain.phase
        self._stoppers: dict[int, StopController] = {}
        self.latest: tuple[PhysicalState, Any] | None = None  # (state, active certificate), swapped every tick
        self._snapshot()

    def stop(self) -> None:
        self._halt.set()

    # --- physical state -----------------------------------------------------------------------------------
    def _snapshot(self, t: float | None = None) -> PhysicalState:
        """Publish this tick's state (an immutable value, swapped atomically) for the persister to read."""
        b = self.brain
        x, v = self.plant.x, self.plant.v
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
        if self.realtime > 0:
            try:  # a real-time control thread: SCHED_FIFO (needs CAP_SYS_NICE; else stays SCHED_OTHER)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime))
                self.scheduling = f"SCHED_FIFO:{self.realtime}"
            except (OSError, AttributeError) as error:
                log.warning("control thread of %s: cannot use SCHED_FIFO (%s); running SCHED_OTHER", self.brain.id,
                            error)
        try:
            self._run()
        except Exception:  # never leave the courier without a loop silently
            log.exception("control loop of %s crashed", self.brain.id)
            self.post("crashed", None)

    def _run(self) -> None:
        dt = self.dt
        mono = time.monotonic
        start = mono()
        k = 0
        last_overrun_record = -math.inf
        stats = self.stats
        if self._first is not None:
            self._emit(self._first, self.clock())
            self._first = None
        while not self._halt.is_set():
            deadline = start + (k + 1) * dt
            now = mono()
            if deadline > now:
                time.sleep(deadline - now)
                now = mono()
            # Periods elapsed since tick k: normally 1; more means missed periods (overruns).
            elapsed = int((now - start) / dt) - k
            if elapsed < 1:
                elapsed = 1
            lateness = now - deadline
            if elapsed > 1:
                stats.overruns += elapsed - 1
                stats.late_ticks += 1
            if lateness > stats.max_lateness_s:
                stats.max_lateness_s = lateness
            stats.periods += elapsed
            if elapsed > 1 + WATCHDOG_PERIODS:
                self.plant.advance(self._u, (1 + WATCHDOG_PERIODS) * dt)
                self._drive_stop(elapsed - 1 - WATCHDOG_PERIODS)
            else:
                self.plant.advance(self._u, elapsed * dt)
            k += elapsed
            began = mono()
            t = self.clock()
            self._tick(t, k)
            spent = mono() - began
            stats.ticks += 1
            stats.step_total_s += spent
            if spent > stats.max_step_s:
                stats.max_step_s = spent
            if t - last_overrun_record >= OVERRUN_EVERY:
                last_overrun_record = t
                self.post("records", [rec.Overrun(t, self.brain.id, stats.overruns, stats.periods)])

    def _drive_stop(self, periods: int) -> None:
        """The drive's watchdog: no new command for `WATCHDOG_PERIODS` periods, so it runs the safety stop Φ_S of
        the active area (a stop inside that area's domain, `minifab.control.stop`) over the missed periods."""
        self.stats.watchdog_stops += 1
        leg = self.brain.current_leg
        plant, dt = self.plant, self.dt
        if leg is None:  # no active controller: the command is already zero
            plant.advance(self._u, periods * dt)
            return
        stopper = self._stoppers.get(id(leg.certificate))
        if stopper is None:
            stopper = self._stoppers[id(leg.certificate)] = StopController.from_certificate(leg.certificate)
        plan = stopper.plan(tuple(plant.x), tuple(plant.v))
        for done in range(periods):
            v = plant.v
            if plan is None or abs(v[0]) + abs(v[1]) + abs(v[2]) < 1e-7:
                if plan is not None:
                    plant.v = [0.0, 0.0, 0.0]
                plant.advance((0.0, 0.0, 0.0), (periods - done) * dt)
                break
            plant.advance(stopper.command(plan, v), dt)
        self._u = (0.0, 0.0, 0.0)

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
        if out.actions or out.records:
            self._emit(out, t)
        else:
            self._snapshot(t)
        if brain.phase != self._phase:
            self._phase = brain.phase
            self.post("phase", brain.phase)
        if k % STATE_EVERY == 0:
            self.post("records", [brain.state_record(t, x, v, self._mode)])

    def _emit(self, out: BrainOutput, t: float) -> None:
        for record in out.records:
            if isinstance(record, rec.Mission) and record.event == "done":
                self.counters["missions_done"] += 1
        state = self._snapshot(t)
        self.post("out", (out, state))
