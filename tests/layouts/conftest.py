"""Fixtures for layout tests: a small valid layout as text, and a writer/loader for (broken) variants."""

from __future__ import annotations

from pathlib import Path

import pytest

from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import load_layout

#: Two areas overlapping by 0.2 m along x, a station in each.
BASE = """
name = "two"
[platen]
tiles = [[0.0, 0.0, 0.6, 0.3], [0.6, 0.0, 1.2, 0.3]]
[courier]
footprint = [0.12, 0.12]
theta = [-0.01, 0.01]
[[area]]
id = "A"
polygon = [[0.0, 0.0], [0.7, 0.0], [0.7, 0.3], [0.0, 0.3]]
[[area]]
id = "B"
polygon = [[0.5, 0.0], [1.2, 0.0], [1.2, 0.3], [0.5, 0.3]]
[[station]]
id = "s1"
pose = [0.1, 0.15, 0.0]
area = "A"
[[station]]
id = "s2"
pose = [1.1, 0.15, 0.0]
area = "B"
dwell = 1.5
"""


@pytest.fixture
def base_text() -> str:
    return BASE


@pytest.fixture
def write(tmp_path: Path):
    """write(text, name) -> path of the file written under tmp_path."""

    def _write(text: str, name: str = "layout.toml") -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return _write


@pytest.fixture
def problems_of(write):
    """problems_of(text) -> the list of problems loading that text raises (fails if it loads)."""

    def _problems(text: str) -> list[str]:
        path = write(text)
        with pytest.raises(LayoutError) as info:
            load_layout(path)
        assert all(p.startswith(str(path)) for p in info.value.problems), info.value.problems
        return info.value.problems

    return _problems
