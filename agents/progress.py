"""Progress of long work on the terminal: one updating line with a rate and an estimate (tqdm), on stderr.

`progress_bar(total, what)` returns a callback ``(done, total)`` for loops that report their own count (the GIF
writer's frames), writing one line that updates in place; it is silent when logging is quieter than WARNING
(``minifab -q``) and `close`d by the caller.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable

__all__ = ["ProgressBar", "progress_bar"]


class ProgressBar:
    """A tqdm bar fed absolute counts: ``bar(done, total)``; ``close()`` ends the line."""

    def __init__(self, total: int, what: str, unit: str) -> None:
        from tqdm import tqdm

        quiet = logging.getLogger("minifab").getEffectiveLevel() > logging.WARNING
        self._bar = tqdm(total=total, desc=what, unit=unit, file=sys.stderr, disable=quiet, dynamic_ncols=True,
                         mininterval=0.25, leave=True)

    def __call__(self, done: int, total: int | None = None) -> None:
        if total is not None and total != self._bar.total:
            self._bar.total = total
        self._bar.update(max(0, done - self._bar.n))

    @property
    def done(self) -> int:
        """The steps done so far."""
        return int(self._bar.n)

    @property
    def total(self) -> int:
        """The number of steps."""
        return int(self._bar.total or 0)

    def note(self, text: str) -> None:
        """Show ``text`` after the counts (e.g. the monitor's figures so far)."""
        self._bar.set_postfix_str(text, refresh=False)

    def write(self, text: str) -> None:
        """Print one line of results on stdout above the bar (the bar is redrawn below it)."""
        self._bar.write(text, file=sys.stdout)

    def close(self) -> None:
        self._bar.close()


def progress_bar(total: int, what: str, unit: str = "frame") -> Callable[[int, int], None] | ProgressBar:
    """One updating line for ``total`` steps of ``what`` (rate and time left shown by tqdm)."""
    return ProgressBar(total, what, unit)
