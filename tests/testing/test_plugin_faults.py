"""The pytest plugin as a user runs it (pytester, a fresh pytest process): a test whose courier is made to drive out
of its held area fails, naming the courier, the area and the time; fault injection (partition, slow loop, kill and
restart) leaves a clean run; an expected violation passes; a bad layout marker is refused naming what was looked for.
The user's tests run in pytest-asyncio's strict mode here (the example project, test_user_project.py, in auto mode)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

LAYOUT = Path(__file__).parents[2] / "docs" / "examples" / "user-project" / "bakery.toml"

USER_TESTS = '''
import pytest

pytestmark = [pytest.mark.asyncio, pytest.mark.minifab_layout("bakery.toml")]


async def test_drives_out_of_its_area(minifab_factory):
    factory = await minifab_factory.start(starts={"C1": "dough"})
    await factory.drive_out("C1", direction=(1.0, 0.0), distance=0.6)
    await factory.wait(lambda: "C1" in factory.live.violating(), "C1 out of its areas", timeout=30)


@pytest.mark.minifab_expect("area_violations")
async def test_expected_violation_passes(minifab_factory):
    factory = await minifab_factory.start(starts={"C1": "dough"})
    await factory.drive_out("C1", direction=(1.0, 0.0), distance=0.6)
    await factory.wait(lambda: "C1" in factory.live.violating(), "C1 out of its areas", timeout=30)


async def test_partition_slow_loop_kill_and_restart_stay_clean(minifab_factory):
    factory = await minifab_factory.start(starts={"C1": "dough", "C2": "park", "C3": "pack"},
                                          missions={"C1": ["oven"], "C2": [], "C3": ["inspect"]}, go=False)
    factory.partition(["C3"])  # C3 alone is no majority of the three voters: it is granted nothing
    cut_at = factory.now()
    await factory.go()
    await factory.slow("C1", 3.0)  # every tick 3 ms late: the drive watchdog brakes over the missed periods
    await factory.wait(lambda: factory.missions_done("C1") >= 1, "C1's mission", timeout=90)
    late = [r for _, r in factory.watch.recent
            if r["type"] == "grant" and r["courier"] == "C3" and r["t"] > cut_at + 0.5]
    assert not late and factory.missions_done("C3") == 0
    await factory.slow("C1", 0)
    factory.heal()
    await factory.wait_missions(timeout=90)
    factory.kill("C2")
    held = factory.held("C2")
    started = await factory.restart("C2")
    assert started["restart"] and set(started["held"]) <= held | {"bypass2"}


@pytest.mark.minifab_layout("no-such-layout.toml")
async def test_bad_layout(minifab_factory):
    await minifab_factory.start(couriers=1)
'''


def test_user_tests_fail_on_findings_and_pass_with_faults(pytester):
    shutil.copy(LAYOUT, pytester.path / "bakery.toml")
    pytester.makeini("[pytest]\nasyncio_mode = strict\n")
    pytester.makepyfile(test_user=USER_TESTS)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-rA", timeout=400)
    outcomes = result.parseoutcomes()
    assert outcomes.get("passed") == 2 and outcomes.get("failed") == 2, result.stdout.str()[-6000:]
    text = result.stdout.str()
    # the drive-out test fails (the test, not its teardown), naming the courier, the area it held and the time
    failure = text[text.index("test_drives_out_of_its_area ____"):]
    assert re.search(r"area violation: C1 left the areas it holds \([a-z0-9, ]*west[a-z0-9, ]*\) at t = \d+\.\d{3} s",
                     failure), failure[:3000]
    picture = re.search(r"picture of the moment: (\S+\.png)", failure)
    assert picture and Path(picture.group(1)).is_file()
    assert Path(re.search(r"recording: (\S+)", failure).group(1)).is_file()
    assert "ERROR" not in text.split("short test summary info")[1].split("FAILED test_user.py::test_bad")[0]
    # a bad marker is refused, naming the layout and where it was looked for
    assert re.search(r"LayoutNotFound: @pytest.mark.minifab_layout\(\.\.\.\) or start\(layout=\.\.\.\) of "
                     r"test_user.py::test_bad_layout: layout 'no-such-layout.toml' is neither a file \(\S+\) nor a "
                     "bundled layout name", text), text[-3000:]
    assert "PASSED test_user.py::test_expected_violation_passes" in text
    assert "PASSED test_user.py::test_partition_slow_loop_kill_and_restart_stay_clean" in text
