"""What both factory handles share (`minifab.testing.factory.Factory`, `minifab.testing.virtual.VirtualFactory`):
the run folder, the layout the test names, the auditor checks it expects to fail, and the verdict on the summary."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from minifab.testing.assertions import CHECKS, assert_clean

__all__ = ["FactoryHandle"]


class FactoryHandle:
    """The run folder and verdict of one factory under test.

    ``workdir``: the run folder, ``layout``: the default layout (from the ``minifab_layout`` marker), ``expect``:
    checks the test expects to fail (``minifab_expect`` marker), ``keep``: keep the run folder even when the test
    passes, ``base``: the folder relative layout paths are looked up in, ``origin``: the test (its node id), named
    in errors.
    """

    def __init__(self, *, workdir: Path, layout: str | Path | None = None, expect: Iterable[str] = (),
                 keep: bool = False, base: Path | None = None, origin: str = "the test") -> None:
        self.workdir = Path(workdir)
        self.base = base
        self.origin = origin
        self.layout_spec = layout
        self.keep = keep
        self.expected: set[str] = set()
        self.expect(*expect)
        self.summary: dict[str, Any] | None = None  # the audit summary, once there is one
        self._checked = False  # the verdict on `summary` is given once

    def expect(self, *checks: str):
        """Say that the run will fail these checks of the auditor (``area_violations``, ``collisions``,
        ``reservation_overlaps``, ``stuck``): the audit then fails the test only if one of them is *not* found."""
        unknown = set(checks) - set(CHECKS)
        if unknown:
            raise ValueError(f"expect({', '.join(sorted(unknown))}): not a check of the auditor; the checks are "
                             f"{', '.join(CHECKS)}")
        self.expected.update(checks)
        return self

    def _verdict(self, check: bool) -> dict[str, Any] | None:
        """The summary; with ``check`` (once), `assert_clean` with the expected checks."""
        if check and self.summary is not None and not self._checked:
            self._checked = True
            assert_clean(self.summary, expect=self.expected)
        return self.summary

    def cleanup(self, failed: bool) -> None:
        """Remove the run folder unless the test failed or the folder is to be kept."""
        if not failed and not self.keep:
            with contextlib.suppress(OSError):
                shutil.rmtree(self.workdir)
