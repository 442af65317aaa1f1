"""Parsing of the `[courier]` and `[controller]` TOML tables shared by scenario and layout files."""

from __future__ import annotations

from collections.abc import Mapping

from minifab.control.envelope import Envelope
from minifab.control.errors import ControlError
from minifab.control.field import FIELD_KINDS
from minifab.control.params import DEFAULT_PARAMS, ControllerParams
from minifab.layouts.errors import LayoutError
from minifab.layouts.validation import CONTROLLER_RANGES, finite, shown

__all__ = [
    "CONTROLLER_KEYS",
    "COURIER_CONTROL_KEYS",
    "FIELD_CHOICES",
    "bounded",
    "check_keys",
    "number",
    "parse_envelope",
    "parse_params",
    "vector",
]

#: The `[courier]` keys of the controller (the envelope's faces and the velocity norm), and the `[controller]` keys.
COURIER_CONTROL_KEYS = {"faces", "velocity_norm"}
CONTROLLER_KEYS = {"k", "alpha", "vstar", "field", "eps_s"}
#: `[controller] field`: a field family, or "auto" (the fastest family that certifies each area, see `certify`).
FIELD_CHOICES = (*FIELD_KINDS, "auto")


def check_keys(table: Mapping, allowed: set[str], where: str) -> None:
    """Refuse keys not in `allowed`, naming them and the known ones.

    Parameters
    ----------
    table : Mapping
        The TOML table read.
    allowed : set of str
        The keys it may hold.
    where : str
        The table's name in errors, e.g. ``"scenario.toml [run]"``.

    Raises
    ------
    LayoutError
        If the table holds a key not in `allowed`.
    """
    unknown = sorted(set(table) - allowed)
    if unknown:
        known = ", ".join(sorted(allowed))
        raise LayoutError(f"{where}: unknown key(s) {', '.join(map(shown, unknown))} (known: {known})")


def number(value, where: str, *, positive: bool = False) -> float:
    """A finite number (not a bool) from a TOML value, as a float.

    Parameters
    ----------
    value : object
        The TOML value.
    where : str
        Its name in errors, e.g. ``"scenario.toml [run].duration"``.
    positive : bool, optional
        Whether the number must be > 0.

    Returns
    -------
    float
        The number.

    Raises
    ------
    LayoutError
        If the value is not a finite number, or not > 0 when `positive`.
    """
    if not finite(value):
        raise LayoutError(f"{where}: must be a finite number, got {shown(value)}")
    if positive and not value > 0:
        raise LayoutError(f"{where}: must be > 0, got {shown(value)}")
    return float(value)


def vector(value, where: str, length: int, *, positive: bool = False) -> tuple[float, ...]:
    """A list of `length` finite numbers from a TOML value, as a tuple of floats.

    Parameters
    ----------
    value : object
        The TOML value.
    where : str
        Its name in errors; an element is named ``where[i]``.
    length : int
        The number of elements required.
    positive : bool, optional
        Whether every element must be > 0.

    Returns
    -------
    tuple of float
        The numbers.

    Raises
    ------
    LayoutError
        If the value is not a list of `length` finite numbers (each > 0 when `positive`).
    """
    if not isinstance(value, list) or len(value) != length:
        raise LayoutError(f"{where}: must be a list of {length} numbers, got {shown(value)}")
    return tuple(number(v, f"{where}[{i}]", positive=positive) for i, v in enumerate(value))


def bounded(values: tuple[float, ...], key: str, where: str) -> tuple[float, ...]:
    """Check numbers against their documented range `CONTROLLER_RANGES[key]` (low exclusive, high inclusive;
    `faces`: |q| ≤ high).

    Parameters
    ----------
    values : tuple of float
        The numbers read.
    key : str
        Their key in `CONTROLLER_RANGES` (``"k"``, ``"alpha"``, ``"vstar"``, ``"velocity_norm"``, ``"eps_s"``,
        ``"faces"``).
    where : str
        Their name in errors; an element is named ``where[i]`` when there are several.

    Returns
    -------
    tuple of float
        `values`, unchanged.

    Raises
    ------
    LayoutError
        If a number lies outside the range (the message gives the range and its unit).
    """
    low, high, unit = CONTROLLER_RANGES[key]
    for i, value in enumerate(values):
        ok = abs(value) <= high if key == "faces" else low < value <= high
        if not ok:
            name = f"{where}[{i}]" if len(values) > 1 else where
            span = f"[{-high:g}, {high:g}]" if key == "faces" else f"({low:g}, {high:g}]"
            raise LayoutError(f"{name}: must lie in {span} ({unit}), got {value!r}")
    return values


def parse_envelope(courier: Mapping, where: str) -> Envelope:
    """The acceleration envelope from `[courier] faces` (12 rows of 3 numbers, s²/m and s²/rad), else Table 1.

    Parameters
    ----------
    courier : Mapping
        The `[courier]` table.
    where : str
        Its name in errors, e.g. ``"scenario.toml [courier]"``.

    Returns
    -------
    Envelope
        The envelope Υ of eq. (4) with the faces q_i given, or the default (Table 1) if `faces` is absent.

    Raises
    ------
    LayoutError
        If `faces` is not 12 rows of 3 finite numbers, or the envelope rejects them.
    """
    if "faces" not in courier:
        return DEFAULT_PARAMS.envelope
    faces = courier["faces"]
    if not isinstance(faces, list) or len(faces) != 12:
        got = len(faces) if isinstance(faces, list) else repr(faces)
        raise LayoutError(f"{where}.faces: must list the 12 faces q_i of eq. (4), got {got}")
    rows = tuple(bounded(vector(row, f"{where}.faces[{i}]", 3), "faces", f"{where}.faces[{i}]")
                 for i, row in enumerate(faces))
    try:
        return Envelope(rows)
    except ControlError as error:
        raise LayoutError(f"{where}.faces: {error}") from None


def parse_params(courier: Mapping, controller: Mapping, file: str) -> ControllerParams:
    """ControllerParams from the `[courier]` and `[controller]` tables (missing keys: Table 1 defaults; every value
    within its documented range, `minifab.layouts.validation.CONTROLLER_RANGES`).

    Parameters
    ----------
    courier : Mapping
        The `[courier]` table (only `faces` and `velocity_norm` are read; its other keys are not checked here).
    controller : Mapping
        The `[controller]` table: `k`, `alpha`, `vstar`, `field`, `eps_s`.
    file : str
        The file's name in errors.

    Returns
    -------
    ControllerParams
        The controller parameters.

    Raises
    ------
    LayoutError
        If a key is unknown or a value breaks its rule, or `ControllerParams` rejects the combination.
    """
    check_keys(controller, CONTROLLER_KEYS, f"{file} [controller]")
    envelope = parse_envelope(courier, f"{file} [courier]")
    kwargs: dict = {"envelope": envelope}
    if "velocity_norm" in courier:
        where = f"{file} [courier].velocity_norm"
        kwargs["velocity_norm"] = bounded(vector(courier["velocity_norm"], where, 3, positive=True), "velocity_norm",
                                          where)
    for key in ("k", "eps_s"):
        if key in controller:
            where = f"{file} [controller].{key}"
            kwargs[key] = bounded((number(controller[key], where, positive=True),), key, where)[0]
    for key in ("alpha", "vstar"):
        if key in controller:
            where = f"{file} [controller].{key}"
            kwargs[key] = bounded(vector(controller[key], where, 3, positive=True), key, where)
    if "field" in controller:
        if not isinstance(controller["field"], str):
            raise LayoutError(f"{file} [controller].field: must be a string such as \"paper\"")
        if controller["field"] not in FIELD_CHOICES:
            raise LayoutError(f"{file} [controller].field: {shown(controller['field'])} is not one of "
                              f"{', '.join(map(repr, FIELD_CHOICES))}")
        kwargs["field"] = controller["field"]
    try:
        return ControllerParams(**kwargs)
    except ControlError as error:
        raise LayoutError(f"{file}: {error}") from None
