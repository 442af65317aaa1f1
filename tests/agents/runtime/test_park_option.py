"""`minifab agent --no-park` (`FleetSpec(park=False)`): a courier done with its missions stays at its last station
instead of driving to a parking station; the default parks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from minifab.agents.brain.config import DEFAULT_CONFIG
from minifab.agents.cli import build_parser
from minifab.agents.commands.agent import settings_from
from minifab.agents.fleet.simulation import FleetConfig, FleetSim
from minifab.agents.planning.missions import ScriptedMissions, StartPlace
from minifab.agents.runtime.host import settings_from_json, settings_json
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.loader import bundled_layout, load_layout

MINIFACTORY = bundled_layout("minifactory")
AGENT = ["agent", "--layout", str(MINIFACTORY), "--id", "C1", "--roster", "C1,C2"]


def parse(argv: list[str]):
    return build_parser(argv).parse_args(argv)


def test_the_option_reaches_the_settings_and_every_agent_process(tmp_path: Path) -> None:
    assert settings_from(parse(AGENT)).park is True
    settings = settings_from(parse([*AGENT, "--no-park"]))
    assert settings.park is False
    assert settings_from_json(settings_json(settings), "spec").park is False  # an agent host's spec file keeps it
    for park in (True, False):
        fleet = Fleet(FleetSpec(layout=MINIFACTORY, couriers=2, workdir=tmp_path / str(park), monitor=False, seed=0,
                                park=park))
        try:
            commands = fleet.commands().values()
        finally:
            fleet.supervisor.close()
        assert all(("--no-park" in cmd) is (not park) for cmd in commands)


def last_area(park: bool) -> str:
    layout = load_layout(MINIFACTORY)
    start = layout.station("glue")
    config = FleetConfig(couriers=1, sim_seconds=40, seed=0, brain=dataclasses.replace(DEFAULT_CONFIG, park=park))
    sim = FleetSim(layout, config, missions=ScriptedMissions({"C1": ["screw"]}),
                   places=[StartPlace(start.area, start.pose, start.id)])
    summary = sim.run()
    assert summary["missions_completed"] == 1 and summary["collisions"] == 0
    return sim.units["C1"].brain.area


def test_without_parking_the_courier_stays_at_its_last_station() -> None:
    screw = load_layout(MINIFACTORY).station("screw").area
    assert last_area(park=False) == screw
    parked = last_area(park=True)
    assert parked != screw and parked.startswith("park")
