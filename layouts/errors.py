"""The error of bad layout, scenario and table files: a `ValueError` that carries every problem found."""

from __future__ import annotations

__all__ = ["LayoutError"]


class LayoutError(ValueError):
    """A layout, scenario or fleet file broke a rule; every problem names the file, the place and the rule.

    Parameters
    ----------
    message : str
        The one-line summary (the first problem, or a count and the first problem).
    problems : list of str, optional
        Every problem found in the file, each as ``FILE: PLACE: RULE``; defaults to ``[message]``.
    """

    def __init__(self, message: str, *, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems: list[str] = problems if problems is not None else [message]
