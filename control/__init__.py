"""minifab.control: pure numerics of the hybrid controller (no I/O, no asyncio)."""
