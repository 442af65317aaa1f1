"""The courier brain on a layout certified for the planar-motor plant (`minifab.layouts.plant.PlantLayout`).

Nothing here changes the brain: `plant_courier_brain` only builds a `CourierBrain` wired to the plant's layout, its
hand-over checkers and its guarded controllers. `PlantLayout` does not need the brain.
"""

from __future__ import annotations

from typing import Any

from minifab.agents.brain.actions import MissionSource
from minifab.agents.brain.brain import CourierBrain
from minifab.layouts.plant import PlantLayout

__all__ = ["plant_courier_brain"]


def plant_courier_brain(plant_layout: PlantLayout, courier_id: str, missions: MissionSource,
                        **kwargs: Any) -> CourierBrain:
    """A `CourierBrain` on ``plant_layout``: it routes over the certified domains (``plant_layout.layout``), hands
    over with `PlantDomainChecker` (``plant_layout.domain_checkers()``, unless ``controllers`` is given) and runs
    every leg with the guarded controller (``plant_layout.controller``: `SampledDataGuard` around a
    `HybridController` with the plant's control period). ``kwargs`` go to `CourierBrain`."""
    kwargs.setdefault("controllers", plant_layout.domain_checkers())
    return CourierBrain(plant_layout.layout, courier_id, missions, controller_factory=plant_layout.controller,
                        **kwargs)


