"""The occupancy a courier's brain plans with (`OccupancyFeed`), read from the courier's own node, the same way in
the real-time agent and in the virtual-time fleet.

The source is `ReservationNode.occupancy_view()`: a committee voter's own grants and queue, or for a courier outside
the committee the view the committee publishes to it over the protocol's messages (docs/protocol.md, "Occupancy
views"). It is advice for the brain's liveness rules (routing around others, make-way, hold-back, its own cycle
checks); safety never depends on it. The node returns the same view object until it changes, so `refresh` rebuilds
the brain's immutable `Occupancy` only then.

* The agent (`runtime.agent`) calls `refresh` on its asyncio side after every node step and hands the brain `read`,
  which returns the last published `Occupancy` (one reference, swapped atomically): the control thread never
  touches the node.
* The virtual-time fleet (`fleet.simulation`, one thread) hands the brain `refresh` itself.

`stats` counts what the brain was given: ``updates`` (views built), ``nonempty`` (of them, views naming another
courier) and ``most`` (the most other couriers one view named); the agent reports them on its ``bye`` line.
"""

from __future__ import annotations

from typing import Any

from minifab.agents.brain.occupancy import Occupancy, occupancy_from_view

__all__ = ["OccupancyFeed"]


class OccupancyFeed:
    """The occupancy of one courier (``me``) from one node, rebuilt when the node's view changes."""

    def __init__(self, node: Any, me: str) -> None:
        self.node = node
        self.me = me
        self._view: object = None
        self._occupancy = Occupancy()
        self.stats = {"updates": 0, "nonempty": 0, "most": 0}

    def refresh(self) -> Occupancy:
        """Re-read the node's `occupancy_view` (cheap when unchanged); the current occupancy."""
        view = self.node.occupancy_view()
        if view is not self._view:
            self._view = view
            occupancy = occupancy_from_view(view, self.me)
            others = set(occupancy.held) | set(occupancy.wanted)
            stats = self.stats
            stats["updates"] += 1
            if others:
                stats["nonempty"] += 1
                stats["most"] = max(stats["most"], len(others))
            self._occupancy = occupancy  # one reference swap: atomic for a reader on another thread
        return self._occupancy

    def read(self) -> Occupancy:
        """The occupancy of the last `refresh` (never touches the node: safe from the control thread)."""
        return self._occupancy
