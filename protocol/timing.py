"""Retransmission timing of a node: the RFC 6298 round-trip estimator and the adaptive timeout with backoff.

Timing never enters the safety argument (docs/protocol.md): it only decides when an idempotent message is repeated.
"""

from __future__ import annotations

from dataclasses import dataclass

from minifab.protocol.config import NodeConfig

__all__ = ["RetransmitTimeout", "RttEstimator"]


@dataclass
class RttEstimator:
    """Round-trip estimate of a node's exchanges (RFC 6298): smoothed RTT and mean deviation."""

    srtt: float | None = None
    rttvar: float = 0.0
    samples: int = 0

    def sample(self, rtt: float) -> None:
        """Fold in one measured round trip (seconds)."""
        rtt = max(0.0, rtt)
        self.samples += 1
        if self.srtt is None:
            self.srtt, self.rttvar = rtt, rtt / 2
        else:
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - rtt)
            self.srtt = 0.875 * self.srtt + 0.125 * rtt

    def timeout(self, floor: float, ceiling: float) -> float:
        """``srtt + 4·rttvar`` clamped to ``[floor, ceiling]`` (``floor`` before the first sample)."""
        if self.srtt is None:
            return floor
        return min(ceiling, max(floor, self.srtt + 4 * self.rttvar))


class RetransmitTimeout:
    """The node's retransmission timing: the adaptive timeout (one estimator for every exchange) and backoff.

    Timing never enters the safety argument: it only decides when an idempotent message is repeated."""

    def __init__(self, config: NodeConfig) -> None:
        self._config = config
        self.rtt = RttEstimator()

    def current(self) -> float:
        """The current retransmission timeout: adaptive (RTT-based) with ``retransmit_after`` as the floor."""
        cfg = self._config
        if not cfg.adaptive_retransmit:
            return cfg.retransmit_after
        return self.rtt.timeout(cfg.retransmit_after, cfg.max_backoff)

    def next_interval(self, backoff: dict[str, float], peer: str) -> float:
        """The wait before the next retransmission to ``peer``; doubles ``backoff[peer]`` up to ``max_backoff``."""
        current = backoff.get(peer, self._config.retransmit_after)
        backoff[peer] = min(2 * current, self._config.max_backoff)
        return current
