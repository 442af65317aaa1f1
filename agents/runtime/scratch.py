"""Scratch files of a run: what a launched factory leaves in its run folder besides the merged recording (the
agents' stores and physical state, their own recordings, the processes' logs, the monitor's summary), and their
removal after a run that was not given a ``--workdir`` (unless ``--keep``)."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterable
from pathlib import Path

__all__ = ["remove_scratch"]


def remove_scratch(workdir: str | Path, keep: Iterable[str | Path] = ()) -> list[Path]:
    """Remove everything in ``workdir`` but the files in ``keep``; the folder too if nothing is kept in it.

    Returns the removed paths. Only for a run folder the launcher made itself (a temporary folder).
    """
    folder = Path(workdir)
    kept = {Path(p).resolve() for p in keep}
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    for path in sorted(folder.iterdir()):
        if path.resolve() in kept:
            continue
        with contextlib.suppress(OSError):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
            removed.append(path)
    with contextlib.suppress(OSError):
        folder.rmdir()  # only if empty: the recording may live here
    return removed
