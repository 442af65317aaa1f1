"""A virtual-time factory under test (the `minifab_virtual_factory` fixture, docs/testing.md): the same couriers'
brains and reservation nodes as the real factory, in this process over a seeded simulated network on a virtual
clock (`minifab.agents.fleet.simulation.FleetSim`, docs/fleet-sim.md) — seconds of CPU for an hour of factory.

The handle mirrors the real one where that makes sense: ``await start(...)`` (couriers, starts, missions, seed,
layout), ``await run(seconds)`` (virtual seconds; the summary), ``missions_done``, ``expect`` and the audit at the end
(`VirtualFactory.finish`, the same `assert_clean`). Processes, Zenoh and faults have no virtual counterpart.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from minifab.testing.handle import FactoryHandle
from minifab.testing.layouts import resolve_layout

__all__ = ["VirtualFactory"]


class VirtualFactory(FactoryHandle):
    """The handle of a virtual-time factory; build it through the ``minifab_virtual_factory`` fixture (the
    parameters are those of `minifab.testing.factory.Factory`, without the plant: the fleet runs ẍ = u)."""

    def __init__(self, *, workdir: Path, layout: str | Path | None = None, expect: Iterable[str] = (),
                 keep: bool = False, base: Path | None = None, origin: str = "the test") -> None:
        super().__init__(workdir=workdir, layout=layout, expect=expect, keep=keep, base=base, origin=origin)
        self._plan: dict[str, Any] | None = None
        self._sims: list[Any] = []

    async def start(self, couriers: int | None = None, *, starts: Mapping[str, str] | None = None,
                    missions: Mapping[str, Sequence[str]] | None = None, seed: int | None = None,
                    layout: str | Path | None = None, protocol: Any = None) -> VirtualFactory:
        """Choose the fleet (as the real `Factory.start`: scripted ``missions``, else random ones from ``seed``, else
        none; courier ids are ``C1..Cn``, ``starts`` are stations; ``protocol``: the committee and protocol paths,
        a `minifab.agents.runtime.committee.ProtocolChoice`, default the real agents'). Nothing runs until `run`."""
        __tracebackhide__ = True
        from minifab.layouts.loader import load_layout

        path = resolve_layout(layout if layout is not None else self.layout_spec, self.base,
                              f"@pytest.mark.minifab_layout(...) or start(layout=...) of {self.origin}")
        loaded = load_layout(path)
        ids = sorted({*(starts or {}), *(missions or {})}, key=lambda c: (len(c), c))
        count = len(ids) if ids else couriers
        if not count:
            raise ValueError("start(): give couriers=N, starts={...} or missions={...}")
        expected = [f"C{i}" for i in range(1, count + 1)]
        if ids and ids != expected:
            raise ValueError(f"start(): a virtual factory's couriers are {', '.join(expected)}, got {', '.join(ids)}")
        self._plan = {"layout": loaded, "path": path, "couriers": count, "starts": dict(starts or {}),
                      "missions": {c: list(m) for c, m in (missions or {}).items()} or None, "seed": seed,
                      "protocol": protocol}
        return self

    async def run(self, seconds: float) -> dict[str, Any]:
        """Run the fleet for ``seconds`` of virtual time from its start places; the summary (the keys of
        `minifab simulate-fleet` plus the auditor's ``first_events``, ``per_courier``, ``recording``). Each call runs
        the whole fleet again from the start."""
        __tracebackhide__ = True
        return await asyncio.to_thread(self._run, seconds)

    def _run(self, seconds: float) -> dict[str, Any]:
        from minifab.agents import recording as rec
        from minifab.agents.fleet.simulation import FleetConfig, FleetSim
        from minifab.agents.planning.missions import ScriptedMissions, StartPlace
        from minifab.agents.runtime.committee import ProtocolChoice
        from minifab.protocol.config import NodeConfig

        plan = self._plan
        if plan is None:
            raise RuntimeError("the factory is not started: await factory.start(...) first")
        layout = plan["layout"]
        places = None
        if plan["starts"]:
            places = []
            for cid in [f"C{i}" for i in range(1, plan["couriers"] + 1)]:
                station = layout.station(plan["starts"][cid])
                places.append(StartPlace(station.area, tuple(station.pose), station.id))
        missions = ScriptedMissions(plan["missions"]) if plan["missions"] is not None else None
        if missions is None and plan["seed"] is None:
            missions = ScriptedMissions({})  # no missions (FleetSim would draw random ones)
        self.workdir.mkdir(parents=True, exist_ok=True)
        recording = self.workdir / f"virtual-{len(self._sims) + 1}.jsonl"
        with recording.open("wb") as handle:
            protocol = plan["protocol"] or ProtocolChoice()
            config = FleetConfig(couriers=plan["couriers"], sim_seconds=seconds, seed=plan["seed"] or 0,
                                 audit="records", voters=protocol.fleet_voters(),
                                 node=NodeConfig(lazy_held=protocol.lazy_held, thrifty=protocol.thrifty))
            sim = FleetSim(layout, config,
                           missions=missions, places=places, sink=lambda r: handle.write(rec.encode(r)))
            summary = sim.run()
        self._sims.append(sim)
        audit = sim.auditor.summary()
        summary.update({k: audit[k] for k in ("stuck", "first_events", "per_courier", "longest_wait", "duration_s")})
        summary.update(recording=str(recording), layout=str(plan["path"]), workdir=str(self.workdir))
        self.summary = summary
        return summary

    def missions_done(self, courier: str) -> int:
        """Missions ``courier`` completed in the last run."""
        if self.summary is None:
            return 0
        return self.summary["per_courier"].get(courier, {}).get("missions_completed", 0)

    def finish(self, check: bool = True) -> dict[str, Any] | None:
        """The last run's summary; with ``check``, `assert_clean` with the expected checks (None if never run)."""
        return self._verdict(check)
