"""`minifab view` against a real 4-courier run (agent processes, real Zenoh on loopback, multicast off) in headless
Chromium: the page shows the 4 couriers where their own recordings put them, live, at ≥ 10 frames per second, and
the held areas are painted in the colour of the courier that the nodes' reservation snapshots say holds them."""

from __future__ import annotations

import base64
import json
import math
import time
import urllib.request

import pytest
import shapely
from shapely.geometry import Polygon

from minifab.agents.recording import State, merge_recordings
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.loader import bundled_layout, load_layout

pytestmark = pytest.mark.integration

# the crossing missions of tests/agents/runtime/test_crossing.py: every route crosses the one-way loop
STARTS = {"C1": "glue", "C2": "inspect", "C3": "screw", "C4": "unload"}
MISSIONS = {"C1": ["screw"], "C2": ["unload"], "C3": ["glue"], "C4": ["inspect"]}
#: A drawn pose is a state of the courier's own recording (the frames round to 1 µm).
POSE_TOLERANCE = 2e-6
#: Live: the newest drawn state is at most this far behind the run's clock (telemetry + reorder + one frame).
LAG_S = 1.0
#: Channels of a painted colour read back from the canvas.
COLOUR_TOLERANCE = 10
TINT_ALPHA = 0.3  # view.js paints a held area with the holder's colour at this alpha
FPS_FLOOR = 10


@pytest.fixture
def fleet(tmp_path):
    spec = FleetSpec(layout=bundled_layout("minifactory"), couriers=4, ids=list(STARTS), workdir=tmp_path / "run",
                     seed=None, missions=MISSIONS, starts=STARTS, monitor=False, realtime=0, park=False)
    fleet = Fleet(spec)
    fleet.start()
    yield fleet
    fleet.stop()
    fleet.supervisor.close()


SAMPLE = """() => { const v = window.minifabView; return {drawn: v.drawn, t: v.drawnT, T: v.transform,
    colours: v.colours, fps: v.fps, frame: v.frame,
    png: document.getElementById('platen').toDataURL('image/png')}; }"""


def take(page):
    sample = page.evaluate(SAMPLE)
    sample["png"] = base64.b64decode(sample["png"].split(",", 1)[1])
    return sample


def blend(colour, background=(0xEC, 0xEC, 0xE8), alpha=TINT_ALPHA):
    return tuple(alpha * c + (1 - alpha) * b for c, b in zip(colour, background, strict=True))


def test_the_page_follows_a_real_four_courier_run(tmp_path, fleet, view, page, vt):
    agents = fleet.endpoints[: len(fleet.ids)]
    url = view("--factory", fleet.factory, "--layout", "minifactory", *[a for e in agents for a in ("--connect", e)])
    page.goto(url)
    fleet.go(timeout=150)
    page.wait_for_function("Object.keys(window.minifabView.drawn).length === 4", timeout=60_000)
    samples, last_t = [], -1.0
    while len(samples) < 6:  # while they drive: a sample each ≥ 0.5 s of run
        page.wait_for_function("(t) => window.minifabView.drawnT > t + 0.5", arg=last_t, timeout=30_000)
        sample = take(page)
        sample["run_clock"] = time.time() - fleet.t0
        samples.append(sample)
        last_t = sample["t"]
        if len(samples) == 3:
            page.screenshot(path=str(vt.figure(tmp_path, "view-live.png")))
    fps = samples[-1]["fps"]
    assert fps >= FPS_FLOOR, f"the page drew {fps} frames in the last second"
    fleet.wait_for(lambda: all(fleet.missions_done(c) >= 1 for c in fleet.ids), 150, "every mission done")
    # holdings settle once they stand still at their mission's station (no parking drive, `--no-park`): the page's
    # picture agrees with the nodes' own (fresh) snapshots, and
    # everyone has stood still for longer than a trail (3 s), so no trail crosses the areas
    page.wait_for_function("""() => { const v = window.minifabView, f = v.frame, r = f && f.reservations;
        if (!r || Date.now() / 1000 - r.taken > 1.5 || Object.keys(f.couriers).length !== 4) return false;
        const now = f.t;
        v.stillSince = v.stillSince || {};
        return Object.entries(f.couriers).every(([n, c]) => {
            const still = c.mission === null && Math.hypot(c.v[0], c.v[1]) < 1e-3;
            if (!still) { delete v.stillSince[n]; return false; }
            if (!(n in v.stillSince)) v.stillSince[n] = now;
            return now - v.stillSince[n] > 3.5 && c.held.length > 0
                && JSON.stringify(r.held[n]) === JSON.stringify(c.held); }); }""", timeout=120_000)
    settled = take(page)
    assert settled["frame"]["reservations"]["held"] == {n: c["held"] for n, c in settled["frame"]["couriers"].items()}
    state = json.load(urllib.request.urlopen(url + "api/state", timeout=10))
    assert set(state["couriers"]) == set(STARTS)
    # the run is clean (audited below on the recordings), and so is the page: no false alarm from joining late
    assert state["verdict"]["clean"] and not state["verdict"]["alarms"], state["verdict"]
    assert not page.evaluate("window.minifabView.alarm")
    assert set(state["reservations"]["alive"]) == set(STARTS)
    fleet.stop()
    merged = tmp_path / "run.jsonl"
    fleet.merge(merged)
    audit = fleet.audit(merged)
    assert audit["clean"], audit["first_events"]
    traces: dict[str, dict[float, State]] = {}
    for record in merge_recordings([merged]):
        if isinstance(record, State):
            traces.setdefault(record.courier, {})[round(record.t, 6)] = record
    # 1. every drawn courier is where its recording puts it at the drawn state's t, and painted there
    moved = set()
    for sample in samples:
        assert len(sample["drawn"]) == 4
        assert sample["run_clock"] - sample["t"] <= LAG_S, "the live picture lags the run"
        T = sample["T"]
        for name, drawn in sample["drawn"].items():
            state = traces[name][round(drawn["t"], 6)]
            assert abs(drawn["x"] - state.x[0]) <= POSE_TOLERANCE
            assert abs(drawn["y"] - state.x[1]) <= POSE_TOLERANCE
            assert abs(drawn["theta"] - state.x[2]) <= POSE_TOLERANCE
            x, y, th = state.x
            rx = x - 0.025 * math.cos(th) + 0.025 * math.sin(th)  # a point of the rear half, off the heading line
            ry = y - 0.025 * math.sin(th) - 0.025 * math.cos(th)
            got = vt.pixel(sample["png"], T["ox"] + T["s"] * rx, T["oy"] - T["s"] * ry)
            want = vt.hex_rgb(sample["colours"][name])
            assert max(abs(a - b) for a, b in zip(got, want, strict=True)) <= COLOUR_TOLERANCE, (name, got, want)
        for name in STARTS:
            first, last = samples[0]["drawn"][name], sample["drawn"][name]
            if math.hypot(first["x"] - last["x"], first["y"] - last["y"]) > 0.05:
                moved.add(name)
    assert moved, "nobody moved while sampled"
    # 2. held areas are painted in the colour of the courier the reservation snapshots name
    layout = load_layout(bundled_layout("minifactory"), certify_goals=False)
    polygons = {a.id: Polygon(a.polygon) for a in layout.areas}
    frame, T = settled["frame"], settled["T"]
    held = frame["reservations"]["held"]
    w, d = layout.courier.footprint
    px = 1.0 / T["s"]  # metres per canvas pixel
    keep_out = [polygons[a].boundary.buffer(3 * px) for a in polygons]  # area outlines
    keep_out += [shapely.box(*tile).boundary.buffer(3 * px) for tile in layout.tiles]  # tile outlines
    for st in layout.stations:  # marker and its label below it
        keep_out.append(shapely.box(st.pose[0] - 45 * px, st.pose[1] - 22 * px, st.pose[0] + 45 * px,
                                    st.pose[1] + 7 * px))
    for c in frame["couriers"].values():  # footprint (heading inside it) and the label above it
        x, y, th = c["x"]
        body = Polygon([(x + math.cos(th) * a - math.sin(th) * b, y + math.sin(th) * a + math.cos(th) * b)
                        for a, b in ((-w / 2, -d / 2), (w / 2, -d / 2), (w / 2, d / 2), (-w / 2, d / 2))])
        keep_out.append(body.buffer(4 * px))
        top = y + math.hypot(w, d) / 2 + 9 * px
        keep_out.append(shapely.box(x - 16 * px, top - 10 * px, x + 16 * px, top + 10 * px))
    blocked = shapely.union_all(keep_out)
    checked = 0
    for name, areas in held.items():
        for area in areas:
            others = shapely.union_all([polygons[b] for bb in held.values() for b in bb if b != area] + [Polygon()])
            free = polygons[area].difference(blocked).difference(others)
            if free.area < (6 * px) ** 2:
                continue
            point = free.representative_point()
            got = vt.pixel(settled["png"], T["ox"] + T["s"] * point.x, T["oy"] - T["s"] * point.y)
            want = blend(vt.hex_rgb(settled["colours"][name]))
            tints = {n: blend(vt.hex_rgb(c)) for n, c in settled["colours"].items()}
            nearest = min(tints, key=lambda n: sum((a - b) ** 2 for a, b in zip(got, tints[n], strict=True)))
            assert nearest == name and max(abs(a - b) for a, b in zip(got, want, strict=True)) <= COLOUR_TOLERANCE, \
                (area, name, got, want)
            checked += 1
    assert checked >= 4, f"only {checked} held areas had a free patch to check"
    # 3. the same run replayed in the same page: at a moment of motion, the couriers are where the recording says
    replay = view(str(merged), "--paused")
    page.goto(replay)
    page.wait_for_function("window.minifabView.frames > 0 && window.minifabView.info.mode === 'replay'",
                           timeout=30_000)
    t = samples[len(samples) // 2]["t"]
    page.evaluate("(t) => window.minifabView.send({cmd: 'seek', t: t})", t)
    page.wait_for_function("(t) => Math.abs(window.minifabView.drawnT - t) < 0.051", arg=t, timeout=10_000)
    drawn = page.evaluate("window.minifabView.drawn")
    assert set(drawn) == set(STARTS)
    for name, pose in drawn.items():
        state = traces[name][round(pose["t"], 6)]
        assert pose["t"] <= t + 1e-6 and abs(pose["x"] - state.x[0]) <= POSE_TOLERANCE
    page.screenshot(path=str(vt.figure(tmp_path, "view-replay-run.png")))
