"""Parsing of the `[courier]` and `[controller]` TOML tables shared by scenario and layout files."""

from __future__ import annotations

import math
from collections.abc import Mapping

from minifab.agents.errors import InputError
from minifab.control.envelope import Envelope
from minifab.control.errors import ControlError
from minifab.control.params import DEFAULT_PARAMS, ControllerParams

COURIER_CONTROL_KEYS = {"faces", "velocity_norm"}
CONTROLLER_KEYS = {"k", "alpha", "vstar", "field", "eps_s"}


def check_keys(table: Mapping, allowed: set[str], where: str) -> None:
    """Refuse keys not in `allowed`, naming them and the known ones."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        known = ", ".join(sorted(allowed))
        raise InputError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} (known: {known})")


def number(value, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{where}: must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise InputError(f"{where}: must be > 0, got {value!r}")
    return float(value)


def vector(value, where: str, length: int, *, positive: bool = False) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != length:
        raise InputError(f"{where}: must be a list of {length} numbers, got {value!r}")
    return tuple(number(v, f"{where}[{i}]", positive=positive) for i, v in enumerate(value))


def parse_envelope(courier: Mapping, where: str) -> Envelope:
    """The acceleration envelope from `[courier] faces` (12 rows of 3 numbers, s²/m and s²/rad), else Table 1."""
    if "faces" not in courier:
        return DEFAULT_PARAMS.envelope
    faces = courier["faces"]
    if not isinstance(faces, list) or len(faces) != 12:
        got = len(faces) if isinstance(faces, list) else repr(faces)
        raise InputError(f"{where}.faces: must list the 12 faces q_i of eq. (4), got {got}")
    rows = tuple(vector(row, f"{where}.faces[{i}]", 3) for i, row in enumerate(faces))
    try:
        return Envelope(rows)
    except ControlError as error:
        raise InputError(f"{where}.faces: {error}") from None


def parse_params(courier: Mapping, controller: Mapping, file: str) -> ControllerParams:
    """ControllerParams from the `[courier]` and `[controller]` tables (missing keys: Table 1 defaults)."""
    check_keys(controller, CONTROLLER_KEYS, f"{file} [controller]")
    envelope = parse_envelope(courier, f"{file} [courier]")
    kwargs: dict = {"envelope": envelope}
    if "velocity_norm" in courier:
        kwargs["velocity_norm"] = vector(courier["velocity_norm"], f"{file} [courier].velocity_norm", 3, positive=True)
    if "k" in controller:
        kwargs["k"] = number(controller["k"], f"{file} [controller].k", positive=True)
    for key in ("alpha", "vstar"):
        if key in controller:
            kwargs[key] = vector(controller[key], f"{file} [controller].{key}", 3, positive=True)
    if "eps_s" in controller:
        kwargs["eps_s"] = number(controller["eps_s"], f"{file} [controller].eps_s", positive=True)
    if "field" in controller:
        if not isinstance(controller["field"], str):
            raise InputError(f"{file} [controller].field: must be a string such as \"paper\"")
        kwargs["field"] = controller["field"]
    try:
        return ControllerParams(**kwargs)
    except ControlError as error:
        raise InputError(f"{file}: {error}") from None
