"""Errors raised by the control package."""

from __future__ import annotations

__all__ = ["CertificationError", "ControlError", "DomainError", "StartError"]


class ControlError(ValueError):
    """Base class of every error of the control package."""


class DomainError(ControlError):
    """A convex domain or polygon is invalid (non-convex, degenerate, too few faces)."""


class CertificationError(ControlError):
    """An area and goal cannot be certified: names the condition, the face and the point found.

    Parameters
    ----------
    condition : str
        The condition that fails, e.g. "(8)", "(21)" or "footnote 1"; the message is prefixed with it.
    message : str
        What fails and how to fix it.
    face : int or None, optional
        Index of the face at which the condition fails, if one is to blame.
    point : sequence of float or None, optional
        The state (x, y, θ) at which the condition was found to fail, if any.
    """

    def __init__(self, condition: str, message: str, *, face: int | None = None, point=None) -> None:
        super().__init__(f"{condition}: {message}")
        self.condition = condition
        self.face = face
        self.point = point


class StartError(ControlError):
    """A start state lies outside every controller's domain (or outside the savable set)."""
