"""The agent on the planar-motor plant, without processes: layouts certified for the plant (`layouts.plant`), the
brain running guarded plant controllers, the control loop's tick over `PlanarPlant` in virtual time audited by the
monitor, the drive watchdog, and the `--plant` plumbing."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from minifab.agents import recording as rec
from minifab.agents.brain.actions import RequestAreas
from minifab.agents.brain.plant import plant_courier_brain
from minifab.agents.monitor.auditor import AuditGeometry, Auditor
from minifab.agents.planning.missions import ScriptedMissions
from minifab.agents.runtime.agent import Agent as CourierAgent
from minifab.agents.runtime.agent import AgentSettings, agent_command
from minifab.agents.runtime.control_loop import ControlLoop, PlanarPlant
from minifab.agents.runtime.defaults import DEFAULT_PLANT
from minifab.control.motors import SkewDerating
from minifab.control.plant import PlantConfig, derated_envelope
from minifab.control.plant_sim import SampledDataGuard
from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import bundled_layout, load_layout, parse_layout
from minifab.layouts.plant import PlantCertificationError, certify_layout_for_plant
from minifab.protocol.outputs import Granted

DT = 1e-3
LAYOUTS = ("minifactory", "grid", "l-corridor")


@pytest.fixture(scope="module")
def certified_layouts():
    return {name: certify_layout_for_plant(load_layout(bundled_layout(name), certify_goals=False))
            for name in LAYOUTS}


@pytest.mark.parametrize("name", LAYOUTS)
def test_bundled_layouts_certify_for_the_plant_and_chain(certified_layouts, name):
    pl = certified_layouts[name]
    base, derived = pl.base, pl.layout
    assert len(pl.certificates) == len(base.stations) + len(base.transitions)
    for area in base.areas:
        cert = pl.areas[area.id]
        inner = derived.area(area.id).domain
        assert inner == cert.domain  # values (certificates are memoised: an equal domain may be another object)
        # the certified domain is the area's domain shrunk by the margin (≈ 1 mm at 1 kHz), θ faces included
        assert 1e-3 < cert.margin.translation < 2e-3 and cert.margin.angle > 0
        shrunk = Polygon(area.domain.polygon).buffer(-cert.margin.translation + 1e-9, join_style="mitre")
        assert shrunk.covers(Polygon(inner.polygon))
        assert inner.theta == pytest.approx((area.theta[0] + cert.margin.angle, area.theta[1] - cert.margin.angle))
        _, factor, _ = derated_envelope(pl.plant, area.theta)
        assert cert.derating == factor < 1.0
    for t in derived.transitions:
        pc = pl.plant_certificate(t.certificate)
        assert pc.certificate.domain == derived.area(t.source).domain
        assert pc.certificate.params.envelope.faces == derated_envelope(pl.plant, base.area(t.source).theta)[0].faces
        # chaining: the goal A → B lies in B's certified domain, the floor inside, for every controller of B
        for nxt in derived.transitions_from(t.target):
            assert pl.plant_certificate(nxt.certificate).start_ok(t.goal)
        for s in derived.stations:
            if s.area == t.target:
                assert pl.plant_certificate(s.certificate).start_ok(t.goal)
    for s in derived.stations:
        assert pl.plant_certificate(s.certificate).start_ok(s.pose)


def test_a_station_inside_the_margin_is_refused_naming_it():
    text = bundled_layout("l-corridor").read_text()
    base = parse_layout(text, "l.toml", certify_goals=False)
    left = base.area("A1").domain.polygon[0][0]
    near = text.replace("pose = [0.1, 0.15, 0.0]", f"pose = [{left + 5e-4!r}, 0.15, 0.0]")
    assert near != text
    layout = parse_layout(near, "l.toml", certify_goals=False)  # fine for ẍ = u: 0.5 mm inside its domain
    with pytest.raises(PlantCertificationError) as error:
        certify_layout_for_plant(layout)
    problems = error.value.problems
    assert problems and all("area 'A1'" in p and "station 'load'" in p for p in problems)


def test_a_theta_range_reaching_the_skew_angle_is_refused_for_every_area():
    # the loader refuses θ ranges reaching the real motors' ±1.8° (layouts/validation.py); a plant whose force
    # vanishes earlier (θ₀ = 1° < 0.02 rad) is refused here, area by area
    text = bundled_layout("l-corridor").read_text().replace("theta = [-0.01, 0.01]", "theta = [-0.02, 0.02]")
    layout = parse_layout(text, "l.toml", certify_goals=False)
    with pytest.raises(PlantCertificationError) as error:
        certify_layout_for_plant(layout, PlantConfig(derating=SkewDerating("cos", math.radians(1.0))))
    assert len(error.value.problems) == 3
    assert all("no derated envelope" in p and "skew angle" in p for p in error.value.problems)


class VirtualAgent:
    """The agent's control loop ticked in virtual time (no thread, no network): requests are granted at the next
    tick, and every record goes to the monitor's `Auditor` together with the brain's grants and releases."""

    def __init__(self, pl, start: str, missions: list[str], seed: int = 0) -> None:
        self.auditor = Auditor(AuditGeometry.from_layout(pl.base))
        station = pl.layout.station(start)
        self.auditor.feed_all([rec.Request(0.0, "C1", station.area), rec.grant(0.0, "C1", station.area)])  # placed
        self.brain = plant_courier_brain(pl, "C1", ScriptedMissions({"C1": missions}))
        first = self.brain.start(0.0, station.pose, (0.0, 0.0, 0.0), {station.area}, station=station.id,
                                 area=station.area)
        self.plant = PlanarPlant(station.pose, dt=DT, config=pl.plant, seed=seed)
        self.loop = ControlLoop(self.brain, self.plant, lambda: 0.0, self.post, dt=DT)
        self.requests = 0
        self.loop._emit(first, 0.0)

    def post(self, kind, payload) -> None:
        if kind == "out":
            out, _ = payload
            self.auditor.feed_all(out.records)
            for action in out.actions:
                if isinstance(action, RequestAreas):
                    self.requests += 1
                    self.loop.inbox.put((Granted(f"C1#{self.requests}", action.areas), None))
        elif kind == "records":
            self.auditor.feed_all(payload)

    def run(self, seconds: float, elapsed=lambda: 1, until=lambda: False) -> int:
        """Tick for ``seconds`` (or ``until()``), each tick ``elapsed()`` periods after the last (late ticks: the
        drive holds the command, then its watchdog stops); returns the ticks run."""
        k = self.k = getattr(self, "k", 0)
        ticks = 0
        while self.k - k < round(seconds / DT) and not until():
            periods = elapsed()
            self.loop.advance(periods)
            self.k += periods
            self.loop._tick(self.k * DT, self.k)
            ticks += 1
        return ticks


def test_the_control_loop_over_the_planar_plant_keeps_the_footprint_in_the_held_areas(certified_layouts):
    pl = certified_layouts["l-corridor"]
    agent = VirtualAgent(pl, "load", ["unload", "load"], seed=5)
    agent.run(9.0)
    brain, plant = agent.brain, agent.plant
    summary = agent.auditor.summary()
    assert summary["missions_completed"] == 2 == brain.stats["missions"]
    assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
    assert summary["records"] > 800  # 100 Hz states of the truth
    assert brain.stats["handovers"] >= 4 and plant.saturations == 0
    assert isinstance(brain.controller, SampledDataGuard)  # the last leg's guarded controller holds the goal
    assert pl.plant_certificate(brain.controller.certificate).floor == brain.controller.floor
    # the brain saw the estimate, the records the truth: they differ by sensor-level amounts only
    assert plant.x != plant.true_x
    assert np.max(np.abs(np.subtract(plant.x, plant.true_x))) < 1e-5
    home = pl.layout.station("load")
    assert math.dist(plant.true_x[:2], home.pose[:2]) < 1e-4


def test_drive_watchdog_brakes_inside_the_certified_domain_on_the_planar_plant(certified_layouts):
    pl = certified_layouts["minifactory"]
    agent = VirtualAgent(pl, pl.layout.stations[0].id, [pl.layout.stations[1].id], seed=2)
    agent.run(0.3)  # under way, at speed
    brain, plant = agent.brain, agent.plant
    assert brain.phase == "travel" and math.hypot(*plant.true_v[:2]) > 0.05
    domain = brain.current_leg.certificate.domain
    agent.loop._drive_stop(1500)  # a 1.5 s stall: the drive's safety stop runs over the missed periods
    assert math.hypot(*plant.true_v) < 1e-3
    assert domain.margin(tuple(plant.true_x)) >= 0.0  # at rest inside the certified domain of the active area
    assert agent.loop.stats.watchdog_stops == 1 and plant.saturations == 0


@pytest.mark.parametrize("late", [2, 3, 5])
def test_late_ticks_do_not_destabilise_a_courier_at_rest(certified_layouts, late):
    """Every tick `late` periods after the last (a loaded machine): the drive holds Φ_V's command −k(ẋ − v̂) for at
    most 2 periods (|1 − 2·k·dt| = 0.6 < 1), then brakes with Φ_S period by period. A 3-period hold (1 − 2.4) grew
    the sensor-level velocity error of a courier at rest geometrically."""
    pl = certified_layouts["l-corridor"]
    agent = VirtualAgent(pl, "load", ["unload", "load"], seed=1)
    agent.run(10.0, until=lambda: agent.brain.phase == "dwell")
    station = pl.layout.station("unload")
    assert agent.brain.station == station.id and agent.loop._mode == "v"
    speeds = []
    for _ in range(200):
        agent.run(late * DT, elapsed=lambda: late)
        speeds.append(math.hypot(*agent.plant.true_v[:2]))
    assert max(speeds) < 1e-3
    assert math.dist(agent.plant.true_x[:2], station.pose[:2]) < 2e-5
    assert agent.loop.stats.watchdog_stops == (200 if late > 2 else 0)


def test_a_mission_on_a_loaded_machine_stays_in_its_areas(certified_layouts):
    """Ticks 1–6 periods apart at random (seeded): missions done, the monitor finds the footprint in held areas."""
    pl = certified_layouts["l-corridor"]
    agent = VirtualAgent(pl, "load", ["unload", "load"], seed=3)
    rng = np.random.default_rng(4)
    agent.run(12.0, elapsed=lambda: int(rng.choice([1, 1, 1, 2, 3, 6])))
    summary = agent.auditor.summary()
    assert summary["missions_completed"] == 2
    assert summary["collisions"] == summary["area_violations"] == summary["reservation_overlaps"] == 0
    assert agent.loop.stats.watchdog_stops > 100 and agent.plant.saturations == 0


def test_plant_option_plumbing(tmp_path: Path):
    cmd = agent_command("l.toml", "C1", ["C1"], "load", factory="f", listen=[], connect=[], db=tmp_path / "C1.db",
                        record=tmp_path / "C1.jsonl", t0=0.0, plant="ideal", plant_seed=3)
    assert cmd[cmd.index("--plant") + 1] == "ideal" and cmd[cmd.index("--plant-seed") + 1] == "3"
    settings = AgentSettings(layout=bundled_layout("l-corridor"), courier="C1", roster=("C1",), start="load",
                             db=tmp_path / "C1.db", record=tmp_path / "C1.jsonl")
    assert settings.plant == DEFAULT_PLANT == "planar"
    agent = CourierAgent(settings)
    layout = agent.load_layout()
    assert agent.plant_layout is not None and layout is agent.plant_layout.layout
    assert agent.plant_layout.plant == PlantConfig() and agent.plant_layout.control_period == settings.dt
    bad = tmp_path / "bad.toml"
    bad.write_text(bundled_layout("l-corridor").read_text().replace("theta = [-0.01, 0.01]", "theta = [-0.032, 0.032]"))
    refused = CourierAgent(AgentSettings(layout=bad, courier="C1", roster=("C1",), start="load", db=tmp_path / "b.db",
                                         record=tmp_path / "b.jsonl", plant="planar"))
    with pytest.raises(LayoutError, match=r"strictly inside ±0\.0314159 rad"):  # past the motors' ±1.8°
        refused.load_layout()
    assert not (tmp_path / "b.db").exists()  # refused before anything is opened
    ideal = CourierAgent(AgentSettings(layout=bad, courier="C1", roster=("C1",), start="load", db=tmp_path / "c.db",
                                       record=tmp_path / "c.jsonl", plant="ideal"))
    with pytest.raises(LayoutError, match=r"strictly inside ±0\.0314159 rad"):  # the ideal plant too: a file rule
        ideal.load_layout()
    wide = tmp_path / "wide.toml"  # within ±1.8°: the ideal plant takes it as it is
    wide.write_text(bundled_layout("l-corridor").read_text().replace("theta = [-0.01, 0.01]", "theta = [-0.03, 0.03]"))
    ideal = CourierAgent(AgentSettings(layout=wide, courier="C1", roster=("C1",), start="load", db=tmp_path / "d.db",
                                       record=tmp_path / "d.jsonl", plant="ideal"))
    assert ideal.load_layout().areas[0].theta == (-0.03, 0.03) and ideal.plant_layout is None
