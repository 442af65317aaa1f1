"""minifab.protocol: peer-to-peer reservation of convex areas (sans-I/O core, Zenoh transport, persistence).

The sans-I/O node (docs/protocol.md): `node` (`ReservationNode`: the public API, the single commit point, restart,
dispatch), composed of the role objects of `requester`, `voter`, `prober` (deadlock probes) and `force_release`,
which share `context` (membership, incarnations, the current event); its values are in `outputs` and `config`.
Wire and disk: `messages`, `store`; areas: `conflicts`. Simulation: `simnet` (network, cluster, safety checks) and
`soak` (the seeded workload). Real I/O (docs/transport.md): `runner`, `transport`, `keys`, `zenoh_config`.
"""

__all__: list[str] = []
