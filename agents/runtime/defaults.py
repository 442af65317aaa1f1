"""Defaults of the agent runtime that the CLI's option parsers show (kept here so `--help` imports nothing heavy)."""

from __future__ import annotations

__all__ = ["DEFAULT_PLANT", "DEFAULT_REALTIME", "PLANTS"]

#: The agents' simulated plants: the planar-motor model (docs/plant.md) or the ideal ẍ = u.
PLANTS = ("planar", "ideal")
DEFAULT_PLANT = "planar"
#: SCHED_FIFO priority of the agents' control threads (0: normal scheduling).
DEFAULT_REALTIME = 10
