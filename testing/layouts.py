"""Finding the layout of a test: a file path (absolute, or relative to the test's folder, then the working folder)
or the name of a bundled layout (``grid``, ``minifactory``, ``l-corridor``); an error names what was looked for and
where."""

from __future__ import annotations

from pathlib import Path

__all__ = ["LayoutNotFound", "resolve_layout"]


class LayoutNotFound(FileNotFoundError):
    """No layout file or bundled layout of that name."""


def resolve_layout(spec: str | Path | None, base: Path | None, where: str) -> Path:
    """The layout file for ``spec`` (see the module docstring); ``where`` names the place it was given."""
    if spec is None:
        raise LayoutNotFound(f"no layout: give one with {where}")
    path = Path(spec)
    candidates = [path] if path.is_absolute() else list(dict.fromkeys(
        p for p in ((base / path) if base else None, Path.cwd() / path) if p is not None))
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    if path.suffix == "" and len(path.parts) == 1:
        from minifab.layouts.loader import bundled_layout

        bundled = bundled_layout(str(spec))
        if bundled.is_file():
            return bundled
    looked = ", ".join(str(c) for c in candidates)
    raise LayoutNotFound(f"{where}: layout {str(spec)!r} is neither a file ({looked}) nor a bundled layout name "
                         "(grid, l-corridor, minifactory)")
