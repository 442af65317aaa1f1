"""One control thread for the couriers of an agent host (`runtime.host`): every period it steps all their loops.

Each hosted courier keeps its own `control_loop.ControlLoop` — its brain, its plant, its counters, its inbox and its
hand-offs to its own agent, exactly as a lone agent's — but no thread of its own: `HostedControl` runs the period
grid of the run's clock (the same absolute deadlines ``start + k·dt`` as `ControlLoop`) and, in each period, for
every hosted loop in turn: counts the elapsed periods (`ControlLoop.account`), drives the plant over them
(`ControlLoop.drive`: the held command, then the watchdog's stop), records the state grid, then runs the tick
(`ControlLoop.step`). With the planar plant and at least `BATCH_FROM` couriers their plants are the rows of one
`minifab.control.plant_batch.BatchPlantStepper`, so the drive of all of them is one numpy step per period instead of
one Python plant per courier (the same values bit for bit); while no courier's watchdog stops it (the usual case),
the drive holds every loop's last command without per-loop generators (`_hold`). A long stall is caught up in slices
of at most `MAX_CATCHUP` periods, each followed by the brains' ticks. The thread runs ``SCHED_FIFO`` (``realtime``)
while it has loops to step and normal scheduling while idle.

Isolation: a loop whose drive or tick raises (an error that escaped the brain's own guard, a failing hand-off) is
dropped alone: it posts ``crashed`` to its agent, which stops that courier; the other loops keep their periods. A
loop whose agent stops (`ControlLoop.stop`) is dropped at the next period; `ControlLoop.finished` tells the agent
it is no longer stepped. A slow tick of one courier (the test-only slow-loop fault) delays every courier of the
host: they share the thread, and the lateness and overruns count for each of them, as they happened.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable

import numpy as np

from minifab.agents.runtime.control_loop import (
    WATCHDOG_PERIODS,
    ControlLoop,
    PlanarPlant,
    next_period,
    schedule_fifo,
)
from minifab.agents.runtime.thread_cpu import CONTROL_THREAD, name_this_thread
from minifab.control.plant import PlantConfig
from minifab.control.plant_batch import BatchPlantStepper, PlantRow

__all__ = ["BATCH_FROM", "IDLE_WAIT", "MAX_CATCHUP", "HostedControl"]

log = logging.getLogger("minifab.agents.runtime.hosted_control")

#: Seconds the thread waits for a first loop (or a stop) when it has none to step.
IDLE_WAIT = 0.5
#: Most periods one pass of the thread drives before it ticks the brains and takes stopped loops out: an overloaded
#: host catches up a long stall in bounded slices (the drive of a missed period costs CPU too, the watchdog's stop
#: most), instead of in one pass longer than the stall.
MAX_CATCHUP = 50
#: Hosts of at least this many planar couriers batch their plants (a numpy step costs a fixed ~60–120 µs a period,
#: a scalar `PlantStepper` period ~17–22 µs: docs/performance.md); smaller hosts step each plant by itself. Both
#: compute the same values bit for bit.
BATCH_FROM = 6


class HostedControl(threading.Thread):
    """The control thread of an agent host: `attach` loops (their plants made by `planar_plant`), `stop` at the end.

    ``clock`` is the run's shared t (every hosted courier has the same ``--t0``); ``dt`` the control period of all;
    ``realtime`` the SCHED_FIFO priority of this thread (0: normal scheduling).
    """

    def __init__(self, clock: Callable[[], float], *, dt: float = 1e-3, realtime: int = 0,
                 batched: bool = True) -> None:
        super().__init__(name="control-host", daemon=True)
        self.batched = batched  # planar plants as rows of one `BatchPlantStepper` (else one `PlantStepper` each)
        self.clock = clock
        self.dt = dt
        self.realtime = realtime
        self.scheduling = "SCHED_OTHER"
        self.lock = threading.Lock()  # the batch and the set of loops change under it (agent threads, this thread)
        self.batch: BatchPlantStepper | None = None
        self._loops: list[ControlLoop] = []  # stepped, ordered by their plant's batch row
        self._pending: list[ControlLoop] = []  # attached, not yet started (`ControlLoop.begin` runs here)
        self._halt = threading.Event()
        self._wake = threading.Event()
        self.periods = 0  # periods of the host's grid while it had loops
        self.busy_s = 0.0  # seconds spent stepping loops
        self.plant_s = 0.0  # of which driving the plants
        self.cpu_s = 0.0  # this thread's CPU time while stepping (the rest of busy_s: waiting for the GIL or a core)
        self.plant_cpu_s = 0.0

    # --- membership (any thread) --------------------------------------------------------------------------
    def planar_plant(self, config: PlantConfig, x0, seed: int) -> PlantRow | PlanarPlant:
        """A planar plant at rest at x0 for one hosted courier: a new row of the host's batch (one plant config and
        control period per host), or its own stepper if the host does not batch."""
        if not self.batched:
            return PlanarPlant(x0, dt=self.dt, config=config, seed=seed)
        with self.lock:
            if self.batch is None:
                self.batch = BatchPlantStepper(config, self.dt)
            elif self.batch.config != config:
                raise ValueError("every courier of one host must simulate the same planar plant")
            return self.batch.add(x0, seed=seed)

    def attach(self, loop: ControlLoop) -> None:
        """Step ``loop`` from the next period on (instead of `ControlLoop.start`)."""
        if loop.dt != self.dt:
            raise ValueError(f"control period {loop.dt} of {loop.brain.id}: the host runs {self.dt}")
        loop.scheduling = self.scheduling
        with self.lock:
            self._pending.append(loop)
        self._wake.set()

    def release(self, row: PlantRow) -> None:
        """Drop a plant row whose loop never started (its courier stopped before)."""
        with self.lock:
            if self.batch is not None:
                self.batch.remove(row)

    def stop(self) -> None:
        """End the thread after the current period (or within `IDLE_WAIT` when it has no loop: it is not woken, so
        the stopping thread never hands the CPU to a real-time thread); every loop still attached is marked
        finished."""
        self._halt.set()

    # --- the thread ---------------------------------------------------------------------------------------
    def _realtime(self, on: bool) -> None:
        """SCHED_FIFO at `realtime` while the thread has loops to step, normal scheduling while it idles."""
        if self.realtime <= 0 or on == (self.scheduling != "SCHED_OTHER"):
            return
        if on:
            self.scheduling = schedule_fifo(self.realtime, "host control thread")
            if self.scheduling == "SCHED_OTHER":
                self.realtime = 0  # refused (said once): never asked again
            return
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            self.scheduling = "SCHED_OTHER"
        except (OSError, AttributeError) as error:
            log.warning("host control thread: cannot use SCHED_FIFO (%s); running SCHED_OTHER", error)
            self.realtime = 0

    def run(self) -> None:
        name_this_thread(CONTROL_THREAD)  # its CPU apart from the asyncio thread's (`thread_cpu`, bench realtime)
        try:
            self._run()
        finally:
            with self.lock:
                loops, self._loops = self._loops + self._pending, []
                self._pending = []
            for loop in loops:
                loop.finished.set()

    def _membership(self, k: int) -> None:
        """Start the pending loops at boundary k, drop the stopped ones (and their plant rows)."""
        with self.lock:
            pending, self._pending = self._pending, []
            kept = []
            for loop in self._loops:
                if loop.halted:
                    self._drop(loop)
                else:
                    kept.append(loop)
            if pending:
                self._realtime(True)  # the loops show the scheduling they get
            for loop in pending:
                if loop.halted:
                    self._drop(loop)
                    continue
                loop.scheduling = self.scheduling
                try:
                    loop.begin(k)
                except Exception:
                    log.exception("control loop of %s could not start", loop.brain.id)
                    loop.post("crashed", None)
                    self._drop(loop)
                    continue
                kept.append(loop)
            kept.sort(key=lambda lp: lp.plant.index if isinstance(lp.plant, PlantRow) else -1)
            self._loops = kept

    def _drop(self, loop: ControlLoop) -> None:
        """(Under the lock.) Stop stepping one loop: its plant row goes, its agent learns it is finished."""
        if isinstance(loop.plant, PlantRow) and self.batch is not None:
            self.batch.remove(loop.plant)
        loop.finished.set()

    def _crashed(self, loop: ControlLoop, what: str) -> None:
        log.exception("control loop of %s crashed in its %s; its courier stops, the host's others go on",
                      loop.brain.id, what)
        loop.stop()
        loop.post("crashed", None)

    def _run(self) -> None:
        dt = self.dt
        mono = time.monotonic
        start = mono() - self.clock()
        k = math.floor((mono() - start) / dt)
        while not self._halt.is_set():
            self._membership(k)
            loops = self._loops
            self._realtime(bool(loops))
            if not loops:
                self._wake.wait(IDLE_WAIT)
                self._wake.clear()
                k = math.floor((mono() - start) / dt)
                continue
            elapsed, lateness = next_period(start, k, dt)
            elapsed = min(MAX_CATCHUP, elapsed)
            began, cpu = mono(), time.thread_time()
            self._drive(loops, elapsed)
            k += elapsed
            stepped, plant_cpu = mono(), time.thread_time()
            share = (stepped - began) / len(loops)
            for loop in loops:
                if loop.halted:
                    continue
                loop.account(elapsed, lateness)
                try:
                    loop.step(k, share)
                except Exception:
                    self._crashed(loop, "tick")
            self.periods += elapsed
            self.plant_s += stepped - began
            self.busy_s += mono() - began
            self.plant_cpu_s += plant_cpu - cpu
            self.cpu_s += time.thread_time() - cpu

    def _drive(self, loops: list[ControlLoop], elapsed: int) -> None:
        """Every loop's plant over ``elapsed`` periods: the batch's rows in one numpy step per period, any other
        plant (the ideal one) by itself."""
        if elapsed <= 1 + WATCHDOG_PERIODS:  # no watchdog stop: every drive holds its last command
            self._hold(loops, elapsed)
            return
        drives = []
        for loop in loops:
            try:
                drives.append(loop.drive(elapsed))
            except Exception:
                self._crashed(loop, "drive")
                drives.append(None)
        batched = [i for i, loop in enumerate(loops) if isinstance(loop.plant, PlantRow)]
        command = np.zeros((len(batched), 3))
        modes: list[str | int] = ["s"] * len(loops)
        batch = self.batch
        dt = self.dt
        for _ in range(elapsed):
            slot = 0
            for i, loop in enumerate(loops):
                drive = drives[i]
                u: tuple = (0.0, 0.0, 0.0)
                if drive is not None:
                    try:
                        u, modes[i] = next(drive)
                    except Exception:  # StopIteration included: a drive yields exactly `elapsed` commands
                        self._crashed(loop, "drive")
                        drives[i] = None
                if isinstance(loop.plant, PlantRow):
                    command[slot] = u
                    slot += 1
                elif drives[i] is not None:
                    loop.plant.advance(u, dt)
            if batched:
                with self.lock:
                    if len(batched) == len(batch):
                        batch.step(command)
                    else:
                        batch.step_rows([loops[i].plant.index for i in batched], command)
            for i, loop in enumerate(loops):
                if drives[i] is not None:
                    loop.passed(modes[i])
        for i, loop in enumerate(loops):
            if drives[i] is not None:
                loop.flush_grid()

    def _hold(self, loops: list[ControlLoop], elapsed: int) -> None:
        """`_drive` when every loop holds its last command over all ``elapsed`` periods (`ControlLoop.held`, what
        each `ControlLoop.drive` would yield), without the per-loop generators."""
        held = [loop.held for loop in loops]
        plants = [loop.plant for loop in loops]
        rows = [i for i, plant in enumerate(plants) if isinstance(plant, PlantRow)]
        command = np.array([held[i][0] for i in rows], dtype=float).reshape(len(rows), 3)
        batch, dt = self.batch, self.dt
        for _ in range(elapsed):
            if rows:
                with self.lock:
                    if len(rows) == len(batch):
                        batch.step(command)
                    else:
                        batch.step_rows([plants[i].index for i in rows], command)
            for i, loop in enumerate(loops):
                if not isinstance(plants[i], PlantRow):
                    plants[i].advance(held[i][0], dt)
                loop.passed(held[i][1])
        for loop in loops:
            loop.flush_grid()

    def as_dict(self) -> dict[str, float | int | str]:
        """The thread's own counters: periods stepped; per period, the mean time busy stepping and driving the
        plants (µs), wall and this thread's CPU (the difference: waiting for the GIL or for a core)."""
        periods = self.periods

        def per(seconds: float) -> float:
            return round(seconds / periods * 1e6, 1) if periods else 0.0

        return {"periods": periods, "scheduling": self.scheduling, "mean_busy_us": per(self.busy_s),
                "mean_plant_us": per(self.plant_s), "mean_busy_cpu_us": per(self.cpu_s),
                "mean_plant_cpu_us": per(self.plant_cpu_s)}
