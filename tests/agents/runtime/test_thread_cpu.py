"""`runtime.thread_cpu`: a control thread's CPU is told apart from the main thread's, and `period_budget` turns CPU
seconds into µs per courier and 1 ms period (the breakdown `minifab bench realtime` prints)."""

import os
import sys
import threading

import pytest

from minifab.agents.runtime import thread_cpu
from minifab.agents.runtime.realtime_capacity import period_budget

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and prctl are Linux's")


def test_a_named_control_thread_s_cpu_counts_as_control():
    busy, release = threading.Event(), threading.Event()

    def spin() -> None:
        assert thread_cpu.name_this_thread(thread_cpu.CONTROL_THREAD)
        total = 0
        while not busy.is_set():  # until the main thread's CPU clock shows this thread's work
            total += sum(range(20_000))
            if thread_cpu.breakdown(before, thread_cpu.sample([os.getpid()]))["control"] >= 0.05:
                busy.set()
        release.wait()

    before = thread_cpu.sample([os.getpid()])
    worker = threading.Thread(target=spin)
    worker.start()
    busy.wait()
    after = thread_cpu.sample([os.getpid()])
    release.set()
    worker.join()
    spent = thread_cpu.breakdown(before, after)
    assert set(spent) == set(thread_cpu.ROLES)
    assert spent["control"] >= 0.05
    names = {name for name, _ in after.values()}
    assert thread_cpu.CONTROL_THREAD in names


def test_a_gone_process_is_skipped():
    assert thread_cpu.sample([2**22 + 12345]) == {}


def test_the_period_budget_is_cpu_per_courier_and_period():
    budget = period_budget({"control": 2.0, "asyncio": 1.0, "zenoh": 0.5}, window=10.0, count=4)
    # 10 s = 10,000 periods of 1 ms; 4 couriers: control 2 s / 40,000 = 50 µs
    assert budget["us_per_courier_period"] == {"control": 50.0, "asyncio": 25.0, "zenoh": 12.5}
    assert budget["total_us"] == 87.5
    cpus = os.cpu_count() or 1
    assert budget["machine_us_per_period"] == cpus * 1000
    assert budget["cpu_ceiling_couriers"] == int(cpus * 1000 // 87.5)
    assert budget["machine_busy_fraction"] == round(87.5 * 4 / (cpus * 1000), 3)


def test_the_bare_loop_baseline_counts_periods_as_the_control_loop_does():
    from minifab.agents.runtime.realtime_capacity import bare_loop

    result = bare_loop(0.2, realtime=0)
    assert result["periods"] >= 200 and 0 <= result["overruns"] <= result["periods"]
    assert result["overrun_fraction"] == result["overruns"] / result["periods"]
    assert result["scheduling"] == "SCHED_OTHER" and result["max_lateness_ms"] >= 0
