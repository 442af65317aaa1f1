"""Reading user TOML files safely and the physical bounds of layout and scenario values (docs/layout-format.md,
"Bounds"; docs/scenario-format.md, "Bounds").

`read_toml_file(path, kind)` (`read_text_file`, then `parse_toml_text`) turns *any* file into a parsed document or a
`LayoutError` naming the file and the rule: missing, unreadable or a directory, larger than `MAX_FILE_BYTES`, not
UTF-8 (with the line and column of the first bad byte), TOML syntax (line and column), nesting too deep, integers
too long to convert. `finite(value)` is the one test for "a finite number" (bools excluded; integers too large for
a float are not finite). `shown(value)` is a value as errors quote it: its repr, cut to `SHOWN_CHARS`, so a message
stays one short line.

The bounds are physical: the courier's θ must keep motor force (the skew derating f(θ) of §2 reaches zero at
θ₀ = 1.8°, `minifab.control.motors.SKEW_ZERO`; `minifab.control.plant.derated_envelope` refuses |θ| ≥ θ₀ the
same way), coordinates lie within `PLATEN_EXTENT` of the origin, footprints are at most `MAX_FOOTPRINT`, the
controller's parameters lie in `CONTROLLER_RANGES`, and a run lasts at most `MAX_RUN_SECONDS` unless allowed long.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

from minifab.control.motors import SKEW_ZERO
from minifab.layouts.errors import LayoutError

__all__ = [
    "CONTROLLER_RANGES",
    "MAX_DWELL",
    "MAX_FILE_BYTES",
    "MAX_FOOTPRINT",
    "MAX_LONG_RUN_STEPS",
    "MAX_RUN_SECONDS",
    "MAX_SPEED",
    "PLATEN_EXTENT",
    "SHOWN_CHARS",
    "finite",
    "parse_toml_text",
    "read_text_file",
    "read_toml_file",
    "shown",
    "theta_problem",
]

#: Largest layout or scenario file read (bytes): a generated 100 × 100 grid (10,000 areas) is about 1 MB.
MAX_FILE_BYTES = 32 * 1024 * 1024
#: Every coordinate (tiles, polygon vertices, poses, goals) lies in [−PLATEN_EXTENT, PLATEN_EXTENT] (m).
PLATEN_EXTENT = 1000.0
#: Largest footprint side (m).
MAX_FOOTPRINT = 10.0
#: Largest station dwell (s).
MAX_DWELL = 3600.0
#: Largest start speed per component (m/s, m/s, rad/s) of a scenario.
MAX_SPEED = 100.0
#: Longest scenario run (s) unless `[run] allow_long = true`.
MAX_RUN_SECONDS = 3600.0
#: The most steps (duration / control_period) a scenario run may take, long or not.
MAX_LONG_RUN_STEPS = 5e7
#: The controller parameters' ranges (low, high), low exclusive, high inclusive, per `[controller]`/`[courier]` key;
#: the ranges hold Table 1 (k = 800 1/s, α = [0.05, 0.02, 0.01], V* = [1, 1, 0.5], V = [1, 1, 4], ε_s = 1e-4 s).
CONTROLLER_RANGES: Mapping[str, tuple[float, float, str]] = MappingProxyType({
    "k": (0.0, 1e5, "1/s"),
    "alpha": (0.0, 10.0, "m, m, rad"),
    "vstar": (0.0, 100.0, "m/s, m/s, rad/s"),
    "velocity_norm": (0.0, 1e6, "s²/m², s²/m², s²/rad²"),
    "eps_s": (0.0, 1.0, "s"),
    "faces": (-1e6, 1e6, "s²/m, s²/rad"),
})
#: Characters of a value's repr quoted in an error.
SHOWN_CHARS = 60


def shown(value: Any) -> str:
    """A value as errors quote it: its repr, cut to `SHOWN_CHARS` characters (never more than one line).

    Parameters
    ----------
    value : object
        The value.

    Returns
    -------
    str
        ``repr(value)``, ending in ``…`` when cut.
    """
    try:
        text = repr(value)
    except (RecursionError, ValueError):  # deeply nested lists; ints too long to print
        text = f"<{type(value).__name__}>"
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 1] + "…"


def finite(value: Any) -> bool:
    """Whether a TOML value is a finite number (int or float, not bool, and representable as a float).

    Parameters
    ----------
    value : object
        The value.

    Returns
    -------
    bool
        True for finite ints and floats whose magnitude fits a float.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def theta_problem(theta: tuple[float, float], zero: float = SKEW_ZERO) -> str | None:
    """Why a θ range does not keep motor force, or None: it must lie strictly inside (−θ₀, θ₀).

    Parameters
    ----------
    theta : tuple of (float, float)
        The range [θ_min, θ_max] (rad).
    zero : float, optional
        θ₀ (rad), where the skew derating reaches zero (§2; default 1.8°).

    Returns
    -------
    str or None
        The rule broken, with the numbers, or None if |θ_min|, |θ_max| < θ₀.
    """
    if -zero < theta[0] and theta[1] < zero:
        return None
    return (f"range {list(theta)} must lie strictly inside ±{zero:.6g} rad (±{math.degrees(zero):.4g}°), where the "
            "motors' force drops to zero (skew derating, §2)")


def read_toml_file(path: str | Path, kind: str) -> dict:
    """Parse a user's TOML file; every failure is a `LayoutError` naming the file and the rule broken.

    Parameters
    ----------
    path : str or Path
        The file.
    kind : str
        What the file is, in errors (e.g. ``"layout"``, ``"scenario"``).

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    LayoutError
        If `read_text_file` or `parse_toml_text` refuses the file.
    """
    return parse_toml_text(read_text_file(path, kind), str(path), kind)


def read_text_file(path: str | Path, kind: str) -> str:
    """The text of a user's file; every failure is a `LayoutError` naming the file and the rule broken.

    Parameters
    ----------
    path : str or Path
        The file (UTF-8).
    kind : str
        What the file is, in errors (e.g. ``"layout"``).

    Returns
    -------
    str
        The file's text.

    Raises
    ------
    LayoutError
        If the file is missing, a directory, unreadable, larger than `MAX_FILE_BYTES` or not UTF-8 (the line and
        column of the first bad byte are named).
    """
    path = Path(path)
    try:
        if path.is_dir():
            raise LayoutError(f"{path}: cannot read {kind} file: it is a directory")
        with path.open("rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as error:
        raise LayoutError(f"{path}: cannot read {kind} file: {error.strerror or error}") from None
    if len(data) > MAX_FILE_BYTES:
        raise LayoutError(f"{path}: {kind} file larger than {MAX_FILE_BYTES} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        line = data.count(b"\n", 0, error.start) + 1
        column = error.start - (data.rfind(b"\n", 0, error.start) + 1) + 1
        raise LayoutError(f"{path}: line {line}, column {column}: {kind} file is not UTF-8 text "
                          f"(byte 0x{data[error.start]:02x})") from None


def parse_toml_text(text: str, name: str, kind: str) -> dict:
    """Parse TOML text (see `read_toml_file`); `name` names it in errors.

    Parameters
    ----------
    text : str
        The TOML text.
    name : str
        The file's name in errors.
    kind : str
        What the file is, in errors.

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    LayoutError
        If the text is not TOML, nested too deeply or holds an integer too long to convert.
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:  # the message carries "(at line L, column C)"
        raise LayoutError(f"{name}: TOML syntax error: {error}") from None
    except RecursionError:
        raise LayoutError(f"{name}: {kind} file nests arrays or tables too deeply") from None
    except ValueError as error:  # e.g. an integer of more than 4300 digits
        raise LayoutError(f"{name}: {kind} file holds a value that cannot be read: {error}") from None
