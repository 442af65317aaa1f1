"""The courier's decision logic, sans-I/O (docs/fleet-sim.md). Import from the modules:

* `actions`: the brain's outputs and inputs as values (`RequestAreas`, `ReleaseAreas`, `WithdrawRequest`, `Command`,
  `HOLD`, `BrainOutput`, `MissionSource`);
* `config`: its tunables (`BrainConfig`);
* `occupancy`: what the other couriers hold and wait for (`Occupancy`, `occupancy_from_snapshot`,
  `occupancy_from_view`);
* `waitfor`: the pure wait-for analysis (cycles, who breaks one: `WaitFor`);
* `blocks`: the opt-in block reservation policy (`BrainConfig.blocks`: reserve to the next waiting place);
* `policy`: the coordination policy's decision for the next area (hold back, blocks, pass through, close no cycle);
* `priority`: the opt-in priority push (`BrainConfig.push`: a blocked courier gives way to an older request);
* `liveness`: the liveness rules and the state of the courier's waits (`Liveness`, deciding; `Here`, `Go`);
* `brain`: `CourierBrain`, the phase and leg machines (`Phase`, the wake-up kinds `Wake`, its instants `Timers`);
* `plant`: the brain wired for the planar plant (`plant_courier_brain`).
"""

__all__: list[str] = []
