"""`minifab view FILE.jsonl` in headless Chromium: a forced violation turns the page red and names the courier;
the slider, play/pause and speed move the replay's time; what is drawn is where the recording says."""

from __future__ import annotations

import json
import urllib.request

import pytest

from minifab.agents.recording import State, merge_recordings

pytestmark = pytest.mark.integration

#: Drawn positions are the recording's (rounded to 1 µm in the frames).
POSE_TOLERANCE = 2e-6
#: Channels of a courier's fill colour as read back from the canvas (anti-aliasing and PNG are exact inside).
COLOUR_TOLERANCE = 8


def states(path) -> dict[str, list[State]]:
    out: dict[str, list[State]] = {}
    for record in merge_recordings([path]):
        if isinstance(record, State):
            out.setdefault(record.courier, []).append(record)
    return out


def last_state(trace: list[State], t: float) -> State:
    return [s for s in trace if s.t <= t + 1e-9][-1]


def seek_with_slider(page, t: float) -> None:
    """Move the page's slider as a user would (value, then its input and change events)."""
    page.evaluate("""(t) => { const s = document.getElementById('slider'); s.value = t;
        s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); }""", t)
    page.wait_for_function("(t) => window.minifabView.frame && Math.abs(window.minifabView.frame.playback.t - t) "
                           "< 0.011 && Math.abs(window.minifabView.drawnT - t) < 0.051", arg=t, timeout=10_000)


def test_a_forced_violation_turns_the_page_red_and_names_the_courier(tmp_path, view, page, vt):
    recording = vt.write_recording(tmp_path / "bad.jsonl", violate=True)
    url = view(str(recording), "--paused")
    page.goto(url)
    page.wait_for_function("window.minifabView.frames > 0", timeout=20_000)
    seek_with_slider(page, 1.0)  # before C2 leaves its lane
    assert not page.evaluate("window.minifabView.alarm")
    assert not page.evaluate("document.body.classList.contains('alarm')")
    assert page.locator("#banner").is_hidden()
    seek_with_slider(page, 2.5)  # C2 is in the south lane, holding only nw
    page.wait_for_function("window.minifabView.alarm", timeout=10_000)
    assert page.evaluate("document.body.classList.contains('alarm')")
    banner = page.locator("#banner").inner_text()
    assert "area violation" in banner and "C2" in banner and "C1" not in banner
    background = page.evaluate("getComputedStyle(document.body).backgroundColor")
    assert background == "rgb(198, 40, 40)"  # the page is red
    state = json.load(urllib.request.urlopen(url + "api/state", timeout=10))
    assert state["verdict"]["area_violations"] == 1 and state["verdict"]["violating_now"] == ["C2"]
    page.screenshot(path=str(vt.figure(tmp_path, "view-replay-violation.png")))
    seek_with_slider(page, 0.5)  # back before the violation: the page is not red any more
    assert not page.evaluate("window.minifabView.alarm")


def test_the_slider_play_pause_and_speed_move_the_replay_time(tmp_path, view, page, vt):
    recording = vt.write_recording(tmp_path / "clean.jsonl", violate=False)
    trace = states(recording)
    url = view(str(recording), "--paused")
    page.goto(url)
    page.wait_for_function("window.minifabView.frames > 0", timeout=20_000)
    for t in (0.4, 1.2, 2.0, 1.0):  # forwards and back
        seek_with_slider(page, t)
        sample = page.evaluate("({drawn: window.minifabView.drawn, T: window.minifabView.transform, "
                               "colours: window.minifabView.colours, t: window.minifabView.drawnT})")
        png = vt.canvas_png(page)
        for name in ("C1", "C2"):
            drawn = sample["drawn"][name]
            expected = last_state(trace[name], sample["t"])
            assert drawn["t"] == pytest.approx(expected.t, abs=1e-9)
            assert abs(drawn["x"] - expected.x[0]) <= POSE_TOLERANCE
            assert abs(drawn["y"] - expected.x[1]) <= POSE_TOLERANCE
            # the footprint is painted there: a point of its rear half has the courier's colour
            T = sample["T"]
            rx, ry = expected.x[0] - 0.03, expected.x[1] - 0.03
            got = vt.pixel(png, T["ox"] + T["s"] * rx, T["oy"] - T["s"] * ry)
            want = vt.hex_rgb(sample["colours"][name])
            assert max(abs(a - b) for a, b in zip(got, want, strict=True)) <= COLOUR_TOLERANCE, (name, t, got, want)
    # play, at 4x: time moves forward; pause: it stops
    page.select_option("#speed", "4")
    page.wait_for_function("window.minifabView.frame.playback.speed === 4", timeout=10_000)
    page.click("#play")
    page.wait_for_function("window.minifabView.frame.playback.playing && window.minifabView.drawnT > 1.5",
                           timeout=10_000)
    page.click("#play")
    page.wait_for_function("!window.minifabView.frame.playback.playing", timeout=10_000)
    paused_at = page.evaluate("window.minifabView.frame.playback.t")
    frames = page.evaluate("window.minifabView.frames")
    page.wait_for_function("(n) => window.minifabView.frames >= n + 5", arg=frames, timeout=10_000)
    assert page.evaluate("window.minifabView.frame.playback.t") == pytest.approx(paused_at, abs=1e-9)
    seek_with_slider(page, 1.5)
    page.screenshot(path=str(tmp_path / "view-replay.png"))
