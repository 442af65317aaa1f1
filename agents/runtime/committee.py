"""The voter committee and the protocol's fast paths of a factory's couriers (`ProtocolChoice`): one value that every
process of a fleet resolves against the same roster into the same `NodeConfig` (docs/agents.md, "Voter committee").

Defaults (issue 14): the committee `minifab.protocol.config.default_committee` draws from the roster (5 couriers
spread over the sorted roster, or every courier when there are at most 5), ``lazy_held`` and ``thrifty`` on
(docs/protocol.md: the soak's ``defaults`` family runs exactly these). A courier outside the committee plans with the
occupancy view the committee publishes to it (`ReservationNode.occupancy_view`, `runtime.occupancy_feed`).

Every node of a cluster must be given the same committee; a launcher therefore resolves it once and passes it to
each process explicitly (`ProtocolChoice.argv`: ``--voters C1,C3,...`` or ``--committee-size all``), and a process
started by hand with the defaults derives the same one from the same roster (the draw sorts it first).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from minifab.agents.errors import InputError
from minifab.protocol.config import DEFAULT_COMMITTEE_SIZE, NodeConfig, default_committee

__all__ = ["DEFAULT_LAZY_HELD", "DEFAULT_THRIFTY", "ProtocolChoice"]

#: The agents' defaults of `NodeConfig.lazy_held` and `NodeConfig.thrifty` (the node's own stay off).
DEFAULT_LAZY_HELD = True
DEFAULT_THRIFTY = True


@dataclass(frozen=True)
class ProtocolChoice:
    """The committee and fast paths of a fleet's nodes, before the roster is known.

    ``voters``: an explicit committee (courier ids, every one in the roster); otherwise ``committee_size`` K couriers
    drawn by `default_committee` (``None``: every courier votes). ``lazy_held``, ``thrifty``: `NodeConfig`'s.
    """

    voters: tuple[str, ...] | None = None
    committee_size: int | None = DEFAULT_COMMITTEE_SIZE
    lazy_held: bool = DEFAULT_LAZY_HELD
    thrifty: bool = DEFAULT_THRIFTY

    def __post_init__(self) -> None:
        if self.voters is not None and not self.voters:
            raise InputError("--voters: name at least one courier")
        if self.committee_size is not None and self.committee_size < 1:
            raise InputError(f"--committee-size {self.committee_size}: must be at least 1 (or 'all')")

    def committee(self, roster: Sequence[str]) -> tuple[str, ...] | None:
        """The committee of a fleet with this roster (``None``: every courier votes); `InputError` if an explicit
        voter is not in the roster."""
        if self.voters is not None:
            unknown = [v for v in self.voters if v not in roster]
            if unknown:
                raise InputError(f"--voters {','.join(self.voters)}: {', '.join(unknown)} not in the roster "
                                 f"{','.join(roster)}")
            return tuple(dict.fromkeys(self.voters))
        if self.committee_size is None:
            return None
        return default_committee(roster, self.committee_size)

    def node_config(self, roster: Sequence[str], base: NodeConfig | None = None) -> NodeConfig:
        """The `NodeConfig` of every node of a fleet with this roster (``base``: its other fields)."""
        return replace(base or NodeConfig(), voters=self.committee(roster), lazy_held=self.lazy_held,
                       thrifty=self.thrifty)

    def resolved(self, roster: Sequence[str]) -> ProtocolChoice:
        """The same choice with the committee spelled out for this roster (what a launcher hands each process)."""
        voters = self.committee(roster)
        return ProtocolChoice(voters=voters, committee_size=None, lazy_held=self.lazy_held, thrifty=self.thrifty)

    def fleet_voters(self) -> int | tuple[str, ...] | None:
        """`fleet.simulation.FleetConfig.voters` of this choice: the explicit committee, else its size."""
        return self.voters if self.voters is not None else self.committee_size

    def argv(self, roster: Sequence[str]) -> list[str]:
        """The `minifab agent` arguments that give a process exactly this choice for this roster."""
        voters = self.committee(roster)
        argv = ["--voters", ",".join(voters)] if voters is not None else ["--committee-size", "all"]
        if not self.lazy_held:
            argv.append("--no-lazy-held")
        if not self.thrifty:
            argv.append("--no-thrifty")
        return argv

    def as_json(self) -> dict:
        """JSON of an agent host's spec file (`from_json` reads it back)."""
        return {"voters": list(self.voters) if self.voters is not None else None,
                "committee_size": self.committee_size, "lazy_held": self.lazy_held, "thrifty": self.thrifty}

    @classmethod
    def from_json(cls, data: dict) -> ProtocolChoice:
        """The choice of `as_json` (KeyError/TypeError/ValueError if malformed)."""
        voters = data["voters"]
        size = data["committee_size"]
        return cls(voters=tuple(str(v) for v in voters) if voters is not None else None,
                   committee_size=int(size) if size is not None else None, lazy_held=bool(data["lazy_held"]),
                   thrifty=bool(data["thrifty"]))
