"""Start-up of a launched factory: the launcher certifies the layout once into the cache before any agent starts,
every agent then loads the certificates (its ``ready`` line says ``cache: warm`` and its ready time), one progress
line per phase, and the run's start-up figures and timing verdict."""

from __future__ import annotations

import dataclasses

import pytest

from minifab.agents.runtime.launcher import REALTIME_LIMIT, Fleet, FleetSpec, realtime_line, startup_line
from minifab.layouts.cache import CacheSettings, code_hash
from minifab.layouts.loader import bundled_layout

pytestmark = pytest.mark.integration


def test_the_launcher_certifies_once_and_the_agents_load_the_cache(tmp_path):
    lines: list[str] = []
    spec = FleetSpec(layout=bundled_layout("l-corridor"), couriers=2, ids=["C1", "C2"], workdir=tmp_path / "run",
                     seed=None, missions={"C1": [], "C2": []}, starts={"C1": "load", "C2": "unload"}, monitor=False,
                     cache=CacheSettings(directory=tmp_path / "cache"))
    code_hash.cache_clear()  # this test's launcher and agents hash the working tree as it is now
    code = code_hash()

    with Fleet(spec, progress=lines.append) as fleet:
        assert fleet.startup["cache"] == "cold"  # certified by the launcher, before the agents were spawned
        fleet.go(timeout=120)
        if code_hash.__wrapped__() != code:  # an edit of control/ or layouts/ meanwhile: the agents rightly missed
            pytest.skip("the certifying code changed while the test ran")
        for cid in fleet.ids:
            (ready,) = fleet.seen(cid, "ready")
            assert ready["cache"] == "warm" and 0 < ready["ready_s"] < 120
            assert "--cache-dir" in fleet.procs[cid].cmd
    assert [line.split(" ")[0] for line in lines] == ["certifying", "certified", "starting", "all"]
    assert lines[-1].startswith("all 2 agents running after ")
    startup = fleet.startup
    assert startup["all_running_s"] > 0 and len(startup["agent_ready_s"]) == 2
    assert startup_line(startup).startswith("start-up: certification cache cold, layout certified in ")
    with Fleet(dataclasses.replace(spec, workdir=tmp_path / "again")) as again:
        assert again.startup["cache"] == "warm"  # the second launch finds the certificates


def _summary(overruns: int, periods: int) -> dict:
    fraction = overruns / periods if periods else None
    return {"control_loop": {"total": {"overruns": overruns, "periods": periods, "overrun_fraction": fraction,
                                       "real_time": fraction is not None and fraction < REALTIME_LIMIT}}}


def test_the_timing_verdict_says_plainly_when_a_run_was_not_real_time():
    assert realtime_line(_summary(5, 10_000)).startswith("timing: real time: 5 of 10000 control periods missed")
    late = realtime_line(_summary(1_680, 10_000))
    assert late.startswith("timing: NOT REAL TIME: 1680 of 10000") and "16.80 %" in late and "1 % limit" in late
    assert "unknown" in realtime_line(_summary(0, 0))


def test_agents_get_the_launchers_cache_or_none(tmp_path):
    from minifab.agents.runtime.agent import agent_command

    common = {"factory": "f", "listen": [], "connect": [], "db": tmp_path / "C1.db", "record": tmp_path / "C1.jsonl",
              "t0": 0.0}
    off = agent_command("grid", "C1", ["C1"], "nw", cache=CacheSettings(enabled=False), **common)
    on = agent_command("grid", "C1", ["C1"], "nw", cache=CacheSettings(directory=tmp_path / "c"), **common)
    assert "--no-cache" in off and "--cache-dir" not in off
    assert on[on.index("--cache-dir") + 1] == str(tmp_path / "c") and "--no-cache" not in on
