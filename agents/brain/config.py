"""The brain's tunables (`BrainConfig`): the rest tolerance of a (re)start and the parameters of its liveness rules."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_CONFIG", "BrainConfig"]


@dataclass(frozen=True)
class BrainConfig:
    """Deadlock back-off (s, uniform range) and the rest tolerance of `start` (‖ẋ‖ below it counts as at rest)."""

    backoff: tuple[float, float] = (0.2, 1.0)
    rest_speed: float = 1e-3
    retreat: bool = True
    reroute: bool = True
    patience: tuple[float, float] = (2.0, 4.0)  # s at rest waiting for one area before trying another way
    retreat_pause: tuple[float, float] = (0.2, 0.8)  # s parked after a retreat before planning again (less when
    # somebody waits for an area next to it: see `Liveness.resume`)
    plan_around: bool = True  # plans avoid areas next to other couriers when a route around them exists
    park: bool = True  # idle couriers drive to a parking station ("park…") if the layout has one
    check: tuple[float, float] = (0.15, 0.35)  # s between checks for a wait-for cycle while at rest waiting
    escalate: int = 3  # checks a cycle may persist, its chosen breaker not moving, before any member that can acts
    blocks: bool = False  # request ahead up to the next place where the courier may wait, atomically (block policy)
    block_wait: float = 4.0  # s at most waiting unrequested for a block that somebody is in (then one area at a time)
    avoid_cycles: bool = False  # request no area that closes a known wait-for cycle: re-route or hold back (policy)
    push: bool = False  # priority push: a blocked courier at rest gives way to an older waiting request (policy)
    through: bool = False  # request through areas where waiting would block somebody, to one that blocks nobody
    through_limit: int = 3  # areas at most in such a request
    hold_back: float = 3.0  # s at most holding back from boxing in the courier that is leaving the target station


DEFAULT_CONFIG = BrainConfig()
