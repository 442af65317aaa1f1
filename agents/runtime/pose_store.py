"""The courier's persisted physical state (docs/agents.md "Restart and recovery").

The simulated courier lives inside its agent process. When the process dies, the courier's drive brings it to rest
with its safety stop: the stop controller Φ_S of the active area (`minifab.control.stop.StopController`, a stop
inside that area's convex domain). The agent persists, at 20 Hz and before every release it sends, a `PhysicalState`:
the pose, velocity and active area of the last control tick, the rest pose that safety stop reaches from there, and
the mission in progress. A restarted agent "senses" the courier at that rest pose (a real courier would read its
position sensor instead), takes its held areas from the protocol node's SQLite store, and carries on.

The file is small JSON written to a temporary file and renamed (atomic on POSIX), so a kill never leaves it torn.
At start the pose and the node's holdings are checked against each other (`holdings_disagreement`): a lost file
while the store holds areas, or a pose in an area the store does not hold, keeps the courier still (docs/protocol.md
"Hostile input, wire versions and identities").
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from minifab.agents.errors import InputError

FORMAT = 1


@dataclass(frozen=True)
class PhysicalState:
    """What a restarted agent needs from the last life of its courier."""

    t: float
    x: tuple[float, float, float]
    v: tuple[float, float, float]
    rest: tuple[float, float, float]  # where the drive's safety stop brings the courier to rest from (x, v)
    area: str | None  # the area whose controller was active
    target: str | None  # the mission in progress (station id), if any
    station: str | None  # the station the courier stood at, if any
    missions_started: int = 0  # missions handed out by the mission source so far
    missions_done: int = 0
    incarnation: int = 1  # lives of this agent (1 = first start)


def state_path(db: str | Path) -> Path:
    """The physical-state file kept beside the protocol node's SQLite file."""
    db = Path(db)
    return db.with_name(db.name + ".courier.json")


def save_state(path: Path, state: PhysicalState) -> None:
    """Write ``state`` atomically (a temporary file renamed over ``path``)."""
    data = {"format": FORMAT, **asdict(state)}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, separators=(",", ":")), encoding="utf-8")
    os.replace(tmp, path)


def _triple(data: dict, key: str, path: Path) -> tuple[float, float, float]:
    value = data.get(key)
    if not (isinstance(value, list) and len(value) == 3 and all(isinstance(c, int | float) and math.isfinite(c)
                                                                  for c in value)):
        raise InputError(f"{path}: key {key!r}: must be 3 finite numbers, got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def load_state(path: Path) -> PhysicalState | None:
    """The persisted state, or None if the courier never ran (no file)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as error:
        raise InputError(f"{path}: cannot read the courier's persisted state: {error.strerror}") from None
    try:
        data = json.loads(text)
    except ValueError as error:
        raise InputError(f"{path}: the courier's persisted state is not JSON: {error}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: not a courier state file of format {FORMAT}")
    optional = {}
    for key in ("area", "target", "station"):
        value = data.get(key)
        if value is not None and not (isinstance(value, str) and value):
            raise InputError(f"{path}: key {key!r}: must be an id or null, got {value!r}")
        optional[key] = value
    counts = {}
    for key in ("missions_started", "missions_done", "incarnation"):
        value = data.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise InputError(f"{path}: key {key!r}: must be an integer ≥ 0, got {value!r}")
        counts[key] = value
    t = data.get("t")
    if isinstance(t, bool) or not isinstance(t, int | float):
        raise InputError(f"{path}: key 't': must be a number, got {t!r}")
    return PhysicalState(float(t), _triple(data, "x", path), _triple(data, "v", path), _triple(data, "rest", path),
                         **optional, **counts)


def holdings_disagreement(path: Path, persisted: PhysicalState | None, held: frozenset[str], db: Path) -> str | None:
    """Why the persisted pose and the node's holdings disagree at start, or None if they agree.

    They agree when the courier never ran (no file, nothing held) or when the area the courier was in is held. A
    lost file while the store holds areas, or a pose in an area the store does not hold, is a disagreement: the
    courier must not move (it may stand anywhere in what it holds, or in an area nobody reserved for it)."""
    if persisted is None:
        if held:
            return (f"{path}: no persisted pose, but the node's store {db} holds {sorted(held)}: the courier stands "
                    f"somewhere in them; it keeps them and does not move until an operator places it")
        return None
    if persisted.area is not None and persisted.area not in held:
        return (f"{path}: the persisted pose is in area {persisted.area!r}, but the node's store {db} holds "
                f"{sorted(held)}: the courier keeps what it holds and does not move until an operator acts")
    return None
