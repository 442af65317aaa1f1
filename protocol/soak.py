"""The seeded soak of the reservation protocol: a random workload on a simulated, faulty cluster (``simnet.py``).

* :class:`RandomCourier` — a workload: request 1–2 areas, hold, sometimes hold-and-wait for the next areas (which
  can deadlock; the yielder named by `Deadlock` withdraws and backs out), release.
* :func:`run_seed` — one seeded scenario with faults (crashes, partitions, an operator removal), then a fault-free
  settling phase and the **liveness check**: every request resolved, everything released, no voter state left.
  Safety is checked by the `Cluster` after every event.
* :func:`run_seeds` — many seeded scenarios, in worker processes when asked (the results do not depend on it).
* :data:`SCENARIOS` / :func:`scenario_for` — the named scenario families ``minifab soak protocol`` rotates through.
* :func:`uncontended_messages` — the message cost of one courier acquiring alone on a lossless network (occupancy
  views apart); :func:`uncontended_view_messages` — the occupancy views that acquisition costs.

The ``defaults`` family runs what the agents layer runs: the committee of `config.default_committee`, lazy held
and thrifty, under every fault; with a committee, the liveness check also asks that every node outside it ends
planning with views of voting members that show nothing held or waiting.
"""

from __future__ import annotations

import logging
import multiprocessing
import random
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

from minifab.protocol.config import NodeConfig, default_committee
from minifab.protocol.conflicts import ConflictRelation
from minifab.protocol.errors import ProtocolError
from minifab.protocol.node import ReservationNode
from minifab.protocol.outputs import Deadlock, Granted, Output, Refused, Released
from minifab.protocol.simnet import Cluster, NetConfig, SimulationError
from minifab.protocol.store import MemoryStore, StoreState

__all__ = [
    "ACQUIRE_TAGS",
    "SCENARIOS",
    "RandomCourier",
    "ScenarioConfig",
    "SimLog",
    "SimResult",
    "WorkloadConfig",
    "random_relation",
    "run_seed",
    "run_seeds",
    "scenario_for",
    "uncontended_messages",
    "uncontended_view_messages",
]

ACQUIRE_TAGS = ("req", "grant", "queued", "inquire", "relinquish", "held")
"""The message tags of acquiring (the release's ``release``/``release_ack`` excluded)."""
_DEFAULT_NET = NetConfig()


@dataclass(frozen=True)
class WorkloadConfig:
    """What each simulated courier does: how many requests, how large, how long it holds and thinks."""

    requests_per_courier: int = 3
    max_areas_per_request: int = 2
    hold: tuple[float, float] = (0.005, 0.08)
    think: tuple[float, float] = (0.0, 0.05)
    chain: float = 0.3  # probability of requesting the next areas while still holding (hold-and-wait)


class RandomCourier:
    """A courier of the simulation: asks, holds, moves on, releases; yields when told it is a deadlock's yielder."""

    def __init__(self, cluster: Cluster, node: str, rng: random.Random, config: WorkloadConfig, log: SimLog):
        self.cluster = cluster
        self.node = node
        self.rng = rng
        self.config = config
        self.log = log
        self.pending: str | None = None
        self.active = True
        self.areas = sorted(cluster.conflicts.areas)

    @property
    def _instance(self) -> ReservationNode | None:
        return self.cluster.nodes.get(self.node) if self.active else None

    def begin(self) -> None:
        """Called at (re)start: reconcile (whatever the node still holds is released after a while), then work."""
        self._later(self.config.hold, self._step)
        self._watch()

    def _watch(self) -> None:
        """Every ``hold[1]`` s while this process runs: give up the recovering requests it is not physically in (a
        courier knows where it is; the votes alone cannot always resolve them, recovery.py)."""
        def run() -> None:
            if self._instance is not None:
                self._abandon_elsewhere()
                self._watch()

        self.cluster.loop.after(self.config.hold[1], run)

    def _abandon_elsewhere(self) -> None:
        instance = self._instance
        if instance is None:
            return
        occupied = self.cluster.unrecovered.get(self.node, frozenset())  # where it physically is, not held again
        for rid, areas in list(instance.recovering.items()):  # maybe held: but the courier knows it is not there
            if not areas & occupied and self._instance is not None:
                self.cluster.abandon(self.node, rid)

    def _later(self, span: tuple[float, float], action: Callable[[], None]) -> None:
        def run() -> None:
            if self._instance is not None:
                action()

        self.cluster.loop.after(self.rng.uniform(*span), run)

    def _pick(self) -> frozenset[str]:
        count = self.rng.randint(1, min(self.config.max_areas_per_request, len(self.areas)))
        return frozenset(self.rng.sample(self.areas, count))

    def _step(self) -> None:
        instance = self._instance
        if instance is None:
            return
        self._abandon_elsewhere()
        if self.pending is not None or self._instance is None:
            return
        budget_left = self.log.budget[self.node] > 0
        held = instance.held
        if budget_left and (not held or self.rng.random() < self.config.chain):
            self.log.budget[self.node] -= 1
            areas = self._pick()
            self.log.issued[self.node] = self.log.issued.get(self.node, 0) + 1
            self.pending = "?"
            rid = self.cluster.request(self.node, areas)
            if self.pending == "?":  # not resolved synchronously
                self.pending = rid
                self.log.open[rid] = self.cluster.loop.now
            return
        if held:
            self.cluster.release(self.node, held)
        if self.log.budget[self.node] > 0:
            self._later(self.config.think, self._step)

    def on_output(self, item: Output) -> None:
        """React to an output of this courier's node: move on after a grant, back out after a refusal, yield."""
        now = self.cluster.loop.now
        if isinstance(item, Granted):
            started = self.log.open.pop(item.request_id, now)
            self.log.time_to_grant.append(now - started)
            self.log.grants += 1
            if self.pending in (item.request_id, "?"):
                self.pending = None
            instance = self._instance
            if instance is not None:
                old = instance.held - item.areas

                def move_on() -> None:
                    if old and self._instance is not None:
                        self.cluster.release(self.node, old & self._instance.held)

                self._later((0.0, self.config.hold[0]), move_on)
                self._later(self.config.hold, self._step)
        elif isinstance(item, Refused):
            self.log.open.pop(item.request_id, None)
            self.log.refused[item.reason.split(":")[0]] += 1
            if self.pending in (item.request_id, "?"):
                self.pending = None
                instance = self._instance
                if instance is not None and instance.held:  # back out of what it held while waiting
                    self.cluster.release(self.node, instance.held)
                self._later(self.config.think, self._step)
        elif isinstance(item, Deadlock):
            self.log.deadlocks += 1
            if item.yielder == self.node and item.request_id == self.pending:
                self.cluster.withdraw(self.node, item.request_id)
        elif isinstance(item, Released):
            pass


@dataclass
class SimLog:
    """What the workload observed."""

    budget: dict[str, int] = field(default_factory=dict)
    issued: dict[str, int] = field(default_factory=dict)
    open: dict[str, float] = field(default_factory=dict)  # request id -> time requested
    time_to_grant: list[float] = field(default_factory=list)
    grants: int = 0
    deadlocks: int = 0
    lost_in_crash: int = 0  # requests whose process crashed before their record was persisted (released at restart)
    refused: Counter[str] = field(default_factory=Counter)


# ----------------------------------------------------------------------------------------------------- scenario
@dataclass(frozen=True)
class ScenarioConfig:
    """One seeded run: cluster shape, faults during ``[0, fault_until]``, then ``settle`` seconds fault-free."""

    nodes: tuple[int, int] = (3, 5)  # inclusive range
    committee: tuple[int, int] | None = None  # voter committee size range (None: every node votes)
    default_committee: bool = False  # the committee is `config.default_committee(roster)` (if no range is given)
    remove_voters: bool = True  # the operator's removal may take a voter (else only a node outside the committee)
    areas: tuple[int, int] = (2, 5)
    conflict_probability: float = 0.35
    net: NetConfig = _DEFAULT_NET
    workload: WorkloadConfig = WorkloadConfig()
    node: NodeConfig = field(default_factory=NodeConfig)
    fault_until: float = 1.0
    settle: float = 30.0
    crash_rate: float = 1.5  # crashes per second of fault phase (Poisson)
    partition_rate: float = 1.5
    removal_probability: float = 0.1  # per run: one courier is removed and force-released
    downtime: tuple[float, float] = (0.02, 0.4)
    amnesia_probability: float = 0.0  # per crash: the store loses every record (one node at a time; see SCENARIOS)
    rollback_probability: float = 0.0  # per crash (not wiped): the store is restored to a snapshot of its past
    snapshot_after: tuple[float, float] = (0.0, 0.3)  # s after each start: the snapshot a rollback restores
    partition_span: tuple[float, float] = (0.05, 0.5)


@dataclass
class SimResult:
    """The figures of one seeded run (`run_seed`); ``ok``: no violation, no liveness failure."""

    seed: int
    nodes: int
    areas: int
    violations: list[str]
    liveness: list[str]
    requests: int
    grants: int
    refused: dict[str, int]
    deadlocks: int
    time_to_grant: list[float]
    messages: int
    acquire_messages: int
    malformed: int
    events: int
    crashes: int
    partitions: int
    removed: list[str]
    voters: int = 0
    lost_in_crash: int = 0
    recovered: int = 0  # lazy requests found pending at a restart and recovered from the voters
    storage_faults: dict[str, int] = field(default_factory=dict)  # amnesia / rollback faults injected
    view_messages: int = 0  # occupancy views sent (planning only; not in ``messages``)

    @property
    def ok(self) -> bool:
        """No safety violation and no liveness failure."""
        return not self.violations and not self.liveness


def random_relation(rng: random.Random, count: int, probability: float) -> ConflictRelation:
    """``count`` areas ``A0…``, each pair conflicting with ``probability``."""
    areas = [f"A{i}" for i in range(count)]
    pairs = [(a, b) for i, a in enumerate(areas) for b in areas[i + 1 :] if rng.random() < probability]
    return ConflictRelation(areas, pairs)


def run_seed(seed: int, config: ScenarioConfig = ScenarioConfig()) -> SimResult:
    """Run one seeded scenario; safety is checked after every event, liveness at the end."""
    rng = random.Random(seed)
    n = rng.randint(*config.nodes)
    roster = [f"n{i}" for i in range(n)]
    relation = random_relation(rng, rng.randint(*config.areas), config.conflict_probability)
    voters = None
    if config.committee is not None:  # drawn only for committee families: the other families' seeds are unchanged
        low, high = config.committee
        voters = sorted(rng.sample(roster, rng.randint(min(low, n), min(high, n))))
    elif config.default_committee:
        drawn = default_committee(roster)
        voters = None if drawn is None else list(drawn)
    cluster = Cluster(roster, relation, random.Random(rng.random()), config.net, config.node, voters=voters)
    log = SimLog(budget=dict.fromkeys(roster, config.workload.requests_per_courier))
    couriers: dict[str, RandomCourier] = {}
    work_rng = random.Random(rng.random())

    def route(node: str, item: Output) -> None:
        courier = couriers.get(node)
        if courier is not None:
            courier.on_output(item)

    cluster.listeners.append(route)
    snapshots: dict[str, StoreState] = {}  # node -> the older state a rollback restores
    rollback_rng = random.Random(seed * 104729 + 31)  # its own stream: the other faults of a seed are unchanged

    def boot(node: str) -> None:
        if config.rollback_probability > 0:  # a backup / VM snapshot of its store, taken a little later
            def take() -> None:
                store = cluster.stores[node]
                if cluster.alive(node) and node not in cluster.lost and isinstance(store, MemoryStore):
                    snapshots[node] = store.snapshot()

            cluster.loop.after(rollback_rng.uniform(*config.snapshot_after), take)
        old = couriers.get(node)
        if old is not None:
            old.active = False
        courier = RandomCourier(cluster, node, work_rng, config.workload, log)
        couriers[node] = courier
        cluster.start(node)
        for rid in cluster.nodes[node].ghost_requests:  # died with the crashed process before it was persisted
            if log.open.pop(rid, None) is not None:
                log.lost_in_crash += 1
        courier.begin()

    def crash(node: str) -> None:
        old = couriers.get(node)
        if old is not None:
            old.active = False
            if old.pending not in (None, "?"):
                pass  # resolved as Refused("restarted") when the node restarts
        cluster.crash(node)

    for node in roster:
        boot(node)

    crashes = partitions = 0
    fault_rng = random.Random(rng.random())
    storage_rng = random.Random(seed * 7919 + 17)  # its own stream: the other faults of a seed are unchanged
    storage_faults: Counter[str] = Counter()
    t = 0.0
    while config.crash_rate > 0:
        t += fault_rng.expovariate(config.crash_rate)
        if t >= config.fault_until:
            break
        crashes += 1

        def do_crash(at_seed: float = fault_rng.random(), down: float = fault_rng.uniform(*config.downtime)):
            live = [x for x in roster if cluster.alive(x)]
            if not live:
                return
            victim = live[int(at_seed * len(live))]
            crash(victim)
            # One lost store at a time, none in a run with a removal, and never the store of a committee of one:
            # what only a removed voter and a lost store knew, or only the sole voter's store, is gone for good
            # (docs/protocol.md "Lost state", known limits).
            sole_voter = voters is not None and voters == [victim]
            wipe = storage_rng.random() < config.amnesia_probability and not removed and not sole_voter
            if wipe and not cluster.lost - {victim}:
                storage_faults["amnesia"] += 1
                cluster.wipe(victim)
                if victim in operators:  # its force-release was lost with its store: the operator issues it again
                    operators.remove(victim)
                    cluster.loop.after(0.05, reissue[0])
                for rid in [r for r in log.open if r.rpartition("#")[0] == victim]:  # died with its records
                    del log.open[rid]
                    log.lost_in_crash += 1
            elif (
                not wipe and victim in snapshots and not removed and not sole_voter and not cluster.lost - {victim}
                and rollback_rng.random() < config.rollback_probability
            ):
                storage_faults["rollback"] += 1
                cluster.rollback(victim, snapshots.pop(victim))
                if victim in operators:  # a force-release issued after the snapshot is lost with it: issued again
                    operators.remove(victim)
                    cluster.loop.after(0.05, reissue[0])
                for rid in [r for r in log.open if r.rpartition("#")[0] == victim]:  # their caller died
                    del log.open[rid]
                    log.lost_in_crash += 1
            restart_at = min(cluster.loop.now + down, config.fault_until)
            cluster.loop.at(restart_at, lambda: victim in cluster.removed or cluster.alive(victim) or boot(victim))

        cluster.loop.at(t, do_crash)
    t = 0.0
    while config.partition_rate > 0:
        t += fault_rng.expovariate(config.partition_rate)
        if t >= config.fault_until:
            break
        partitions += 1
        shuffled = roster[:]
        fault_rng.shuffle(shuffled)
        cut = fault_rng.randint(1, n - 1)
        sides = [set(shuffled[:cut]), set(shuffled[cut:])]
        span = fault_rng.uniform(*config.partition_span)
        cluster.loop.at(t, lambda sides=sides: cluster.network.partition(sides))
        cluster.loop.at(min(t + span, config.fault_until), cluster.network.heal)
    removed: list[str] = []
    operators: list[str] = []  # nodes where the operator issued a force-release
    reissue: list[Callable[[], None]] = []
    victim = fault_rng.choice(roster) if fault_rng.random() < config.removal_probability else None
    if victim is not None and voters is not None and victim in voters and len(voters) - 1 < len(voters) // 2 + 1:
        # Removing this voter forever would leave no majority of the committee: liveness is then impossible by
        # design (see docs/protocol.md), so remove a non-voter instead, if there is one.
        others = [x for x in roster if x not in voters]
        victim = fault_rng.choice(others) if others else None
    if victim is not None and not config.remove_voters and (voters is None or victim in voters):
        others = [x for x in roster if voters is not None and x not in voters]  # lazy held: see SCENARIOS
        victim = fault_rng.choice(others) if others else None
    if victim is not None:
        removed.append(victim)
        when = fault_rng.uniform(0, config.fault_until)

        def do_remove() -> None:
            crash(victim)
            cluster.remove(victim)
            log.budget[victim] = 0

            def operator() -> None:
                live = [x for x in roster if cluster.alive(x)]
                if live:
                    cluster.force_release(live[0], victim)
                    operators.append(live[0])
                else:
                    cluster.loop.after(0.05, operator)

            reissue.append(operator)

            # The operator acts once the removed courier's last messages have drained from the network.
            cluster.loop.after(2 * config.net.delay_max + 0.05, operator)

        cluster.loop.at(when, do_remove)

    def end_faults() -> None:
        cluster.network.heal()
        for node in roster:
            if node not in cluster.removed and not cluster.alive(node):
                boot(node)

    cluster.loop.at(config.fault_until, end_faults)
    end = config.fault_until + config.settle
    cluster.run_until(end)

    liveness: list[str] = []
    for node in roster:
        if node in cluster.removed:
            continue
        instance = cluster.nodes.get(node)
        if instance is None:
            liveness.append(f"{node} is not running at the end")
            continue
        if log.budget[node] > 0:
            liveness.append(f"{node} still had {log.budget[node]} requests to make")
        if instance.pending_requests():
            liveness.append(f"{node} still waits for {sorted(instance.pending_requests())}")
        if instance.held:
            liveness.append(f"{node} still holds {sorted(instance.held)}")
        if instance.voter_grants():
            liveness.append(f"voter {node} still grants {sorted(instance.voter_grants())}")
        snap = instance.snapshot()
        if snap["voter_queue"]:
            liveness.append(f"voter {node} still queues {[q['request_id'] for q in snap['voter_queue']]}")
        if snap["releasing"]:
            liveness.append(f"{node} still releasing {snap['releasing']}")
    liveness.extend(_views_converged(cluster, voters))
    unresolved = [rid for rid in log.open if rid.rpartition("#")[0] not in cluster.removed]
    if unresolved:
        liveness.append(f"requests never granted nor refused: {sorted(unresolved)}")
    totals = cluster.total_counters()
    return SimResult(
        seed=seed,
        nodes=n,
        areas=len(relation.areas),
        violations=cluster.violations,
        liveness=liveness,
        requests=sum(log.issued.values()),
        grants=log.grants,
        refused=dict(log.refused),
        deadlocks=log.deadlocks,
        time_to_grant=log.time_to_grant,
        messages=totals["sent"] - totals["sent_view"],
        acquire_messages=sum(totals[f"sent_{tag}"] for tag in ACQUIRE_TAGS),
        malformed=totals["malformed"],
        events=cluster.loop.events,
        crashes=crashes,
        partitions=partitions,
        removed=removed,
        voters=len(voters) if voters is not None else n,
        lost_in_crash=log.lost_in_crash,
        recovered=totals["recovering"],
        storage_faults=dict(storage_faults),
        view_messages=totals["sent_view"],
    )


def _run_task(task: tuple[int, ScenarioConfig]) -> SimResult:
    logging.getLogger("minifab.protocol").setLevel(logging.ERROR)  # simulated operators warn by the hundred
    return run_seed(*task)


def run_seeds(tasks: Sequence[tuple[int, ScenarioConfig]], jobs: int = 1) -> Iterator[SimResult]:
    """`run_seed` for every ``(seed, config)`` of ``tasks``, yielded in task order as they finish; ``jobs`` > 1: in
    that many worker processes (spawned: a run depends only on its seed and config, so the results are the same)."""
    if jobs <= 1 or len(tasks) < 2:
        yield from (run_seed(*task) for task in tasks)
        return
    with multiprocessing.get_context("spawn").Pool(min(jobs, len(tasks))) as pool:
        yield from pool.imap(_run_task, tasks, chunksize=max(1, min(64, len(tasks) // (8 * jobs))))


def _views_converged(cluster: Cluster, voters: list[str] | None) -> list[str]:
    """At the end (everything released): every running node outside the committee plans with views of running,
    voting committee members (some: the network still loses messages, so one voter's last refreshes may all have
    been lost), and they show nothing held or waiting."""
    if voters is None:
        return []
    voting = {v for v in voters if v in cluster.nodes and not cluster.nodes[v].lost_state
              and not cluster.nodes[v].checking_state}
    problems = []
    for node, instance in sorted(cluster.nodes.items()):
        if instance.is_voter:
            continue
        sources = set(instance.occupancy_sources)
        if not sources or not sources <= voting:
            problems.append(f"{node} plans with the views of {sorted(sources)}, not of the voting committee"
                            f" {sorted(voting)}")
        elif instance.occupancy_view() != ((), ()):
            problems.append(f"{node}'s occupancy view did not converge: {instance.occupancy_view()}")
    return problems


def uncontended_messages(nodes: int, acquisitions: int = 10, voters: int | None = None) -> tuple[float, float]:
    """Messages per acquisition and per full cycle (with release) for one courier alone on a lossless network.

    ``voters``: committee size (the last ``voters`` nodes, so the requester ``n0`` is not a voter unless every node
    is): 2·voters messages per acquisition instead of 2(N−1)."""
    relation = ConflictRelation(["A"])
    roster = [f"n{i}" for i in range(nodes)]
    committee = None if voters is None else roster[nodes - voters :]
    cluster = Cluster(roster, relation, random.Random(0), NetConfig(drop=0.0, duplicate=0.0), voters=committee)
    for node in roster:
        cluster.start(node)
    acquire = 0
    total = 0
    for _ in range(acquisitions):
        before = cluster.total_counters()
        cluster.request("n0", frozenset({"A"}))
        cluster.run_until(cluster.loop.now + 0.1)
        middle = cluster.total_counters()
        if cluster.nodes["n0"].held != {"A"}:
            raise SimulationError("uncontended acquisition did not complete")
        cluster.release("n0", frozenset({"A"}))
        cluster.run_until(cluster.loop.now + 0.1)
        after = cluster.total_counters()
        acquire += middle["sent"] - middle["sent_view"] - before["sent"] + before["sent_view"]
        total += after["sent"] - after["sent_view"] - before["sent"] + before["sent_view"]
    return acquire / acquisitions, total / acquisitions


def uncontended_view_messages(nodes: int, voters: int, acquisitions: int = 10, spacing: float = 0.1) -> float:
    """Occupancy views sent per acquisition cycle (request, grant, release) of one courier alone on a lossless
    network, cycles ``spacing`` s apart (the 1 s refreshes included): about 2·(N−K) from the changes — each voter
    sends to its share of the N−K nodes outside the committee once per change, a grant and a release — plus
    K·(N−K)·``spacing`` of refreshes (the coalescing, ``view_interval``, only matters under load)."""
    relation = ConflictRelation(["A"])
    roster = [f"n{i}" for i in range(nodes)]
    cluster = Cluster(roster, relation, random.Random(0), NetConfig(drop=0.0, duplicate=0.0),
                      voters=roster[nodes - voters :])
    for node in roster:
        cluster.start(node)
    cluster.run_until(spacing)
    before = cluster.total_counters()["sent_view"]
    for _ in range(acquisitions):
        cluster.request("n0", frozenset({"A"}))
        cluster.run_until(cluster.loop.now + spacing / 2)
        cluster.release("n0", frozenset({"A"}))
        cluster.run_until(cluster.loop.now + spacing / 2)
    return (cluster.total_counters()["sent_view"] - before) / acquisitions


AMNESIA = 0.15
"""Per crash, the probability that the store is wiped too, in the families where amnesia is exercised."""
ROLLBACK = 0.15
"""Per crash (of a store not wiped), the probability that the store is rolled back to an older snapshot."""

_STORAGE_FAULTS: dict[str, float] = {"amnesia_probability": AMNESIA, "rollback_probability": ROLLBACK}

SCENARIOS: dict[str, ScenarioConfig] = {
    "default": ScenarioConfig(**_STORAGE_FAULTS),
    "clean": ScenarioConfig(
        crash_rate=0.0, partition_rate=0.0, removal_probability=0.0, net=NetConfig(drop=0.0, duplicate=0.0)
    ),
    "contended": ScenarioConfig(
        nodes=(5, 7), areas=(1, 3), workload=WorkloadConfig(chain=0.6, requests_per_courier=4), **_STORAGE_FAULTS
    ),
    "lossy": ScenarioConfig(net=NetConfig(drop=0.4, duplicate=0.3, delay_max=0.1), settle=90.0, **_STORAGE_FAULTS),
    "faulty": ScenarioConfig(
        crash_rate=6.0, partition_rate=6.0, removal_probability=0.3, fault_until=2.0, **_STORAGE_FAULTS
    ),
    "committee": ScenarioConfig(nodes=(4, 9), committee=(1, 5), **_STORAGE_FAULTS),
    "committee_contended": ScenarioConfig(
        nodes=(5, 8), committee=(3, 5), areas=(1, 3), workload=WorkloadConfig(chain=0.6, requests_per_courier=4),
        **_STORAGE_FAULTS,
    ),
    # lazy "held" (NodeConfig.lazy_held): restarts recover requests from the voters. No removals: with a voter gone
    # for good a recovery can stall (liveness only), see docs/protocol.md "Lazy held".
    "lazy": ScenarioConfig(node=NodeConfig(lazy_held=True), crash_rate=4.0, removal_probability=0.0, **_STORAGE_FAULTS),
    "lazy_committee": ScenarioConfig(
        nodes=(4, 9), committee=(1, 5), node=NodeConfig(lazy_held=True), crash_rate=4.0, removal_probability=0.0,
        **_STORAGE_FAULTS,
    ),
    # thrifty requests (a quorum first, the rest on retransmission), with and without a committee
    "thrifty": ScenarioConfig(node=NodeConfig(thrifty=True), **_STORAGE_FAULTS),
    # the defaults the agents layer runs: a committee of `default_committee` (every node when there are at most 5),
    # lazy held and thrifty, every fault. Removals take only nodes outside the committee: with lazy held a voter gone
    # for good can stall a recovery (liveness, never safety; docs/protocol.md "Lazy held").
    "defaults": ScenarioConfig(
        nodes=(3, 12), default_committee=True, node=NodeConfig(lazy_held=True, thrifty=True), crash_rate=4.0,
        remove_voters=False, **_STORAGE_FAULTS,
    ),
    "thrifty_committee": ScenarioConfig(
        nodes=(4, 9), committee=(3, 5), node=NodeConfig(thrifty=True, lazy_held=True), removal_probability=0.0,
        **_STORAGE_FAULTS,
    ),
}
"""Named scenario families; ``mixed`` (see :func:`scenario_for`) rotates through them by seed."""


def scenario_for(profile: str, seed: int) -> tuple[str, ScenarioConfig]:
    """The scenario a soak ``profile`` runs for ``seed`` (``mixed``: every family in turn)."""
    if profile == "mixed":
        names = sorted(SCENARIOS)
        name = names[seed % len(names)]
        return name, SCENARIOS[name]
    if profile not in SCENARIOS:
        raise ProtocolError(f"unknown soak profile {profile!r}: choose one of mixed, {', '.join(sorted(SCENARIOS))}")
    return profile, SCENARIOS[profile]
