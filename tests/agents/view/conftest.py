"""Fixtures of the live-view tests: a `minifab view` process on a free port and headless Chromium (Debian's
``chromium`` driven by Playwright, never a browser download; browser tests skip, naming the reason, when either
is missing), and synthetic recordings on the monitor's two-lanes test layout: two couriers, 100 Hz states,
optionally one driving out of its held area (a forced violation). The `vt` fixture is this module."""

from __future__ import annotations

import base64
import io
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from minifab.agents.recording import Header, Mission, Request, Reservation, State, write_records
from minifab.agents.view.running import ViewProcess

HERE = Path(__file__).parent
TWO_LANES = HERE.parent / "monitor" / "two-lanes.toml"
#: Where screenshots go when MINIFAB_VIEW_FIGURES is set (e.g. docs/figures); else the test's tmp folder.
FIGURES = os.environ.get("MINIFAB_VIEW_FIGURES")


def chromium_path() -> str | None:
    """Debian's Chromium, or the one named by MINIFAB_CHROMIUM."""
    for candidate in (os.environ.get("MINIFAB_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file():
            return candidate
    return None


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium for one test module. Not longer: while Playwright's sync API runs, asyncio sees a running
    loop in this thread, which would break the asyncio tests of other modules."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[test]')")
    path = chromium_path()
    if path is None:
        pytest.skip("no Chromium at /usr/bin/chromium (apt-get install -y chromium; .ci/run installs it)")
    with sync_playwright() as playwright:
        instance = playwright.chromium.launch(executable_path=path, args=["--no-sandbox", "--disable-gpu"])
        yield instance
        instance.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1400, "height": 560}, device_scale_factor=1)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.errors = errors
    yield page
    context.close()
    assert not errors, f"errors in the page: {errors}"


@pytest.fixture
def view(tmp_path) -> Iterator[Callable[..., str]]:
    """``view(*args)`` → the URL of a `minifab view ARGS --port 0` process (stopped at teardown)."""
    started: list[ViewProcess] = []

    def start(*args: str) -> str:
        import sys

        process = ViewProcess([sys.executable, "-m", "minifab.agents", "view", *args, "--port", "0"],
                              log_path=tmp_path / f"view{len(started)}.log")
        started.append(process)
        return process.start(timeout=60)

    yield start
    for process in started:
        assert process.stop() == 0, (process.log_path.read_text() if process.log_path else "")


def canvas_png(page) -> bytes:
    """The canvas as PNG bytes (what the page drew, pixel for pixel)."""
    url = page.evaluate("document.getElementById('platen').toDataURL('image/png')")
    return base64.b64decode(url.split(",", 1)[1])


def pixel(png: bytes, u: float, v: float) -> tuple[int, int, int]:
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    return image.getpixel((round(u), round(v)))


def hex_rgb(colour: str) -> tuple[int, int, int]:
    return tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))


def figure(tmp_path: Path, name: str) -> Path:
    folder = Path(FIGURES) if FIGURES else tmp_path
    folder.mkdir(parents=True, exist_ok=True)
    return folder / name



def c1_pose(t: float) -> tuple[float, float, float]:
    """C1 along the south lane: x from 0.15 to 0.8 between t = 0.5 and 2.5 s."""
    a = min(1.0, max(0.0, (t - 0.5) / 2.0))
    return (0.15 + 0.65 * a, 0.15, 0.0)


def c2_pose(t: float, violate: bool) -> tuple[float, float, float]:
    """C2 along the north lane; with ``violate`` it turns south at x = 0.5 into areas it never asked for."""
    if not violate:
        a = min(1.0, max(0.0, (t - 0.5) / 2.0))
        return (0.15 + 0.65 * a, 0.45, 0.0)
    if t <= 1.5:
        a = min(1.0, max(0.0, (t - 0.5) / 1.0))
        return (0.15 + 0.35 * a, 0.45, 0.0)
    a = min(1.0, (t - 1.5) / 1.0)
    return (0.5, 0.45 - 0.25 * a, 0.0)


def write_recording(path: Path, *, violate: bool, duration: float = 3.0) -> Path:
    events = [
        Request(0.0, "C1", "sw"), Reservation("grant", 0.004, "C1", "sw"), Mission(0.1, "C1", "start", "s2"),
        Request(0.2, "C1", "se"), Reservation("grant", 0.22, "C1", "se"), Reservation("release", 1.6, "C1", "sw"),
        Mission(2.6, "C1", "done", "s2"),
        Request(0.0, "C2", "nw"), Reservation("grant", 0.004, "C2", "nw"), Mission(0.1, "C2", "start", "n2"),
    ]
    if not violate:
        events += [Request(0.2, "C2", "ne"), Reservation("grant", 0.22, "C2", "ne"),
                   Reservation("release", 1.6, "C2", "nw"), Mission(2.6, "C2", "done", "n2")]
    held = {"C1": [], "C2": []}
    records = []
    for k in range(int(duration * 100) + 1):
        for name, phase in (("C1", 0.0), ("C2", 0.005)):
            t = round(k * 0.01 + phase, 6)
            for e in [e for e in events if e.courier == name and e.t <= t]:
                events.remove(e)
                records.append(e)
                if isinstance(e, Reservation):
                    (held[name].append if e.kind == "grant" else held[name].remove)(e.area)
            x = c1_pose(t) if name == "C1" else c2_pose(t, violate)
            records.append(State(t, name, x, (0.0, 0.0, 0.0), "v", held[name][-1] if held[name] else None,
                                 tuple(held[name])))
    records.sort(key=lambda r: r.t)
    header = Header(layout=str(TWO_LANES), footprint=(0.12, 0.12), couriers=("C1", "C2"), factory="synthetic")
    return write_records(path, [header, *records])


@pytest.fixture(scope="session")
def vt():
    """This module: `write_recording`, `canvas_png`, `pixel`, `hex_rgb`, `figure`, `chromium_path`."""
    return sys.modules[__name__]
