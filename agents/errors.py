"""Errors for bad user input (files, CLI arguments) that the CLI reports in one line with exit status 2."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: the message names the file, the place and the rule broken."""

    def __init__(self, message: str, *, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems: list[str] = problems if problems is not None else [message]
